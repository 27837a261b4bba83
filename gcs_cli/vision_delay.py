"""The vision's time-stamp offset from a flight log: the inputs for the estimator.

The estimator is :mod:`vision.time_offset` (vision rotation rate against the gyro,
cross-correlated, with a bootstrap interval and the observability rules); the log analysis,
the autopilot's online estimation (``OBS_EV_DLY_EST``) and the companion's
(``--time-offset-est``) run the same code. :func:`from_ulog` and :func:`from_tlog` pick
its inputs from a PX4 ULog or a tlog.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vision.time_offset import (
    LAG_STEP_S,
    MAX_CI_WIDTH_S,
    MAX_LAG_S,
    MIN_CORRELATION,
    MIN_INTERVALS,
    MIN_MOTION_RAD_S,
    RULES,
    DelayEstimate,
    estimate_delay,
    no_estimate,
    quat_from_euler,
)

__all__ = [
    "MAX_LAG_S", "LAG_STEP_S", "MIN_MOTION_RAD_S", "MIN_CORRELATION", "MAX_CI_WIDTH_S",
    "MIN_INTERVALS", "RULES", "DelayEstimate", "estimate_delay", "quat_from_euler",
    "from_ulog", "from_tlog", "TLOG_TYPES",
]

#: The MAVLink messages :func:`from_tlog` needs beyond the analysis's own.
TLOG_TYPES = ("HIGHRES_IMU", "VISION_POSITION_ESTIMATE", "ODOMETRY", "HEARTBEAT")


# -- inputs from the logs -----------------------------------------------------------------
def from_ulog(ulog: Any) -> DelayEstimate | None:
    """From ``sensor_combined`` gyro and ``vehicle_visual_odometry`` q (capture stamp
    ``timestamp_sample``); None if the log lacks either."""
    names = {d.name for d in ulog.data_list}
    if "sensor_combined" not in names or "vehicle_visual_odometry" not in names:
        return None
    sc = ulog.get_dataset("sensor_combined").data
    vo = ulog.get_dataset("vehicle_visual_odometry").data
    if "q[0]" not in vo:
        return no_estimate("sensor_combined, vehicle_visual_odometry",
                        "vehicle_visual_odometry has no orientation")
    t0 = int(ulog.start_timestamp)
    tg = (sc["timestamp"].astype(np.int64) - t0) * 1e-6
    g = np.stack([sc[f"gyro_rad[{i}]"].astype(float) for i in range(3)], axis=1)
    key = "timestamp_sample" if "timestamp_sample" in vo else "timestamp"
    tv = (vo[key].astype(np.int64) - t0) * 1e-6
    q = np.stack([vo[f"q[{i}]"].astype(float) for i in range(4)], axis=1)
    rc = vo["reset_counter"].astype(float) if "reset_counter" in vo else None
    # sensor_combined.gyro_rad: the mean over gyro_integral_dt, ending at timestamp
    return estimate_delay(tg, g, tv, q, rc, gyro_means=True,
                          source=f"sensor_combined gyro, vehicle_visual_odometry q ({key})")


def from_tlog(records: Any, sysid: int) -> DelayEstimate | None:
    """From HIGHRES_IMU gyro (the mean since the previous message, as this autopilot's
    :mod:`autopilot_shim.imu_integrator` and PX4's ``vehicle_imu`` give it) and
    VISION_POSITION_ESTIMATE roll/pitch/yaw (stamp ``usec``) or ODOMETRY q (``time_usec``)
    of system ``sysid``; None if the log lacks either."""
    imu: list[tuple[float, float, float, float]] = []
    vis: list[tuple[float, ...]] = []
    odo: list[tuple[float, ...]] = []
    for r in records:
        m = r.msg
        if m.get_srcSystem() != sysid:
            continue
        t = m.get_type()
        if t == "HIGHRES_IMU":
            imu.append((m.time_usec * 1e-6, m.xgyro, m.ygyro, m.zgyro))
        elif t == "VISION_POSITION_ESTIMATE":
            vis.append((m.usec * 1e-6, m.roll, m.pitch, m.yaw, float(m.reset_counter)))
        elif t == "ODOMETRY":
            odo.append((m.time_usec * 1e-6, *m.q, float(getattr(m, "reset_counter", 0))))
    if not imu or not (vis or odo):
        return None
    a = np.array(imu, float)
    _, first = np.unique(a[:, 0], return_index=True)
    a = a[first]
    if vis:
        v = np.array(vis, float)
        _, first = np.unique(v[:, 0], return_index=True)
        v = v[first]
        q = quat_from_euler(v[:, 1], v[:, 2], v[:, 3])
        return estimate_delay(a[:, 0], a[:, 1:4], v[:, 0], q, v[:, 4], gyro_means=True,
                              source="HIGHRES_IMU gyro, VISION_POSITION_ESTIMATE attitude")
    o = np.array(odo, float)
    _, first = np.unique(o[:, 0], return_index=True)
    o = o[first]
    return estimate_delay(a[:, 0], a[:, 1:4], o[:, 0], o[:, 1:5], o[:, 5], gyro_means=True,
                          source="HIGHRES_IMU gyro, ODOMETRY q")
