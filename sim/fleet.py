"""One world, one clock, several vehicles: ``python -m sim.fleet --spec WORLD.json``.

A fleet world is what PX4's multi-vehicle SITL asks of its simulator: vehicle ``i`` (system
id ``1 + i``) has its own plant (JSBSim body, rotors, sensors with their own seed) and its own
simulator link, a TCP server on its own port (PX4's ``4560 + i``) to which its autopilot
connects; the sim is the one clock for all of them. Each 1 ms step it sends every vehicle's
HIL_SENSOR, does the bookkeeping of every vehicle (ground truth, camera, records) while the
autopilots compute, then waits for every vehicle's HIL_ACTUATOR_CONTROLS and steps every
plant: the lockstep holds for the whole fleet, and the run repeats exactly with one seed set.

Every vehicle starts on the ground at its own place (``start_ned_m`` [m, north/east of the
world's home], ``yaw_deg``): its JSBSim origin is there, so its local NED frame (the truth it
records, what its autopilot calls local) has its origin at its own start, as each PX4
instance's has. The ground texture is one (``world_seed``), seen by every camera at the
vehicle's world position (start + local). Vehicles do not collide or see each other.

Sync clients (the scenario drivers, mocap sources, companions) share the one sync port; a
client that wants truth names its vehicle in its hello (``"sysid"``, default 1). The world
spec is written by the launcher (``sitl.fleet``); :func:`load_world_spec` reads it. Each
vehicle's truth is saved as ``truth_out`` in the single-vehicle format
(:data:`sim.daemon.TRUTH_COLUMNS`).
"""

from __future__ import annotations

import argparse
import logging
import math
import select
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

if __name__ == "__main__":  # ``python -m sim.fleet``: before numpy loads (wire.native_threads)
    from wire.native_threads import limit_native_threads

    limit_native_threads()

import numpy as np  # noqa: E402

from sim.airframe import load_airframe
from sim.daemon import (
    HISTORY_STEPS,
    TRUTH_COLUMNS,
    SimDaemon,
    SimError,
    SyncClient,
    TruthSender,
    send_hil,
    truth_dict,
)
from sim.plant import GeoOrigin, Truth
from sim.realism import IDEAL, load_realism
from sim.scenario import Scenario, load_scenario
from sim.simulation import Simulation
from wire.config import ConfigError, read_json
from wire.mav import Encoder, Parser, hil_codec, mavlink
from wire.sim_truth import SIM_COMPID

log = logging.getLogger("sim")

EARTH_RADIUS_M = 6_371_000.0  # the local-to-geodetic projection of the autopilot's home


