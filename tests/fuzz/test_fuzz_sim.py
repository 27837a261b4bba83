"""Fuzzing the sim's TCP 4560 server (the PX4 simulator protocol) from a fake autopilot.

Each lockstep step the fake autopilot answers HIL_SENSOR with hostile bytes (random bytes,
broken frames, any message of the dialect with hostile fields) followed by a
HIL_ACTUATOR_CONTROLS whose controls and mode are themselves hostile (NaN, infinities,
out of [0, 1]). The sim must drop and count the garbage, clamp the controls, keep its
state finite and keep stepping.
"""

from __future__ import annotations

import math
import random
import socket
import threading
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.airframe import load_airframe
from sim.daemon import SimDaemon
from sim.scenario import Scenario
from sim.simulation import Simulation
from tests.fuzz.conftest import fuzz_settings
from tests.fuzz.strategies import BREAKS, break_frame, datagrams, hostile_floats, messages, pack
from wire.mav import Encoder, Parser, mavlink

M = mavlink
ROOT = Path(__file__).resolve().parents[2]


def free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class FakeAutopilot:
    """Connects to the sim and answers each HIL_SENSOR with what the test gives it."""

    def __init__(self) -> None:
        scenario = Scenario(name="fuzz", takeoff_alt_m=1.0, hover_s=1.0,
                            airframe=str(ROOT / "airframes" / "pelican.json"))
        self.sim = Simulation(load_airframe(scenario.airframe), scenario, 1)
        self.d = SimDaemon(self.sim, hil_port=free_tcp(), sync_port=free_tcp(),
                           answer_timeout_s=10.0)
        self.d.bind()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.sock = socket.create_connection(("127.0.0.1", self.d.hil_port), timeout=10)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.parser = Parser()
        self.enc = Encoder(1, 1)
        self.sensors = 0
        self.backlog: list[mavlink.MAVLink_message] = []

    def _run(self) -> None:
        try:
            self.d.accept(10)
            self.d.run()
        except BaseException as exc:  # noqa: BLE001 - the test reads it
            self.errors.append(exc)

    def wait_sensor(self) -> mavlink.MAVLink_message:
        """The next HIL_SENSOR (truth messages in between are skipped)."""
        while True:
            while self.backlog:
                m = self.backlog.pop(0)
                if m.get_type() == "HIL_SENSOR":
                    self.sensors += 1
                    return m
            self.backlog.extend(self.parser.feed(self.sock.recv(65536)))

    def answer(self, garbage: bytes, controls: list[float], mode: int) -> None:
        ans = self.enc.pack(M.MAVLink_hil_actuator_controls_message(
            0, controls, mode, 0))
        self.sock.sendall(garbage + ans)

    def close(self) -> None:
        self.sock.close()
        self.thread.join(10)
        self.d.close()
        self.sim.close()


@pytest.fixture(scope="module")
def ap():
    a = FakeAutopilot()
    a.wait_sensor()
    yield a
    a.close()


def _no_answer_in(data: bytes) -> bool:
    """True when ``data`` holds no valid HIL_ACTUATOR_CONTROLS (the sim would rightly take
    one as the answer, and the fake autopilot would lose its place in the lockstep)."""
    return not any(m.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
                   for m in Parser().feed(data))


def _garbage() -> st.SearchStrategy[bytes]:
    return st.one_of(st.just(b""), datagrams().map(lambda d: d[:3000]),
                     messages().map(lambda m: pack(m, 1, 1))).filter(_no_answer_in)


def _truth_finite(sim: Simulation) -> bool:
    t = sim.truth
    return all(math.isfinite(v) for v in (*t.pos_ned_m, *t.vel_ned_mps, *t.q_wxyz))


@given(garbage=_garbage(),
       controls=st.lists(hostile_floats(), min_size=16, max_size=16),
       mode=st.sampled_from([0, 128, 255]), seed=st.integers(0, 2**32))
@fuzz_settings(150)
def test_the_sim_drops_garbage_clamps_controls_and_keeps_stepping(ap, fuzz_record, garbage,
                                                                   controls, mode, seed):
    rng = random.Random(seed)
    # a broken HIL_ACTUATOR_CONTROLS too (cut short, a bad CRC, ...; "extend" would leave
    # it whole: a second answer)
    broken = break_frame(pack(M.MAVLink_hil_actuator_controls_message(
        0, controls, mode, 0), 1, 1), rng.choice([b for b in BREAKS if b != "extend"]), rng)
    if not _no_answer_in(broken):
        broken = b""
    before = ap.d.steps
    ap.answer(garbage + broken, controls, mode)
    ap.wait_sensor()
    fuzz_record("sim tcp 4560: answers", 1, garbage_bytes=len(garbage) + len(broken))
    assert not ap.errors and ap.thread.is_alive()
    assert ap.d.steps == before + 1
    assert _truth_finite(ap.sim)


def test_the_sim_counted_the_bad_input_and_still_flies_a_clean_answer(ap):
    assert ap.d.parser.bad_packets > 0
    for _ in range(200):  # full thrust, armed: the vehicle climbs off the ground
        ap.answer(b"", [1.0] * 4 + [0.0] * 12, 128)
        ap.wait_sensor()
    assert not ap.errors and _truth_finite(ap.sim)
    assert ap.sim.truth.vel_ned_mps[2] < -0.1
