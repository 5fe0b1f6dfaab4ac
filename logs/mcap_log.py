"""The flight log as MCAP: records (:mod:`logs.records`) in, channels out, and back.

Channels (message ``log_time`` = vehicle time, ``publish_time`` = wall time when written,
``sequence`` = the control step that consumed or produced the message):

- ``/mavlink/gcs/in/<ip>:<port>``, ``/mavlink/gcs/out[/<ip>:<port>]``, ``/mavlink/sim/in``,
  ``/mavlink/sim/out``: raw MAVLink 2 frames (schema ``mavlink.v2.common``), ``out`` without
  an address went to every ground station.
- ``/fc/step``: one JSON record per control step: references, sliding variables, F_a, M_a,
  rotor speeds, mode, armed, state (ENU/FLU, SI).
- ``/fc/wall_clock``, ``/fc/tick``: the wall-clock inputs, for exact replay.
- ``/fc/events``, ``/fc/params``, ``/fc/mode``: events, parameter values, mode changes.
- ``/log`` (foxglove.Log), ``/tf`` (foxglove.FrameTransform, world → fofro),
  ``/vehicle/pose`` and ``/vehicle/target`` (foxglove.PoseInFrame): what Foxglove shows
  without configuration, at 50 Hz of vehicle time. Foxglove's world is ENU and its body FLU,
  like the controller's, so only the quaternion order changes (scalar last).
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from fofro_fc import __version__
from fofro_fc.frames import scalar_last
from fofro_fc.modes import FlightMode
from logs.records import (
    BROADCAST,
    STEP_FIELDS,
    STEP_RECORD,
    Kind,
    encode_json,
    pack_address,
    unpack_address,
)  # fmt: skip

_DOUBLE = struct.Struct("<d")
WRITER_LIBRARY = "fofro logs"
CHUNK_BYTES = 256 * 1024  # at 1× real time about 0.2 s of log per chunk
FOXGLOVE_PERIOD_STEPS = 20  # 50 Hz at 1 kHz
MAVLINK_SCHEMA = "mavlink.v2.common"
MAVLINK_ENCODING = "mavlink2"
_SEVERITY_TO_FOXGLOVE = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # MAV_SEVERITY → foxglove.Log level

_STEP_SCHEMA = {
    "title": "fofro.ControlStep",
    "description": "One 1 kHz control step of the FOFRO FC, paper frames: ENU global, FLU body, SI units.",
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "time_s": {"type": "number", "description": "vehicle time"},
        "mode": {"type": "string"},
        "armed": {"type": "boolean"},
        **{
            name: {"type": "array", "items": {"type": "number"}, "description": text}
            for name, text in (
                ("pos_d", "P_d, m"), ("vel_d", "V_d, m/s"), ("acc_d", "A_d, m/s^2"), ("q_d", "Q_d, body→ENU"),
                ("omega_d", "ω_d, rad/s"), ("omega_dot_d", "ω̇_d, rad/s^2"),
                ("S", "attitude sliding variable (45)"),
                ("S_prime", "position sliding variable (56)"), ("F", "F_a, N, FLU"), ("M", "M_a, N·m, FLU"),
                ("rotor_speed", "Ω_1..Ω_12, airframe units"), ("pos", "P, m"), ("vel", "V, m/s"),
                ("q", "Q, body→ENU"), ("omega", "ω, rad/s, FLU"),
            )
        },
    },
}  # fmt: skip
_STEP_GROUPS = (
    ("pos_d", 2, 5), ("vel_d", 5, 8), ("acc_d", 8, 11), ("q_d", 11, 15), ("omega_d", 15, 18),
    ("omega_dot_d", 18, 21), ("S", 21, 24), ("S_prime", 24, 27), ("F", 27, 30), ("M", 30, 33),
    ("rotor_speed", 33, 45), ("pos", 45, 48), ("vel", 48, 51), ("q", 51, 55), ("omega", 55, 58),
)  # fmt: skip
assert _STEP_GROUPS[-1][2] == len(STEP_FIELDS)


def foxglove_schema(name: str) -> dict[str, object]:
    """A vendored Foxglove JSON Schema (logs/schemas/foxglove, MIT)."""
    text = resources.files("logs.schemas.foxglove").joinpath(f"{name}.json").read_text()
    return json.loads(text)


def step_to_json(step: int, time_us: int, values: tuple[float, ...]) -> dict[str, object]:
    try:
        mode = FlightMode.from_custom_mode(int(values[0])).name
    except ValueError:
        mode = str(int(values[0]))
    out: dict[str, object] = {"step": step, "time_s": time_us * 1e-6, "mode": mode, "armed": values[1] != 0.0}
    for name, a, b in _STEP_GROUPS:
        out[name] = list(values[a:b])
    return out


def step_from_json(value: dict[str, object]) -> tuple[float, ...]:
    """The STEP_RECORD tuple back from ``/fc/step`` JSON (floats round-trip exactly)."""
    mode = (
        FlightMode[value["mode"]].custom_mode
        if value["mode"] in FlightMode.__members__
        else int(value["mode"])
    )
    flat = [float(mode), 1.0 if value["armed"] else 0.0]
    for name, _, _ in _STEP_GROUPS:
        flat.extend(value[name])  # type: ignore[arg-type]
    return tuple(flat)


def _stamp(time_us: int) -> dict[str, int]:
    return {"sec": time_us // 1_000_000, "nsec": (time_us % 1_000_000) * 1000}


class McapLogWriter:
    """Turns the record stream into an MCAP file (see the module docstring)."""

    def __init__(self, output: str | Path | BinaryIO, chunk_bytes: int = CHUNK_BYTES) -> None:
        self._file = open(output, "wb") if isinstance(output, str | Path) else output  # noqa: SIM115
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"{WRITER_LIBRARY} {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._metadata: dict[str, object] | None = None

    def _channel(self, topic: str, schema: str, encoding: str = "json") -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                if schema == MAVLINK_SCHEMA:
                    data = encode_json(
                        {"protocol": "MAVLink 2", "dialect": "common", "framing": "one frame per message"}
                    )
                    sid = self._writer.register_schema(schema, "mavlink-dialect", data)
                elif schema.startswith("foxglove."):
                    sid = self._writer.register_schema(
                        schema, "jsonschema", encode_json(foxglove_schema(schema.split(".", 1)[1]))
                    )
                elif schema == "fofro.ControlStep":
                    sid = self._writer.register_schema(schema, "jsonschema", encode_json(_STEP_SCHEMA))
                else:
                    sid = self._writer.register_schema(schema, "jsonschema", encode_json({"type": "object"}))
                self._schemas[schema] = sid
            cid = self._writer.register_channel(topic, encoding, sid)
            self._channels[topic] = cid
        return cid

    def _put(
        self, topic: str, schema: str, step: int, time_us: int, data: bytes, encoding: str = "json"
    ) -> None:
        self._writer.add_message(
            self._channel(topic, schema, encoding), time_us * 1000, data, time.time_ns(), step & 0xFFFFFFFF
        )

    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        """One record of the FC's stream."""
        if kind == Kind.META:
            meta = json.loads(payload)
            self._metadata = meta
            self._writer.add_metadata(
                "fofro", {k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items()}
            )
            for name, value in meta.get("parameters", {}).items():
                self._put(
                    "/fc/params",
                    "fofro.Parameter",
                    step,
                    time_us,
                    encode_json({"name": name, "value": value}),
                )
        elif kind in (Kind.GCS_IN, Kind.GCS_OUT):
            addr, frame = unpack_address(payload)
            base = "/mavlink/gcs/in" if kind == Kind.GCS_IN else "/mavlink/gcs/out"
            topic = base if addr == BROADCAST else f"{base}/{addr[0]}:{addr[1]}"
            self._put(topic, MAVLINK_SCHEMA, step, time_us, frame, MAVLINK_ENCODING)
        elif kind in (Kind.SIM_IN, Kind.SIM_OUT):
            topic = "/mavlink/sim/in" if kind == Kind.SIM_IN else "/mavlink/sim/out"
            self._put(topic, MAVLINK_SCHEMA, step, time_us, payload, MAVLINK_ENCODING)
        elif kind in (Kind.WALL, Kind.TICK):
            topic = "/fc/wall_clock" if kind == Kind.WALL else "/fc/tick"
            (wall,) = _DOUBLE.unpack(payload)
            self._put(topic, "fofro.WallClock", step, time_us, encode_json({"wall_s": wall}))
        elif kind == Kind.STEP:
            values = STEP_RECORD.unpack(payload)
            self._put(
                "/fc/step",
                "fofro.ControlStep",
                step,
                time_us,
                encode_json(step_to_json(step, time_us, values)),
            )
            if step % FOXGLOVE_PERIOD_STEPS == 0:
                self._foxglove_poses(step, time_us, values)
        elif kind == Kind.EVENT:
            self._event(step, time_us, json.loads(payload), payload)

    def _event(self, step: int, time_us: int, event: dict[str, object], raw: bytes) -> None:
        self._put("/fc/events", "fofro.Event", step, time_us, raw)
        if event.get("type") == "param":
            self._put(
                "/fc/params",
                "fofro.Parameter",
                step,
                time_us,
                encode_json({"name": event["name"], "value": event["value"]}),
            )
        elif event.get("type") == "mode":
            self._put("/fc/mode", "fofro.ModeChange", step, time_us, raw)
        elif event.get("type") == "statustext":
            log = {
                "timestamp": _stamp(time_us), "level": _SEVERITY_TO_FOXGLOVE.get(int(event["severity"]), 2),
                "message": event["text"], "name": "fofro_fc", "file": "", "line": 0,
            }  # fmt: skip
            self._put("/log", "foxglove.Log", step, time_us, encode_json(log))

    def _foxglove_poses(self, step: int, time_us: int, v: tuple[float, ...]) -> None:
        stamp = _stamp(time_us)
        qx, qy, qz, qw = scalar_last((v[51], v[52], v[53], v[54]))
        position = {"x": v[45], "y": v[46], "z": v[47]}
        orientation = {"x": qx, "y": qy, "z": qz, "w": qw}
        tf = {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "fofro",
              "translation": position, "rotation": orientation}  # fmt: skip
        self._put("/tf", "foxglove.FrameTransform", step, time_us, encode_json(tf))
        pose = {
            "timestamp": stamp,
            "frame_id": "world",
            "pose": {"position": position, "orientation": orientation},
        }
        self._put("/vehicle/pose", "foxglove.PoseInFrame", step, time_us, encode_json(pose))
        tx, ty, tz, tw = scalar_last((v[11], v[12], v[13], v[14]))
        target = {
            "timestamp": stamp,
            "frame_id": "world",
            "pose": {
                "position": {"x": v[2], "y": v[3], "z": v[4]},
                "orientation": {"x": tx, "y": ty, "z": tz, "w": tw},
            },
        }
        self._put("/vehicle/target", "foxglove.PoseInFrame", step, time_us, encode_json(target))

    def flush(self) -> None:
        """End the current chunk and push it to the file (crash safety)."""
        self._writer.flush()
        self._file.flush()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