def shifted_home(home: GeoOrigin, north_m: float, east_m: float) -> GeoOrigin:
    """The geodetic point ``north_m``, ``east_m`` [m] from ``home`` (flat earth, the
    projection the autopilot uses between its home and its local frame)."""
    lat = home.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(
        east_m / (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return GeoOrigin(lat_deg=lat, lon_deg=lon, alt_m=home.alt_m)


def _ideal_camera_arm() -> tuple[float, float, float]:
    # a fleet's cameras are the ideal one, at the body's origin
    return (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of a fleet world (see the module docstring)."""

    sysid: int
    hil_port: int
    seed: int
    airframe: str
    start_ned_m: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0
    camera: bool = False
    truth_out: str = ""


@dataclass(frozen=True)
class WorldSpec:
    """A fleet world: the shared environment (a scenario file), the clock's settings, the
    cameras' settings and the vehicles."""

    scenario: str
    world_seed: int
    vehicles: tuple[VehicleSpec, ...]
    sync_port: int
    sync_clients: int
    speed: float = 0.0
    max_time_s: float = math.inf
    init_s: float = 0.0
    realism: str = IDEAL
    camera_calib: str = ""
    camera_rate_hz: float = 10.0
    zenoh_connect: tuple[str, ...] = ()
    host: str = "127.0.0.1"


def world_spec_to_json(spec: WorldSpec) -> dict[str, Any]:
    """The JSON form of ``spec`` (what :func:`load_world_spec` reads)."""
    return {
        "scenario": spec.scenario, "world_seed": spec.world_seed,
        "sync_port": spec.sync_port, "sync_clients": spec.sync_clients, "speed": spec.speed,
        "max_time_s": spec.max_time_s if math.isfinite(spec.max_time_s) else None,
        "init_s": spec.init_s, "realism": spec.realism, "camera_calib": spec.camera_calib,
        "camera_rate_hz": spec.camera_rate_hz, "zenoh_connect": list(spec.zenoh_connect),
        "host": spec.host,
        "vehicles": [{"sysid": v.sysid, "hil_port": v.hil_port, "seed": v.seed,
                      "airframe": v.airframe, "start_ned_m": list(v.start_ned_m),
                      "yaw_deg": v.yaw_deg, "camera": v.camera, "truth_out": v.truth_out}
                     for v in spec.vehicles]}


def load_world_spec(path: str | Path) -> WorldSpec:
    """Read a world spec written by the launcher; ConfigError naming the field if bad."""
    data = read_json(path)
    where = "<root>"
    try:
        vehicles = []
        for i, v in enumerate(data["vehicles"]):
            where = f"vehicles[{i}]"
            vehicles.append(VehicleSpec(
                sysid=int(v["sysid"]), hil_port=int(v["hil_port"]), seed=int(v["seed"]),
                airframe=str(v["airframe"]),
                start_ned_m=(float(v["start_ned_m"][0]), float(v["start_ned_m"][1])),
                yaw_deg=float(v.get("yaw_deg", 0.0)), camera=bool(v.get("camera", False)),
                truth_out=str(v.get("truth_out", ""))))
        where = "<root>"
        if not vehicles:
            raise ValueError("no vehicles")
        if len({v.sysid for v in vehicles}) != len(vehicles):
            raise ValueError("two vehicles have one sysid")
        mt = data.get("max_time_s")
        return WorldSpec(
            scenario=str(data["scenario"]), world_seed=int(data["world_seed"]),
            vehicles=tuple(vehicles), sync_port=int(data["sync_port"]),
            sync_clients=int(data["sync_clients"]), speed=float(data.get("speed", 0.0)),
            max_time_s=math.inf if mt is None else float(mt),
            init_s=float(data.get("init_s", 0.0)), realism=str(data.get("realism", IDEAL)),
            camera_calib=str(data.get("camera_calib", "")),
            camera_rate_hz=float(data.get("camera_rate_hz", 10.0)),
            zenoh_connect=tuple(str(e) for e in data.get("zenoh_connect", [])),
            host=str(data.get("host", "127.0.0.1")))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ConfigError(f"{path}: {where}: {exc}") from None


class FleetCamera:
    """The cameras of a fleet world: one renderer per vehicle over one ground texture, one
    Zenoh session; vehicle ``sysid``'s frames on ``sim/camera/down_<sysid>/frame``."""

    def __init__(self, spec: WorldSpec, scenario: Scenario) -> None:
        import zenoh

        from sim.camera import CameraFrame, CameraRenderer
        from sim.camera_publisher import FrameSchedule, frame_image
        from sim.world import WorldConfig
        from sim.world_cache import load_or_make_world
        from vision.camera import CameraModel
        from wire.zenoh_keys import camera_frame_key, vehicle_camera_name, zenoh_config

        self._frame_cls = CameraFrame
        self._frame_image = frame_image
        calib = CameraModel.load(spec.camera_calib)
        world = load_or_make_world(WorldConfig(kind=scenario.world, seed=spec.world_seed,
                                               poor_regions=scenario.poor_regions))
        period_us = int(round(1e6 / spec.camera_rate_hz))
        self.session = zenoh.open(zenoh_config(connect=list(spec.zenoh_connect)))
        self._cams: dict[int, tuple[Any, Any, Any]] = {}
        for v in spec.vehicles:
            if v.camera:
                self._cams[v.sysid] = (
                    FrameSchedule(period_us),
                    CameraRenderer(calib, world, seed=v.seed + 1),
                    # lockstep: a frame must never be dropped under load (the companion
                    # waits for each one), so the publisher blocks rather than drops
                    self.session.declare_publisher(
                        camera_frame_key(vehicle_camera_name(v.sysid)),
                        congestion_control=zenoh.CongestionControl.BLOCK))
        self.published = 0

    def wait_subscribers(self, timeout_s: float) -> None:
        """Wait until every camera's frames have a subscriber (its companion, through the
        router): a frame put before the subscription reached the router would be lost."""
        deadline = time.monotonic() + timeout_s
        for sysid, (_, _, pub) in self._cams.items():
            while not pub.matching_status.matching:
                if time.monotonic() > deadline:
                    raise SimError(f"no subscriber for vehicle {sysid}'s camera within "
                                   f"{timeout_s:.0f} s")
                time.sleep(0.01)

    def due(self, sysid: int, time_usec: int) -> bool:
        """True when vehicle ``sysid`` has a camera and a frame is due at ``time_usec``."""
        cam = self._cams.get(sysid)
        return cam is not None and cam[0].due(time_usec)

    def capture(self, sysid: int, truth_world: Truth) -> None:
        """Render and publish vehicle ``sysid``'s frame from its pose in the world frame."""
        schedule, renderer, pub = self._cams[sysid]
        stamp = schedule.take(truth_world.time_usec)
        frame = self._frame_cls.from_image(self._frame_image(renderer, truth_world), stamp)
        pub.put(frame.encode())
        self.published += 1

    def close(self) -> None:
        """Undeclare and close the Zenoh session."""
        for _, _, pub in self._cams.values():
            pub.undeclare()
        self.session.close()


class Vehicle:
    """One vehicle's plant, simulator link and records inside the fleet world."""

    def __init__(self, spec: VehicleSpec, sim: Simulation) -> None:
        self.spec = spec
        self.sim = sim
        self.enc = Encoder(sysid=spec.sysid, compid=SIM_COMPID)
        self.truth_out = TruthSender(self.enc)
        self.codec = hil_codec(mavlink.MAVLink_hil_sensor_message)
        self.parser = Parser()
        self.sock: socket.socket | None = None
        self.server: socket.socket | None = None
        self.history: deque[Truth] = deque(maxlen=HISTORY_STEPS)
        self.records: list[tuple[float, ...]] = []
        self.offset_ned_m = (spec.start_ned_m[0], spec.start_ned_m[1], 0.0)

    def send_sensors(self) -> None:
        """HIL_SENSOR of the current instant on this vehicle's link."""
        assert self.sock is not None
        s = self.sim.sensors()
        a, g, m = s.accel_frd_mps2, s.gyro_frd_rad_s, s.mag_frd_gauss
        send_hil(self.sock, self.enc.pack_fast(
            self.codec, s.time_usec, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
            s.abs_pressure_hpa, 0.0, s.pressure_alt_m, s.temperature_degc,
            s.fields_updated, 0))

    def world_truth(self, t: Truth) -> Truth:
        """``t`` with the position in the world frame (start offset added)."""
        p, o = t.pos_ned_m, self.offset_ned_m
        return t._replace(pos_ned_m=(p[0] + o[0], p[1] + o[1], p[2] + o[2]))

    def record(self, t: Truth) -> None:
        """Keep one row of the truth record (local frame, as a single vehicle's)."""
        p, v, q = t.pos_ned_m, t.vel_ned_mps, t.q_wxyz
        f = self.sim.push_ned_n
        self.records.append((t.time_usec * 1e-6, p[0], p[1], p[2], v[0], v[1], v[2],
                             q[0], q[1], q[2], q[3], float(t.on_ground), f[0], f[1], f[2]))

    def truth_at(self, time_usec: int) -> dict[str, Any] | None:
        """The recorded truth at ``time_usec`` (1 ms steps), or None if not kept."""
        h = self.history
        if not h:
            return None
        idx = len(h) - 1 - (h[-1].time_usec - time_usec) // 1000
        if 0 <= idx < len(h) and h[idx].time_usec == time_usec:
            return truth_dict(h[idx])
        return None


class FleetDaemon(SimDaemon):
    """The fleet world's socket shell: :class:`SimDaemon`'s sync clients, N vehicles."""

    def __init__(self, spec: WorldSpec, vehicles: list[Vehicle], camera: FleetCamera | None,
                 answer_timeout_s: float = 20.0) -> None:
        super().__init__(vehicles[0].sim, host=spec.host, hil_port=spec.vehicles[0].hil_port,
                         sync_port=spec.sync_port, sync_clients=spec.sync_clients,
                         speed=spec.speed, max_time_s=spec.max_time_s,
                         answer_timeout_s=answer_timeout_s)
        self.vehicles = vehicles
        self.fleet_camera = camera
        self._by_sysid = {v.spec.sysid: v for v in vehicles}

    def bind(self) -> None:
        """Open every vehicle's simulator port and the sync port."""
        for v in self.vehicles:
            v.server = self._listen(v.spec.hil_port)
        self._sync_srv = self._listen(self.sync_port) if self.n_sync else None

    def accept(self, timeout_s: float = 60.0) -> None:
        """Wait for every autopilot and every sync client."""
        deadline = time.monotonic() + timeout_s
        servers = {v.server: v for v in self.vehicles}
        while (any(v.sock is None for v in self.vehicles) or len(self.clients) < self.n_sync):
            left = deadline - time.monotonic()
            if left <= 0:
                missing = [v.spec.sysid for v in self.vehicles if v.sock is None]
                raise SimError(f"timed out waiting for connections (autopilots of sysid "
                               f"{missing} missing, sync clients: "
                               f"{len(self.clients)}/{self.n_sync})")
            pending = [v.server for v in self.vehicles if v.sock is None and v.server]
            if self._sync_srv is not None:
                pending.append(self._sync_srv)
            r, _, _ = select.select(pending, [], [], left)
            for srv in r:
                conn, _ = srv.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                if srv is self._sync_srv:
                    self._add_client(conn)
                else:
                    v = servers[srv]
                    v.sock = conn
                    conn.setblocking(False)
                    log.info("autopilot of sysid %d connected on TCP %d", v.spec.sysid,
                             v.spec.hil_port)

    def _client_truth(self, c: SyncClient, t_us: int) -> dict[str, Any] | None:
        v = self._by_sysid.get(c.sysid)
        if v is None:
            raise SimError(f"sync client {c.name!r} asked for the truth of sysid {c.sysid}, "
                           "which is not in this world")
        if c.vision_source and v.sim.vision_blocked(t_us):
            return None
        return v.truth_at(t_us - c.delay_us)

    def run(self) -> None:
        """Lockstep loop of the whole fleet until the time limit, a stop or a failure."""
        vs = self.vehicles
        cam = self.fleet_camera
        wall0 = time.perf_counter()
        self.wait_s = 0.0
        try:
            while not self._stop:
                t_us = vs[0].sim.time_usec
                if t_us >= self.max_time_us:
                    self.stop_reason = "time limit reached"
                    break
                self._service_sync(t_us)
                if self._stop:
                    break
                for v in vs:
                    v.send_sensors()
                for v in vs:  # while the autopilots compute
                    truth = v.sim.truth
                    assert v.sock is not None
                    if self.steps % self.truth_every == 0:
                        send_hil(v.sock, v.truth_out.packets(truth, _ideal_camera_arm))
                    if cam is not None and cam.due(v.spec.sysid, t_us):
                        cam.capture(v.spec.sysid, v.world_truth(truth))
                    v.history.append(truth)
                    if self.steps % self.record_every == 0:
                        v.record(truth)
                    v.sim.prepare_step()
                if self.speed > 0:
                    ahead = t_us * 1e-6 / self.speed - (time.perf_counter() - wall0)
                    if ahead > 0.002:
                        time.sleep(ahead)
                tw = time.perf_counter()
                answers = []
                for v in vs:
                    assert v.sock is not None
                    try:
                        answers.append(self._wait_actuators_on(v.sock, v.parser))
                    except SimError as exc:
                        raise SimError(f"sysid {v.spec.sysid}: {exc}") from None
                self.wait_s += time.perf_counter() - tw
                for v, (cmds, armed) in zip(vs, answers, strict=True):
                    v.sim.step(cmds, armed)
                self.steps += 1
            for v in vs:
                v.history.append(v.sim.truth)
                v.record(v.sim.truth)
        finally:
            self.wall_s = time.perf_counter() - wall0

    def save_truths(self) -> None:
        """Write each vehicle's recorded truth to its ``truth_out`` (when given)."""
        for v in self.vehicles:
            if not v.spec.truth_out:
                continue
            np.savez_compressed(
                v.spec.truth_out, columns=np.array(TRUTH_COLUMNS),
                data=np.array(v.records, dtype=np.float64),
                parse_errors=np.array(v.parser.bad_packets), wall_s=np.array(self.wall_s),
                steps=np.array(self.steps), stop_reason=np.array(self.stop_reason))

    def close(self) -> None:
        """Close every socket."""
        for c in self.clients:
            c.sock.close()
        for v in self.vehicles:
            for s in (v.sock, v.server):
                if s is not None:
                    s.close()
        if self._sync_srv is not None:
            self._sync_srv.close()


def build_world(spec: WorldSpec) -> tuple[list[Vehicle], Scenario]:
    """The vehicles' plants of ``spec`` (ConfigError naming what is wrong)."""
    env = load_scenario(spec.scenario).with_overrides(init_s=spec.init_s)
    realism = load_realism(spec.realism)
    vehicles = []
    for v in spec.vehicles:
        af = load_airframe(v.airframe)
        sc = replace(env, seed=v.seed, airframe=v.airframe,
                     home=shifted_home(env.home, *v.start_ned_m))
        sim = Simulation(af, sc, v.seed, realism=realism, yaw0_rad=math.radians(v.yaw_deg))
        vehicles.append(Vehicle(v, sim))
    return vehicles, env


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface of ``python -m sim.fleet``."""
    p = argparse.ArgumentParser(prog="python -m sim.fleet", description=__doc__.split("\n")[0])
    p.add_argument("--spec", required=True, help="the world spec JSON (written by sitl)")
    p.add_argument("--connect-timeout", type=float, default=60.0)
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _stop_on_sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m sim.fleet``; returns the exit code."""
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="sim: %(message)s", stream=sys.stderr)
    try:
        spec = load_world_spec(args.spec)
        vehicles, env = build_world(spec)
    except ConfigError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 2
    camera = None
    if any(v.camera for v in spec.vehicles):
        try:
            camera = FleetCamera(spec, env)
        except Exception as exc:  # calibration file, zenoh endpoint
            print(f"sim: error: camera: {exc}", file=sys.stderr)
            return 2
    d = FleetDaemon(spec, vehicles, camera)
    try:
        d.bind()
    except OSError as exc:
        print(f"sim: error: cannot listen on {spec.host}: {exc}", file=sys.stderr)
        return 2
    ports = ",".join(str(v.spec.hil_port) for v in vehicles)
    print(f"sim: listening hil={ports} sync={spec.sync_port}", flush=True)
    code = 0
    try:
        d.accept(args.connect_timeout)
        if camera is not None and spec.speed == 0:
            camera.wait_subscribers(args.connect_timeout)
        d.run()
        log.info("fleet of %d finished at t=%.3f s after %d steps in %.1f s wall (%s)",
                 len(vehicles), vehicles[0].sim.time_usec * 1e-6, d.steps, d.wall_s,
                 d.stop_reason or "done")
    except SimError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        code = 130
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        d.save_truths()
        d.close()
        if camera is not None:
            log.info("cameras: %d frames published", camera.published)
            camera.close()
        for v in vehicles:
            v.sim.close()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
