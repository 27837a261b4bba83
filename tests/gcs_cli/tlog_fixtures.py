"""Synthetic tlogs for the log-analysis tests, written with pymavlink.

Each record is the tlog format: big-endian uint64 time [us] + one packed MAVLink 2 packet.
Times are ``BASE_USEC`` + the vehicle's boot time, as our autopilot writes them.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

BASE_USEC = 1_767_225_600_000_000
HOME = (47.397742, 8.545594, 488.0)  # lat [deg], lon [deg], alt [m]
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563


@dataclass
class TlogBuilder:
    """Collects (time, packet) records from several components; ``write`` sorts by time."""

    records: list[tuple[int, bytes]] = field(default_factory=list)
    _links: dict[tuple[int, int], mavlink.MAVLink] = field(default_factory=dict)

    def add(self, t_s: float, msg: mavlink.MAVLink_message, sysid: int = 1,
            compid: int = 1) -> bytes:
        """Pack ``msg`` as (sysid, compid) logged at boot time ``t_s``; returns the packet."""
        link = self._links.get((sysid, compid))
        if link is None:
            link = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self._links[(sysid, compid)] = link
        pkt = bytes(msg.pack(link))
        self.records.append((int(round(t_s * 1e6)), pkt))
        return pkt

    def data(self) -> bytes:
        """The tlog bytes (records in time order)."""
        out = bytearray()
        for t_us, pkt in sorted(self.records, key=lambda r: r[0]):
            out += struct.pack(">Q", BASE_USEC + t_us) + pkt
        return bytes(out)

    def record_offsets(self) -> list[tuple[int, int]]:
        """(offset, length) of each record in :meth:`data`."""
        out, off = [], 0
        for _, pkt in sorted(self.records, key=lambda r: r[0]):
            out.append((off, 8 + len(pkt)))
            off += 8 + len(pkt)
        return out

    def write(self, path: Path) -> Path:
        path.write_bytes(self.data())
        return path


PX4_OFFBOARD = 6 << 16
PX4_AUTO_LAND = (4 << 16) | (6 << 24)


def heartbeat(b: TlogBuilder, t_s: float, armed: bool = True,
              custom_mode: int = PX4_OFFBOARD) -> None:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    b.add(t_s, mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode, 4, 3))


def local_position(b: TlogBuilder, t_s: float, pos_m, vel_mps=(0.0, 0.0, 0.0)) -> None:
    b.add(t_s, mavlink.MAVLink_local_position_ned_message(
        int(round(t_s * 1e3)), *map(float, pos_m), *map(float, vel_mps)))


def position_target(b: TlogBuilder, t_s: float, pos_m, vel_mps=(math.nan,) * 3,
                    acc_mps2=(math.nan,) * 3) -> None:
    b.add(t_s, mavlink.MAVLink_position_target_local_ned_message(
        int(round(t_s * 1e3)), mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000_0000,
        *map(float, pos_m), *map(float, vel_mps), *map(float, acc_mps2), 0.0, 0.0))


def ned_to_geodetic(ned_m: np.ndarray, home=HOME) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of the analysis' tangent-plane conversion (lat, lon [deg], alt [m])."""
    e2 = WGS84_F * (2.0 - WGS84_F)
    s = math.sin(math.radians(home[0]))
    w = 1.0 - e2 * s * s
    rm = WGS84_A_M * (1.0 - e2) / w ** 1.5
    rn = WGS84_A_M / math.sqrt(w)
    lat = home[0] + np.degrees(ned_m[:, 0] / rm)
    lon = home[1] + np.degrees(ned_m[:, 1] / (rn * math.cos(math.radians(home[0]))))
    alt = home[2] - ned_m[:, 2]
    return lat, lon, alt


