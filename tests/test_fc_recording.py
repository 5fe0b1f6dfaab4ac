"""The FC's STEP record (fofro_fc.recording): the one packer puts every quantity where its name
says, and the MCAP /fc/step JSON carries each group under its name and back, bit for bit."""

from __future__ import annotations

import itertools
import json
import math
import pathlib
from collections.abc import Iterator

import pytest

from fofro_core import state as state_vector
from fofro_core.modes import FlightMode
from fofro_fc.recording import (
    STEP_FIELDS,
    STEP_GROUPS,
    STEP_INDEX,
    STEP_LAYOUT,
    STEP_RECORD,
    Kind,
    NullRecorder,
    pack_step,
)
from fofro_fc.reference import Reference
from logs.mcap_log import read_log, step_from_json, step_to_json
from logs.replay import replay

PRE_ISSUE_10_LOG = pathlib.Path(__file__).parent / "data" / "pre-issue-10-hold.mcap"

# Each quantity gets its own values, so that a field packed in the wrong place shows.
REF = Reference((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0), (0.5, -0.5, 0.5, -0.5), (10.0, 11.0, 12.0),
                (13.0, 14.0, 15.0))  # fmt: skip
S_ATT, S_POS = (16.0, 17.0, 18.0), (19.0, 20.0, 21.0)
FORCE, TORQUE = (22.0, 23.0, 24.0), (25.0, 26.0, 27.0)
SPEEDS = tuple(100.0 + i for i in range(12))
STATE = [200.0 + i for i in range(state_vector.SIZE)]
FORCE_ALLOCATED, TORQUE_ALLOCATED = (28.0, 29.0, 30.0), (31.0, 32.0, 33.0)


def _packed() -> tuple[float, ...]:
    payload = pack_step(
        FlightMode.LAND.custom_mode, True, REF, S_ATT, S_POS, FORCE, TORQUE, SPEEDS, STATE, FORCE_ALLOCATED,
        TORQUE_ALLOCATED, True,
    )  # fmt: skip
    return STEP_RECORD.unpack(payload)


def test_every_group_holds_what_its_name_says():
    v = _packed()
    expected = {
        "mode": (float(FlightMode.LAND.custom_mode),),
        "armed": (1.0,),
        "pos_d": REF.pos_enu_m,
        "vel_d": REF.vel_enu_mps,
        "acc_d": REF.acc_enu_mps2,
        "q_d": REF.q_d,
        "omega_d": REF.omega_d_radps,
        "omega_dot_d": REF.omega_dot_d_radps2,
        "S": S_ATT,
        "S_prime": S_POS,
        "F": FORCE,
        "M": TORQUE,
        "rotor_speed": SPEEDS,
        "pos": tuple(STATE[state_vector.POSITION]),
        "vel": tuple(STATE[state_vector.VELOCITY]),
        "q": tuple(STATE[state_vector.ATTITUDE]),
        "omega": tuple(STATE[state_vector.BODY_RATES]),
        "F_allocated": FORCE_ALLOCATED,
        "M_allocated": TORQUE_ALLOCATED,
        "saturated": (1.0,),
    }
    assert list(STEP_GROUPS) == list(expected)
    for name, values in expected.items():
        assert v[STEP_GROUPS[name]] == values, name


def test_fields_named_after_the_state_are_the_state():
    v = _packed()
    for i, name in enumerate(state_vector.FIELDS):
        assert v[STEP_INDEX[name]] == STATE[i]
    assert v[STEP_INDEX["Omega_12"]] == SPEEDS[11] and v[STEP_INDEX["Sp_2"]] == S_POS[1]


def test_layout_tiles_the_record():
    assert STEP_RECORD.size == 8 * len(STEP_FIELDS) == 8 * sum(len(g.fields) for g in STEP_LAYOUT)
    assert len(set(STEP_FIELDS)) == len(STEP_FIELDS)
    ends = [(part.start, part.stop) for part in STEP_GROUPS.values()]
    assert ends[0][0] == 0 and ends[-1][1] == len(STEP_FIELDS)
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ends))


