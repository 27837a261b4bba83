"""Fuzzing the autopilot's UDP links (onboard 14580 and GCS 18570 in SITL).

Inputs: random bytes, truncated, oversized and concatenated datagrams, valid frames with a
wrong CRC, a wrong length, an unknown message id, a flipped signed flag, and valid messages
of every type with NaN, infinite and extreme fields (SET_POSITION_TARGET_LOCAL_NED,
MISSION_ITEM_INT, PARAM_SET, VISION_POSITION_ESTIMATE, COMMAND_LONG first). Each must be
dropped or refused and counted, with the invariants of :meth:`Autopilot.check` kept; after
the bursts the real, threaded daemon still arms and takes off.
"""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.fuzz.conftest import fuzz_settings
from tests.fuzz.harness import Autopilot
from tests.fuzz.strategies import BREAKS, FOCUS, break_frame, datagrams, messages, pack
from tests.security.rig import Rig
from wire.mav import mavlink

M = mavlink
KEY = bytes(range(32))
FENCE = {"GF_MAX_HOR_DIST": 50.0, "GF_MAX_VER_DIST": 20.0}


@pytest.fixture(scope="module")
def ap():
    a = Autopilot(FENCE)
    a.tick(5)
    yield a
    a.close()


@pytest.fixture(scope="module")
def signed_ap():
    a = Autopilot(FENCE, signing_key=KEY)
    a.tick(5)
    yield a
    a.close()


def _bad_counts(a: Autopilot) -> int:
    return sum(ln.parser.bad_packets + ln.oversized + ln.refused for ln in a.d.links)


@given(data=st.lists(datagrams(), min_size=1, max_size=4), seed=st.integers(0, 2**32),
       link=st.sampled_from(["gcs", "onboard"]))
@fuzz_settings(150)
def test_random_and_broken_datagrams_are_dropped_and_counted(ap, fuzz_record, data, seed,
                                                            link):
    rng = random.Random(seed)  # plus plain random datagrams, cheap to make many of
    data = data + [rng.randbytes(rng.randint(0, 1500)) for _ in range(8)]
    before = _bad_counts(ap)
    for d in data:
        ap.send(link, d)
    ap.drain()
    ap.check()
    fuzz_record(f"autopilot udp {link}: datagrams", len(data))
    assert _bad_counts(ap) > before


@given(msg=messages(), seed=st.integers(0, 2**32), link=st.sampled_from(["gcs", "onboard"]))
@fuzz_settings(150)
def test_a_broken_frame_never_costs_the_good_frame_after_it(ap, fuzz_record, msg, seed, link):
    """Each way of breaking a frame (truncated, bad CRC, wrong length, unknown id, ...):
    the frame is dropped, and a valid TIMESYNC right after it in the same datagram is still
    answered."""
    rng = random.Random(seed)
    frame = pack(msg)
    sent = {}
    ap.drain()
    ap.sent.clear()
    for how in BREAKS:
        ts1 = 1_000_000 + ap.inputs
        good = pack(M.MAVLink_timesync_message(0, ts1))
        broken = break_frame(frame, how, rng)
        if not (broken + good).startswith(frame):
            # (a frame cut by one byte that the good frame's magic byte completes is a
            # whole frame again, which takes that byte: found by this test, not a bug)
            sent[ts1] = how
        ap.send(link, broken + good)
    ap.drain()
    ap.check()
    fuzz_record(f"autopilot udp {link}: broken frames", len(BREAKS))
    answered = {int(m.ts1) for m in ap.sent if m.get_type() == "TIMESYNC" and m.tc1 != 0}
    missing = {how for ts1, how in sent.items() if ts1 not in answered}
    assert not missing, (missing, frame.hex())


@given(msgs=st.lists(messages(), min_size=1, max_size=8), link=st.sampled_from(["gcs",
                                                                                 "onboard"]))
@fuzz_settings(200)
def test_valid_messages_with_hostile_fields_keep_the_vehicle_sane(ap, fuzz_record, msgs,
                                                                   link):
    for m in msgs:
        ap.send(link, pack(m, sysid=1 if link == "onboard" else 255,
                           compid=197 if link == "onboard" else 190))
    ap.drain()
    ap.tick()
    ap.check()
    by_type: dict[str, int] = {}
    for m in msgs:
        if type(m) in FOCUS[:11]:
            by_type[m.get_type()] = by_type.get(m.get_type(), 0) + 1
    fuzz_record(f"autopilot udp {link}: messages", len(msgs), **by_type)


@given(msgs=st.lists(messages(FOCUS), min_size=1, max_size=8), wrong_key=st.booleans())
@fuzz_settings(150)
def test_a_signed_gcs_link_acts_on_nothing_unsigned_or_wrongly_signed(signed_ap, fuzz_record,
                                                                       msgs, wrong_key):
    a = signed_ap
    gcs = a.d.links[1]
    before = (gcs.received, gcs.refused)
    for m in msgs:
        mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        if wrong_key:
            mav.signing.secret_key = bytes(32)
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = 10**12
        a.send("gcs", bytes(m.pack(mav)))
    a.drain()
    a.check()
    fuzz_record("autopilot udp gcs signed: unsigned/wrong key", len(msgs))
    assert gcs.received == before[0]
    assert gcs.refused == before[1] + len(msgs)
    assert a.d.core.params["MPC_XY_P"] == pytest.approx(6.0)