# -- reading ------------------------------------------------------------------------------


class LogFormatError(ValueError):
    """Not a FOFRO flight log; the message names the problem."""


@dataclass
class LogRecord:
    kind: Kind
    step: int
    time_us: int
    payload: bytes
    topic: str


@dataclass
class FlightLog:
    """A log read back best-effort: whatever precedes a truncation or corruption."""

    path: Path
    metadata: dict[str, object]
    records: list[LogRecord] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)
    truncated: str | None = None  # why reading stopped early, or None

    def of(self, *kinds: Kind) -> Iterator[LogRecord]:
        wanted = set(kinds)
        return (r for r in self.records if r.kind in wanted)


def _record_from_message(topic: str, msg: Message) -> LogRecord | None:
    step, time_us = msg.sequence, msg.log_time // 1000
    if topic.startswith("/mavlink/"):
        parts = topic.split("/")  # ['', 'mavlink', link, direction, addr?]
        link, direction = parts[2], parts[3]
        if link == "sim":
            return LogRecord(
                Kind.SIM_IN if direction == "in" else Kind.SIM_OUT, step, time_us, msg.data, topic
            )
        addr = BROADCAST
        if len(parts) > 4:
            host, _, port = parts[4].rpartition(":")
            addr = (host, int(port))
        kind = Kind.GCS_IN if direction == "in" else Kind.GCS_OUT
        return LogRecord(kind, step, time_us, pack_address(addr) + msg.data, topic)
    if topic in ("/fc/wall_clock", "/fc/tick"):
        wall = json.loads(msg.data)["wall_s"]
        kind = Kind.WALL if topic == "/fc/wall_clock" else Kind.TICK
        return LogRecord(kind, step, time_us, _DOUBLE.pack(wall), topic)
    if topic == "/fc/step":
        return LogRecord(
            Kind.STEP, step, time_us, STEP_RECORD.pack(*step_from_json(json.loads(msg.data))), topic
        )
    if topic == "/fc/events":
        return LogRecord(Kind.EVENT, step, time_us, msg.data, topic)
    return None


