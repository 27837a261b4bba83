"""Fuzzing ``gcs log analyze`` with hostile tlogs: a plausible flight whose messages carry
NaN, infinite and extreme fields, with time stamps out of order, records cut or
overwritten with random bytes. The analysis must either give a document that is valid
JSON (no NaN: ``--json`` writes it with ``allow_nan=False``) or refuse the file with the
errors the CLI turns into one line; nothing else may escape."""

from __future__ import annotations

import json
import random

from hypothesis import given
from hypothesis import strategies as st

from gcs_cli.log_cli import analyze_file
from tests.fuzz.conftest import fuzz_settings
from tests.fuzz.strategies import message_of
from tests.gcs_cli import tlog_fixtures as fx
from wire.tlog import TlogError

M = fx.mavlink
HOSTILE_TYPES = [M.MAVLink_heartbeat_message, M.MAVLink_extended_sys_state_message,
                 M.MAVLink_command_long_message, M.MAVLink_local_position_ned_message,
                 M.MAVLink_position_target_local_ned_message,
                 M.MAVLink_hil_state_quaternion_message,
                 M.MAVLink_vision_position_estimate_message,
                 M.MAVLink_named_value_float_message, M.MAVLink_home_position_message,
                 M.MAVLink_statustext_message, M.MAVLink_scaled_pressure_message]


def _flight() -> fx.TlogBuilder:
    b = fx.sinusoid_hover(duration_s=12.0, rate_hz=20.0)
    for k in range(13):
        fx.heartbeat(b, float(k), armed=0 < k < 12)
    fx.home_position(b, 0.0)
    return b


@given(hostile=st.lists(st.tuples(st.floats(-5.0, 20.0), st.sampled_from(HOSTILE_TYPES)
                                  .flatmap(message_of)), max_size=12),
       seed=st.integers(0, 2**32), cut=st.booleans(), scramble=st.integers(0, 3))
@fuzz_settings(60)
def test_hostile_tlogs_are_analysed_or_refused_in_one_line(tmp_path_factory, fuzz_record,
                                                           hostile, seed, cut, scramble):
    b = _flight()
    for t_s, msg in hostile:
        b.add(t_s, msg)
    data = bytearray(b.data())
    rng = random.Random(seed)
    for _ in range(scramble):  # random bytes over a record, or a time stamp out of order
        i = rng.randrange(len(data) - 16)
        data[i:i + 12] = rng.randbytes(12)
    if cut:
        data = data[:rng.randrange(len(data))]
    path = tmp_path_factory.mktemp("tlog") / "hostile.tlog"
    path.write_bytes(bytes(data))
    fuzz_record("gcs log analyze: hostile tlogs")
    try:
        doc = analyze_file(path)
    except (TlogError, ValueError):
        return  # the CLI prints these as one line "gcs: FILE: ..." and exits 1
    json.dumps(doc, allow_nan=False)
