"""The Foxglove channels of a real flight log: every message validates against the vendored
Foxglove JSON Schemas, each channel carries exactly that schema under its Foxglove name, and
poses are ENU/FLU with unit, scalar-last quaternions matching the control step's state."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

import logs
from logs.mcap_log import read_log
from logs.records import STEP_FIELDS, STEP_RECORD, Kind

SCHEMA_DIR = Path(logs.__file__).parent / "schemas" / "foxglove"
CHANNELS = {
    "/tf": "FrameTransform",
    "/vehicle/pose": "PoseInFrame",
    "/vehicle/target": "PoseInFrame",
    "/log": "Log",
}


def vendored(name: str) -> dict[str, object]:
    return json.loads((SCHEMA_DIR / f"{name}.json").read_text())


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
    schema = vendored(name)
    validator_class = jsonschema.validators.validator_for(schema, default=jsonschema.Draft7Validator)
    validator_class.check_schema(schema)
    validator = validator_class(schema)
    messages = foxglove_messages[topic]
    assert messages, f"no {topic} messages"
    for mcap_schema, _, value in messages:
        assert mcap_schema.name == f"foxglove.{name}"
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