def read_log(path: str | Path) -> FlightLog:
    """Read a FOFRO MCAP log in file order, best-effort: a truncated or damaged file yields
    everything before the damage and says where reading stopped. Raises LogFormatError for a
    file that is not an MCAP at all, or an MCAP that is not a FOFRO flight log."""
    path = Path(path)
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open: {exc.strerror}") from None
    with fh:
        head = fh.read(8)
        if len(head) == 0:
            raise LogFormatError(f"{path}: empty file")
        if head != b"\x89MCAP0\r\n":
            raise LogFormatError(f"{path}: not an MCAP file (bad magic)")
        fh.seek(0)
        log = FlightLog(path, {})
        channels: dict[int, str] = {}
        ours = False
        try:
            for record in StreamReader(fh, validate_crcs=True).records:
                if isinstance(record, Header):
                    ours = record.library.startswith(WRITER_LIBRARY)
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, "?")
                    log.topics[topic] = log.topics.get(topic, 0) + 1
                    rec = _record_from_message(topic, record)
                    if rec is not None:
                        log.records.append(rec)
                elif isinstance(record, Metadata) and record.name == "fofro":
                    log.metadata = {k: _maybe_json(v) for k, v in record.metadata.items()}
                elif isinstance(record, Schema):
                    continue
        except (McapError, EOFError, ValueError, KeyError, struct.error, OSError) as exc:
            log.truncated = _damage(exc)
    if not log.metadata and ours and log.truncated:
        return log  # our file, cut before its metadata: nothing to recover, but say so
    if not log.metadata:
        raise LogFormatError(
            f"{path}: an MCAP file, but not a FOFRO flight log (no 'fofro' metadata)"
            + (f"; reading stopped early: {log.truncated}" if log.truncated else "")
        )
    return log


def _damage(exc: Exception) -> str:
    """Why reading stopped, in words."""
    text = f"{type(exc).__name__}: {exc}".rstrip(": ")
    if isinstance(exc, EOFError | struct.error) or "EndOfFile" in text:
        return f"the file ends in the middle of a record ({text})"
    if "crc" in text.lower():
        return f"a checksum does not match: corrupt data ({text})"
    return text


def _maybe_json(text: str) -> object:
    try:
        return json.loads(text)
    except ValueError:
        return text