def test_disarmed_step_packs_armed_zero():
    payload = pack_step(
        FlightMode.HOLD.custom_mode, False, REF, S_ATT, S_POS, FORCE, TORQUE, SPEEDS, STATE, FORCE, TORQUE,
        False,
    )  # fmt: skip
    values = STEP_RECORD.unpack(payload)
    assert values[STEP_INDEX["armed"]] == 0.0 and values[STEP_INDEX["saturated"]] == 0.0


def test_step_json_by_name_and_back_exactly():
    v = list(_packed())
    v[STEP_INDEX["F_x"]] = math.pi / 3.0  # a value with all 53 bits in use
    values = tuple(v)
    doc = step_to_json(7, 7000, values)
    assert doc["mode"] == "LAND" and doc["armed"] is True and doc["step"] == 7
    assert doc["saturated"] is True and doc["F_allocated"] == list(FORCE_ALLOCATED)
    assert doc["q"] == list(STATE[state_vector.ATTITUDE]) and doc["F"][0] == math.pi / 3.0
    assert step_from_json(doc) == values


def test_a_step_logged_before_the_allocated_wrench_reads_back_as_unsaturated():
    """A log from before issue 10 has no F_allocated, M_allocated or saturated: its FC allocated
    the commanded wrench, which is what they read back as."""
    doc = step_to_json(7, 7000, _packed())
    for name in ("F_allocated", "M_allocated", "saturated"):
        del doc[name]
    values = step_from_json(doc)
    assert values[STEP_GROUPS["F_allocated"]] == FORCE and values[STEP_GROUPS["M_allocated"]] == TORQUE
    assert values[STEP_INDEX["saturated"]] == 0.0
    assert values[: STEP_INDEX["Falloc_x"]] == _packed()[: STEP_INDEX["Falloc_x"]]


def test_a_log_from_before_the_allocated_wrench_reads_whole_and_replays_bit_for_bit():
    """tests/data/pre-issue-10-hold.mcap: the first 200 steps (armed in HOLD, then OFFBOARD) of
    a log the FC wrote before the STEP record had the allocated wrench, its MCAP messages
    copied verbatim. Every control step and every actuator frame to the simulator replays bit
    for bit. (Ground-station telemetry is not compared: the FC has since gained streams the
    old one did not send, MISSION_CURRENT, CURRENT_MODE and AVAILABLE_MODES_MONITOR.)"""
    log = read_log(PRE_ISSUE_10_LOG)
    assert log.truncated is None
    first = next(m for m in _raw_steps(PRE_ISSUE_10_LOG))
    assert "saturated" not in first and "F_allocated" not in first  # really the old format
    result = replay(log)
    for kind in (Kind.STEP, Kind.SIM_OUT):
        logged = [(r.step, r.time_us, r.payload) for r in log.of(kind)]
        replayed = [(r.step, r.time_us, r.payload) for r in result.replayed if r.kind == kind]
        assert len(logged) > 200 and replayed == logged, kind
    # The same comparison as `fofro log replay --compare control` makes it; all outputs differ.
    control = replay(log, control_only=True)
    assert control.divergence is None
    assert control.outputs_compared == len(list(log.of(Kind.STEP, Kind.SIM_OUT)))
    assert replay(log).divergence is not None


def test_replay_compare_control_from_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    from fofro.cli import main

    assert main(["log", "replay", "--compare", "control", str(PRE_ISSUE_10_LOG)]) == 0
    assert "replay matches the log bit for bit" in capsys.readouterr().out
    assert main(["log", "replay", str(PRE_ISSUE_10_LOG)]) == 1


def _raw_steps(path: pathlib.Path) -> Iterator[dict[str, object]]:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        for _, _channel, msg in make_reader(fh).iter_messages(topics=["/fc/step"]):
            yield json.loads(msg.data)


def test_null_recorder_keeps_tags_and_nothing_else():
    rec = NullRecorder()
    rec.step, rec.time_us = 3, 3000
    rec.record(Kind.STEP, b"x")
    rec.event({"type": "mode"})
    rec.maybe_flush()
    assert (rec.step, rec.time_us) == (3, 3000)
    assert vars(rec) == {"step": 3, "time_us": 3000}
