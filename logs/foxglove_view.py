"""What a Foxglove user sees of a flight: the Foxglove channels of the FC's record stream
(:mod:`fofro_fc.recording`), built once here for both the MCAP log (:mod:`logs.mcap_log`) and
the live server (:mod:`logs.foxglove_live`), so that the two carry the same topics, schemas
and messages.

Channels (JSON; message time = vehicle time; poses ENU world, FLU body, like the controller,
so only the quaternion order changes: scalar last):

- ``/tf`` (foxglove.FrameTransform): world → ``fofro``, the body frame.
- ``/vehicle/pose``, ``/vehicle/target`` (foxglove.PoseInFrame): P, Q and P_d, Q_d.
- ``/vehicle/model`` (foxglove.SceneUpdate): the vehicle's 3D model in the body frame
  (:mod:`logs.vehicle_model`), at the first step and every ``MODEL_PERIOD_US`` after, so that a
  client that joins late, or seeks, has it within a second.
- ``/vehicle/rotors`` (fofro.RotorSpeeds): Ω_1..Ω_12, airframe units.
- ``/vehicle/tracking_error`` (fofro.TrackingError): P − P_d and Q_e = Q_d⁻¹ ⊗ Q (36), the
  quantities of Fig. 5.
- ``/vehicle/mode`` (fofro.VehicleMode): mode, armed state and active failsafe.
- ``/log`` (foxglove.Log): every STATUSTEXT.

The periodic channels go at one message per ``PERIOD_STEPS`` control steps (50 Hz of vehicle
time at 1 kHz), on the steps that are multiples of it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from importlib import resources
from typing import Any

from fofro_core import quaternion
from fofro_core.constants import LOCALHOST
from fofro_core.frames import scalar_last
from fofro_core.modes import FlightMode
from fofro_fc.recording import STEP_GROUPS, STEP_INDEX, STEP_RECORD, Kind, encode_json
from logs.vehicle_model import arms_of, vehicle_scene

LIVE_HOST = LOCALHOST  # the live server serves loopback only
PERIOD_STEPS = 20  # 50 Hz of vehicle time at 1 kHz
MODEL_PERIOD_US = 1_000_000
_SEVERITY_TO_FOXGLOVE = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # MAV_SEVERITY → foxglove.Log level

CHANNELS: dict[str, str] = {
    "/tf": "foxglove.FrameTransform",
    "/vehicle/pose": "foxglove.PoseInFrame",
    "/vehicle/target": "foxglove.PoseInFrame",
    "/vehicle/model": "foxglove.SceneUpdate",
    "/vehicle/rotors": "fofro.RotorSpeeds",
    "/vehicle/tracking_error": "fofro.TrackingError",
    "/vehicle/mode": "fofro.VehicleMode",
    "/log": "foxglove.Log",
}
"""topic → schema name of every Foxglove channel."""

_MODE, _ARMED = STEP_INDEX["mode"], STEP_INDEX["armed"]
_POS, _Q, _POS_D, _Q_D, _OMEGA = (STEP_GROUPS[n] for n in ("pos", "q", "pos_d", "q_d", "rotor_speed"))

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_OWN_SCHEMAS: dict[str, dict[str, object]] = {
    "fofro.RotorSpeeds": {
        "title": "fofro.RotorSpeeds",
        "description": "Commanded rotor speeds Ω_1..Ω_12 (paper numbering), in the airframe's unit.",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "omega": {"type": "array", "items": {"type": "number"}, "minItems": 12, "maxItems": 12},
            "unit": {"type": "string"},
        },
    },
    "fofro.TrackingError": {
        "title": "fofro.TrackingError",
        "description": "Fig. 5's errors: P − P_d (ENU, m) and Q_e = Q_d⁻¹ ⊗ Q (36) with q0e ≥ 0.",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "position_m": _XYZ,
            "position_norm_m": {"type": "number"},
            "quaternion": {"type": "object", "properties": {k: {"type": "number"} for k in "wxyz"}},
            "attitude_rad": {"type": "number", "description": "2·atan2(‖q_e‖, |q0e|)"},
        },
    },
    "fofro.VehicleMode": {
        "title": "fofro.VehicleMode",
        "description": "Flight mode (PX4 names), armed state and the active failsafe ('' for none).",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "mode": {"type": "string"},
            "armed": {"type": "boolean"},
            "failsafe": {"type": "string"},
        },
    },
}


def vendored_schema(name: str) -> dict[str, object]:
    """A vendored Foxglove JSON Schema (logs/schemas/foxglove, MIT) by its bare name."""
    text = resources.files("logs.schemas.foxglove").joinpath(f"{name}.json").read_text()
    return json.loads(text)


def channel_schema(name: str) -> dict[str, object] | None:
    """The JSON Schema of a Foxglove-view schema name (``foxglove.*`` or ours), else None."""
    if name.startswith("foxglove."):
        return vendored_schema(name.split(".", 1)[1])
    return _OWN_SCHEMAS.get(name)


def stamp(time_us: int) -> dict[str, int]:
    """Vehicle time as a Foxglove ``time``."""
    return {"sec": time_us // 1_000_000, "nsec": (time_us % 1_000_000) * 1000}


def _xyzw(q: tuple[float, float, float, float]) -> dict[str, float]:
    x, y, z, w = scalar_last(q)
    return {"x": x, "y": y, "z": z, "w": w}


Messages = list[tuple[str, bytes]]
_NONE: Messages = []


class FoxgloveView:
    """Turns records into Foxglove messages: :meth:`messages` returns ``(topic, JSON)`` pairs
    for one record (most records give none). Stateful only in what a record alone does not
    say: the airframe (from META), the active failsafe (from mode events), the model's next
    due time."""

    def __init__(self) -> None:
        self._arms: tuple[float, float] | None = None  # L_1, L_2 of the airframe, for the model
        self._airframe_name = ""
        self._failsafe = ""
        self._model_due_us: int | None = None

    @staticmethod
    def wants(kind: int, step: int) -> bool:
        """Whether a record can give messages (the others need not be fed)."""
        return kind == Kind.EVENT or kind == Kind.META or (kind == Kind.STEP and step % PERIOD_STEPS == 0)

    def messages(self, kind: int, step: int, time_us: int, payload: bytes) -> Messages:
        if kind == Kind.STEP:
            return self._step(step, time_us, payload) if step % PERIOD_STEPS == 0 else _NONE
        if kind == Kind.EVENT:
            return self._event(time_us, json.loads(payload))
        if kind == Kind.META:
            airframe = json.loads(payload).get("airframe")
            self._arms = arms_of(airframe)  # None: no model (a log without a valid airframe)
            self._airframe_name = str(airframe.get("name", "")) if isinstance(airframe, Mapping) else ""
            self._model_due_us = None
        return _NONE

    def _event(self, time_us: int, event: Mapping[str, Any]) -> Messages:
        if event.get("type") == "mode":
            self._failsafe = str(event.get("failsafe") or "")
        elif event.get("type") == "statustext":
            log = {
                "timestamp": stamp(time_us), "level": _SEVERITY_TO_FOXGLOVE.get(int(event["severity"]), 2),
                "message": event["text"], "name": "fofro_fc", "file": "", "line": 0,
            }  # fmt: skip
            return [("/log", encode_json(log))]
        return _NONE

    def _step(self, step: int, time_us: int, payload: bytes) -> Messages:
        v = STEP_RECORD.unpack(payload)
        ts = stamp(time_us)
        x, y, z = v[_POS]
        x_d, y_d, z_d = v[_POS_D]
        q0, q1, q2, q3 = v[_Q]
        d0, d1, d2, d3 = v[_Q_D]
        q, q_d = (q0, q1, q2, q3), (d0, d1, d2, d3)
        position = {"x": x, "y": y, "z": z}
        orientation = _xyzw(q)
        tf = {"timestamp": ts, "parent_frame_id": "world", "child_frame_id": "fofro",
              "translation": position, "rotation": orientation}  # fmt: skip
        pose = {
            "timestamp": ts,
            "frame_id": "world",
            "pose": {"position": position, "orientation": orientation},
        }
        target = {
            "timestamp": ts,
            "frame_id": "world",
            "pose": {"position": {"x": x_d, "y": y_d, "z": z_d}, "orientation": _xyzw(q_d)},
        }
        ex, ey, ez = x - x_d, y - y_d, z - z_d
        q_e = quaternion.multiply(quaternion.conjugate(q_d), q)  # (36)
        if q_e[0] < 0.0:  # the hemisphere q0e ≥ 0 (ERRATA 15)
            q_e = (-q_e[0], -q_e[1], -q_e[2], -q_e[3])
        error = {
            "timestamp": ts,
            "position_m": {"x": ex, "y": ey, "z": ez},
            "position_norm_m": math.sqrt(ex * ex + ey * ey + ez * ez),
            "quaternion": {"w": q_e[0], "x": q_e[1], "y": q_e[2], "z": q_e[3]},
            "attitude_rad": 2.0 * math.atan2(math.sqrt(q_e[1] ** 2 + q_e[2] ** 2 + q_e[3] ** 2), q_e[0]),
        }
        try:
            mode_name = FlightMode.from_custom_mode(int(v[_MODE])).name
        except ValueError:
            mode_name = str(int(v[_MODE]))
        mode = {"timestamp": ts, "mode": mode_name, "armed": v[_ARMED] != 0.0, "failsafe": self._failsafe}
        rotors = {"timestamp": ts, "omega": list(v[_OMEGA]), "unit": "airframe unit"}
        out = [
            ("/tf", encode_json(tf)),
            ("/vehicle/pose", encode_json(pose)),
            ("/vehicle/target", encode_json(target)),
            ("/vehicle/tracking_error", encode_json(error)),
            ("/vehicle/rotors", encode_json(rotors)),
            ("/vehicle/mode", encode_json(mode)),
        ]
        arms = self._arms
        if arms is not None and (self._model_due_us is None or time_us >= self._model_due_us):
            self._model_due_us = time_us + MODEL_PERIOD_US
            scene = vehicle_scene(arms[0], arms[1], self._airframe_name, ts)
            out.append(("/vehicle/model", encode_json(scene)))
        return out
