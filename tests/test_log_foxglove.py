"""The Foxglove channels of a real flight log: every message validates against the vendored
Foxglove JSON Schemas (or our own, for the fofro.* ones), each channel carries exactly that
schema under its name, poses are ENU/FLU with unit, scalar-last quaternions matching the
control step's state, the tracking errors are Fig. 5's (the plots' numpy computation), and the
3D model's rotors are where (3)-(4) put them (checked against Γ₀ (18))."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import given, reject
from hypothesis import strategies as st
from mcap.reader import make_reader

import logs
from fofro_core import airframe as airframe_mod
from fofro_fc.recording import STEP_FIELDS, STEP_RECORD, Kind
from logs.foxglove_view import CHANNELS, channel_schema
from logs.mcap_log import read_log
from logs.plot import step_table, tracking_errors
from logs.vehicle_model import rotor_layout

SCHEMA_DIR = Path(logs.__file__).parent / "schemas" / "foxglove"


def expected_schema(name: str) -> dict[str, object]:
    """The vendored file for foxglove.* schemas (read here, not through the code under test)."""
    if name.startswith("foxglove."):
        return json.loads((SCHEMA_DIR / f"{name.split('.', 1)[1]}.json").read_text())
    schema = channel_schema(name)
    assert schema is not None
    return schema


@pytest.fixture(scope="module")
def foxglove_messages(short_flight_log: Path) -> dict[str, list[tuple[object, object, dict]]]:
    """topic → [(schema record, message record, decoded JSON)] for the Foxglove topics."""
    out: dict[str, list[tuple[object, object, dict]]] = {topic: [] for topic in CHANNELS}
    with short_flight_log.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(topics=list(CHANNELS)):
            out[channel.topic].append((schema, message, json.loads(message.data)))
    return out


def test_licence_is_vendored() -> None:
    assert "MIT" in (SCHEMA_DIR / "LICENSE").read_text()


@pytest.mark.parametrize("topic", sorted(CHANNELS))
def test_every_message_validates_against_the_vendored_schema(
    topic: str, foxglove_messages: dict[str, list[tuple[object, object, dict]]]
) -> None:
    name = CHANNELS[topic]
    schema = expected_schema(name)
    validator_class = jsonschema.validators.validator_for(schema, default=jsonschema.Draft7Validator)
    validator_class.check_schema(schema)
    validator = validator_class(schema)
    messages = foxglove_messages[topic]
    assert messages, f"no {topic} messages"
    for mcap_schema, _, value in messages:
        assert mcap_schema.name == name
        assert mcap_schema.encoding == "jsonschema"
        assert json.loads(mcap_schema.data) == schema
        errors = sorted(validator.iter_errors(value), key=str)
        assert not errors, f"{topic}: {errors[0].message} in {value}"


def test_poses_are_enu_flu_scalar_last_and_match_the_step_record(
    short_flight_log: Path, foxglove_messages: dict[str, list[tuple[object, object, dict]]]
) -> None:
    steps = {rec.step: STEP_RECORD.unpack(rec.payload) for rec in read_log(short_flight_log).of(Kind.STEP)}
    ix = {name: i for i, name in enumerate(STEP_FIELDS)}
    rate_hz = len(foxglove_messages["/vehicle/pose"]) / (max(steps) * 1e-3)
    assert rate_hz == pytest.approx(50.0, rel=0.05)
    for topic, pos_names, q_names in (
        ("/vehicle/pose", ("X", "Y", "Z"), ("q0", "q1", "q2", "q3")),
        ("/vehicle/target", ("pos_d_x", "pos_d_y", "pos_d_z"), ("q_d_0", "q_d_1", "q_d_2", "q_d_3")),
    ):
        for _, message, value in foxglove_messages[topic]:
            v = steps[message.sequence]
            assert value["frame_id"] == "world"
            stamp = value["timestamp"]
            assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == message.log_time
            p, q = value["pose"]["position"], value["pose"]["orientation"]
            assert (p["x"], p["y"], p["z"]) == tuple(v[ix[n]] for n in pos_names)
            w, x, y, z = (v[ix[n]] for n in q_names)  # the controller's scalar-first body→ENU
            assert (q["x"], q["y"], q["z"], q["w"]) == (x, y, z, w)
            assert math.sqrt(x * x + y * y + z * z + w * w) == pytest.approx(1.0, abs=1e-6)
    # The paper's start attitude is level, nose east: the identity rotation ENU ← FLU.
    first = foxglove_messages["/vehicle/pose"][0][2]["pose"]["orientation"]
    assert (first["x"], first["y"], first["z"], first["w"]) == pytest.approx((0, 0, 0, 1), abs=1e-6)


def test_transform_is_world_to_body_and_equals_the_pose(
    foxglove_messages: dict[str, list[tuple[object, object, dict]]],
) -> None:
    poses = {m.sequence: v for _, m, v in foxglove_messages["/vehicle/pose"]}
    assert len(foxglove_messages["/tf"]) == len(poses)
    for _, message, tf in foxglove_messages["/tf"]:
        assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "fofro")
        pose = poses[message.sequence]["pose"]
        assert tf["translation"] == pose["position"] and tf["rotation"] == pose["orientation"]


def test_log_channel_carries_the_statustexts(
    short_flight_log: Path, foxglove_messages: dict[str, list[tuple[object, object, dict]]]
) -> None:
    texts = [
        json.loads(r.payload)["text"]
        for r in read_log(short_flight_log).of(Kind.EVENT)
        if json.loads(r.payload)["type"] == "statustext"
    ]
    assert [v["message"] for _, _, v in foxglove_messages["/log"]] == texts
    assert "mode OFFBOARD" in texts


def test_tracking_errors_are_fig5s(
    short_flight_log: Path, foxglove_messages: dict[str, list[tuple[object, object, dict]]]
) -> None:
    log = read_log(short_flight_log)
    table = step_table(log.of(Kind.STEP))
    errors = tracking_errors(table)
    row = {step: i for i, step in enumerate(table.step)}
    messages = foxglove_messages["/vehicle/tracking_error"]
    assert len(messages) == len(foxglove_messages["/vehicle/pose"])
    for _, message, value in messages:
        i = row[message.sequence]
        p = value["position_m"]
        assert (p["x"], p["y"], p["z"]) == pytest.approx(tuple(errors.position_m[i]), abs=1e-12)
        assert value["position_norm_m"] == pytest.approx(errors.position_norm_m[i], abs=1e-12)
        q = value["quaternion"]
        assert (q["w"], q["x"], q["y"], q["z"]) == pytest.approx(tuple(errors.quaternion[i]), abs=1e-12)
        assert value["attitude_rad"] == pytest.approx(errors.attitude_rad[i], abs=1e-9)
    # The comparison is not vacuous: the errors are not all zero. (In lockstep the paper
    # mission tracks to about 3e-4 m at worst, so no larger floor is safe.)
    assert max(v["position_norm_m"] for _, _, v in messages) > 1e-7


def test_rotor_speeds_and_mode_are_the_steps(
    short_flight_log: Path, foxglove_messages: dict[str, list[tuple[object, object, dict]]]
) -> None:
    steps = {rec.step: STEP_RECORD.unpack(rec.payload) for rec in read_log(short_flight_log).of(Kind.STEP)}
    first = STEP_FIELDS.index("Omega_1")
    for _, message, value in foxglove_messages["/vehicle/rotors"]:
        assert value["omega"] == list(steps[message.sequence][first : first + 12])
    modes = [v["mode"] for _, _, v in foxglove_messages["/vehicle/mode"]]
    assert modes[0] == "HOLD" and "OFFBOARD" in modes
    assert any(v["armed"] for _, _, v in foxglove_messages["/vehicle/mode"])


def test_model_is_the_logged_airframe_once_a_second(
    short_flight_log: Path, foxglove_messages: dict[str, list[tuple[object, object, dict]]]
) -> None:
    models = foxglove_messages["/vehicle/model"]
    times_s = [m.log_time * 1e-9 for _, m, _ in models]
    assert times_s[0] == 0.0
    assert np.diff(times_s) == pytest.approx(1.0)
    entity = models[0][2]["entities"][0]
    assert (entity["frame_id"], entity["frame_locked"]) == ("fofro", True)
    paper = airframe_mod.paper()
    centres = {
        (c["pose"]["position"]["x"], c["pose"]["position"]["y"], c["pose"]["position"]["z"])
        for c in entity["cylinders"]
    }
    for rotor in rotor_layout(paper.arm_top_m, paper.arm_bottom_m):
        assert rotor.position_m in centres
    assert sorted(int(t["text"]) for t in entity["texts"]) == list(range(1, 13))


@given(st.floats(0.05, 2.0), st.floats(0.05, 2.0), st.floats(0.01, 5.0), st.floats(0.01, 5.0))
def test_rotor_layout_gives_gamma0(l1: float, l2: float, ct: float, cm: float) -> None:
    """Each rotor's column of Γ₀ (18) is its wrench per Ω²: C_T d_i and C_T r_i × d_i plus its
    reaction torque C_M s_i d_i, from the model's position r_i, axis d_i and sign s_i."""
    changes = {"arm_top_m": l1, "arm_bottom_m": l2, "thrust_coefficient": ct, "torque_coefficient": cm}
    try:
        airframe = airframe_mod.from_mapping(airframe_mod.paper().to_dict() | changes)
    except airframe_mod.AirframeError:  # Γ (22) singular: no such vehicle
        reject()
    gamma0 = airframe.gamma0()
    for rotor in rotor_layout(l1, l2):
        d, r = np.array(rotor.thrust_axis), np.array(rotor.position_m)
        column = np.concatenate([ct * d, ct * np.cross(r, d) + cm * rotor.torque_sign * d])
        np.testing.assert_allclose(column, gamma0[:, rotor.number - 1], atol=1e-12)


@pytest.mark.parametrize(
    "airframe",
    [None, {"name": "test-frame", "mass_kg": 1.5}, {"arm_top_m": "long", "arm_bottom_m": 0.1},
     {"arm_top_m": float("nan"), "arm_bottom_m": 0.1}, {"arm_top_m": -0.3, "arm_bottom_m": 0.1}],
)  # fmt: skip
def test_a_log_without_a_valid_airframe_gets_no_model_and_no_error(airframe: object) -> None:
    from fofro_fc.recording import encode_json
    from logs.foxglove_view import FoxgloveView

    view = FoxgloveView()
    view.messages(Kind.META, 0, 0, encode_json({"airframe": airframe}))
    values = [0.0] * len(STEP_FIELDS)
    values[STEP_FIELDS.index("q0")] = values[STEP_FIELDS.index("q_d_0")] = 1.0
    topics = [topic for topic, _ in view.messages(Kind.STEP, 0, 0, STEP_RECORD.pack(*values))]
    assert "/vehicle/pose" in topics and "/vehicle/model" not in topics