#: A datagram as long as the autopilot takes (4 KB) that is nothing but MAVLink 2 frame
#: starts with a known message id (SYS_STATUS) and no valid CRC: the parser must try a
#: frame at every one of them. Its parse time is a benchmark figure (bench/bench_mavlink.py,
#: against a datagram of valid packets of the same size); here the work is counted.
WORST = (b"\xfd\x00\x00\x00\x00\x01\x01\x00\x00\x00" * 410)[:4096]
WORST_PER_LINK = 16  # datagrams queued on each link (well inside a loopback socket buffer)


def test_a_flood_of_worst_datagrams_costs_each_tick_a_bounded_amount_of_parsing(
        ap, fuzz_record, monkeypatch):
    """A flood of the worst datagrams: each tick parses at most one of them per link
    (4 KB, the poll's byte budget), each frame start in it costs one CRC try and no more,
    every datagram is parsed once and counted bad, nothing is handled."""
    import wire.mav as mav

    crc_tries = [0]
    real_crc = mav.crc16

    class CountingCrc:
        @staticmethod
        def mcrf4xx(data: bytes) -> int:
            crc_tries[0] += 1
            return real_crc.mcrf4xx(data)

    fed: list[tuple[int, str, int, int]] = []  # (tick, link, bytes, CRC tries)
    tick = [0]
    for ln in ap.d.links:
        feed = ln.parser.feed_datagram

        def counted(data, feed=feed, name=ln.name):
            before = crc_tries[0]
            out = feed(data)
            fed.append((tick[0], name, len(data), crc_tries[0] - before))
            return out
        monkeypatch.setattr(ln.parser, "feed_datagram", counted)
    monkeypatch.setattr(mav, "crc16", CountingCrc)
    ap.drain()
    ap.tick()
    fed.clear()
    bad0, received0 = _bad_counts(ap), sum(ln.received for ln in ap.d.links)
    for _ in range(WORST_PER_LINK):
        ap.send("gcs", WORST)
        ap.send("onboard", WORST)
    for k in range(4 * WORST_PER_LINK):
        tick[0] = k
        ap.tick()
        if not ap.d._epoll.poll(0):
            break
    ap.check()
    fuzz_record("autopilot udp: worst-case flood", 2 * WORST_PER_LINK)
    names = {ln.name for ln in ap.d.links}
    # every datagram parsed exactly once, whole
    assert len(fed) == 2 * WORST_PER_LINK and {n for _, n, _, _ in fed} == names
    assert all(b == len(WORST) for _, _, b, _ in fed)
    # per tick and link: at most one such datagram (4 KB of parsing), so the flood takes as
    # many ticks as it has datagrams per link, and every tick does the same bounded work
    per_tick: dict[tuple[int, str], int] = {}
    for k, n, b, _ in fed:
        per_tick[k, n] = per_tick.get((k, n), 0) + b
    assert max(per_tick.values()) <= 4096
    assert len({k for k, _, _, _ in fed}) == WORST_PER_LINK
    # the parser's work in a datagram: one CRC try per frame start, never more
    frame_starts = WORST.count(b"\xfd")
    assert all(t <= frame_starts for _, _, _, t in fed), [t for _, _, _, t in fed]
    # nothing got through; each datagram was counted bad
    assert sum(ln.received for ln in ap.d.links) == received0
    assert _bad_counts(ap) >= bad0 + 2 * WORST_PER_LINK


# -- the real daemon, threaded and in lockstep ---------------------------------------------
@pytest.fixture(scope="module")
def rig():
    r = Rig(FENCE)
    yield r
    r.close()


@given(data=st.lists(st.one_of(datagrams(), messages().map(pack)), min_size=1, max_size=6),
       link=st.sampled_from(["gcs", "onboard"]))
@fuzz_settings(100)
def test_burst_on_the_lockstep_daemon(rig, fuzz_record, data, link):
    peer = rig.gcs if link == "gcs" else rig.companion
    for d in data:
        peer.send_raw(d)
    rig.step()
    fuzz_record(f"autopilot lockstep {link}: burst", len(data))
    assert rig.alive()


def test_after_the_bursts_the_vehicle_still_arms_and_takes_off(rig):
    """After a burst of its own (and whatever the burst test sent first, in any order):
    the same daemon flies."""
    rng = random.Random(13)
    for k in range(60):
        peer = rig.gcs if k % 2 else rig.companion
        peer.send_raw(rng.randbytes(rng.randint(0, 600)))
        if k % 10 == 0:
            rig.step()
    rig.step()
    assert rig.alive()
    # put back what a hostile but valid input may legally have changed
    for name, value in (("MAV_SYS_ID", 1), ("ATT_W_ALIGN", 4.0), ("MPC_THR_MAX", 0.95)):
        rig.gcs.send(M.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                 M.MAV_PARAM_TYPE_REAL32))
    rig.gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                                                21196, 0, 0, 0, 0, 0))
    rig.step(50)
    rig.fly()
    assert rig.d.core.commander.armed and not rig.d.core.commander.landed
    assert not any(math.isnan(v) for v in rig.d.core.commander.pos_cmd_ned_m)
    assert rig.alive()


def test_a_handler_that_raises_drops_its_message_not_the_autopilot():
    """The last line of defence: a message whose handler raises (a bug the fuzzers have
    not found yet) is dropped and counted, and the next message is handled."""
    a = Autopilot()
    try:
        a.tick(2)

        def broken(m, link):
            raise ValueError("a handler bug")

        a.d.command = broken  # type: ignore[method-assign]
        a.send("gcs", pack(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
        a.send("gcs", pack(M.MAVLink_timesync_message(0, 4242)))
        a.sent.clear()
        a.tick()
        assert a.d.handler_errors == 1
        assert any(m.get_type() == "TIMESYNC" and m.ts1 == 4242 for m in a.sent)
    finally:
        a.close()