def hil_state(b: TlogBuilder, t_s: float, lat_deg: float, lon_deg: float, alt_m: float,
              vel_mps, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
    """HIL_STATE_QUATERNION as the sim sends it (degE7, mm, cm/s), from component 51."""
    v = [int(round(x * 100)) for x in vel_mps]
    b.add(t_s, mavlink.MAVLink_hil_state_quaternion_message(
        int(round(t_s * 1e6)), [float(x) for x in q_wxyz], 0.0, 0.0, 0.0,
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), int(round(alt_m * 1000)),
        v[0], v[1], v[2], 0, 0, 0, 0, 0), compid=51)


def sim_local_position(b: TlogBuilder, t_s: float, pos_m, vel_mps=(0.0, 0.0, 0.0)) -> None:
    """The simulator's float truth (LOCAL_POSITION_NED from component 51, wire.sim_truth)."""
    b.add(t_s, mavlink.MAVLink_local_position_ned_message(
        int(round(t_s * 1e3)), *map(float, pos_m), *map(float, vel_mps)), compid=51)


def camera_arm(b: TlogBuilder, t_s: float, arm_frd_m) -> None:
    """The camera's true lever arm as the simulator sends it (DEBUG_VECT "CAM_ARM")."""
    b.add(t_s, mavlink.MAVLink_debug_vect_message(
        b"CAM_ARM", int(round(t_s * 1e6)), *map(float, arm_frd_m)), compid=51)


def home_position(b: TlogBuilder, t_s: float, home=HOME) -> None:
    b.add(t_s, mavlink.MAVLink_home_position_message(
        int(round(home[0] * 1e7)), int(round(home[1] * 1e7)), int(round(home[2] * 1000)),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(round(t_s * 1e6))))


def named_value(b: TlogBuilder, t_s: float, name: str, value: float) -> None:
    b.add(t_s, mavlink.MAVLink_named_value_float_message(
        int(round(t_s * 1e3)), name.encode(), float(value)), compid=197)


def vision_estimate(b: TlogBuilder, t_s: float, stamp_s: float, pos_m, reset: int) -> None:
    b.add(t_s, mavlink.MAVLink_vision_position_estimate_message(
        int(round(stamp_s * 1e6)), *map(float, pos_m), 0.0, 0.0, 0.0, [math.nan] * 21, reset),
        compid=197)


def vision_odometry(b: TlogBuilder, t_s: float, stamp_s: float, pos_m, reset: int,
                    quality: int = 80) -> None:
    """The companion's ODOMETRY (``--vision-msg odometry``) of the same estimate as
    :func:`vision_estimate`."""
    nan = math.nan
    b.add(t_s, mavlink.MAVLink_odometry_message(
        int(round(stamp_s * 1e6)), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
        *map(float, pos_m), [1.0, 0.0, 0.0, 0.0], nan, nan, nan, nan, nan, nan, [nan] * 21,
        [nan] * 21, reset, mavlink.MAV_ESTIMATOR_TYPE_VIO, quality), compid=197)


def sinusoid_hover(amp_m=(0.05, 0.03, 0.01), freq_hz: float = 0.5, duration_s: float = 20.0,
                   rate_hz: float = 50.0, setpoint_m=(1.0, 2.0, -1.5),
                   with_setpoint: bool = True) -> TlogBuilder:
    """A vehicle hovering with a sinusoidal error of amplitude ``amp_m`` per axis (x sin,
    y cos, z sin of twice the frequency): only LOCAL_POSITION_NED (and
    POSITION_TARGET_LOCAL_NED at 10 Hz). Whole periods: the RMS is amp / sqrt(2)."""
    b = TlogBuilder()
    n = int(round(duration_s * rate_hz))
    for k in range(n):
        t = k / rate_hz
        w = 2.0 * math.pi * freq_hz * t
        e = (amp_m[0] * math.sin(w), amp_m[1] * math.cos(w), amp_m[2] * math.sin(2 * w))
        local_position(b, t, [s + x for s, x in zip(setpoint_m, e, strict=True)])
        if with_setpoint and k % int(rate_hz / 10) == 0:
            position_target(b, t, setpoint_m)
    return b
