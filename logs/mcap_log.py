"""The flight log as MCAP: records (:mod:`fofro_fc.recording`) in, channels out, and back.
Writer and reader of the format live in one module (hence its length), so that they change
together; the batch codec is :mod:`logs.record_batch`.

Two containers (:data:`fofro_fc.recording.LOG_PROFILES`), both read by :func:`read_log`:

- lean (the default): the record stream, every record byte for byte, in columnar batches on
  ``/fc/records`` (one MCAP message per about one chunk); beside them the views below that
  are not records: ``/fc/params``, ``/fc/mode``, and the Foxglove channels.
- full: one MCAP message per record, on the channels below.

Channels (message ``log_time`` = vehicle time, ``publish_time`` = wall time when written,
``sequence`` = the control step that consumed or produced the message):

- ``/mavlink/gcs/in/<ip>:<port>``, ``/mavlink/gcs/out[/<ip>:<port>]``, ``/mavlink/sim/in``,
  ``/mavlink/sim/out``: raw MAVLink 2 frames (schema ``mavlink.v2.common``), ``out`` without
  an address went to every ground station.
- ``/fc/step``: one JSON record per recorded control step: references, sliding variables, F_a, M_a,
  rotor speeds, mode, armed, state (ENU/FLU, SI).
- ``/fc/wall_clock``, ``/fc/tick``: the wall-clock inputs, for exact replay.
- ``/fc/events``, ``/fc/params``, ``/fc/mode``: events, parameter values, mode changes.
- the Foxglove channels of :mod:`logs.foxglove_view` (``/tf``, ``/vehicle/pose``,
  ``/vehicle/target``, ``/vehicle/model``, ``/vehicle/rotors``, ``/vehicle/tracking_error``,
  ``/vehicle/mode``, ``/log``), the same as the live server's: what Foxglove shows without
  configuration, at 50 Hz of vehicle time (the lean profile's step records are exactly those).
- ``/fc/signing``: the signing verdicts of the signed frames of a GCS datagram, for exact
  replay (a log never holds the key; SETUP_SIGNING frames are kept with theirs redacted).
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from fofro_core import __version__
from fofro_core.modes import FlightMode
from fofro_core.signing import Verdict
from fofro_core.wire import HIL_ACTUATOR_CONTROLS
from fofro_fc.recording import (
    BROADCAST,
    GROUPS_ADDED_LATER,
    STEP_FIELDS,
    STEP_GROUPS,
    STEP_INDEX,
    STEP_LAYOUT,
    STEP_RECORD,
    Kind,
    encode_json,
    pack_address,
    unpack_address,
)  # fmt: skip
from logs.foxglove_view import CHANNELS as FOXGLOVE_CHANNELS
from logs.foxglove_view import FoxgloveView, channel_schema, stamp
from logs.record_batch import BATCH_ENCODING, BATCH_SCHEMA, Record, decode_batch, encode_batch

_DOUBLE = struct.Struct("<d")
BATCH_TOPIC = "/fc/records"
END_METADATA = "fofro.log_end"  # why a log ended before its flight did (the size limit)
WRITER_LIBRARY = "fofro logs"
CHUNK_BYTES = 256 * 1024  # at 1× real time about 0.2 s of log per chunk
MAVLINK_SCHEMA = "mavlink.v2.common"
MAVLINK_ENCODING = "mavlink2"

# In /fc/step JSON, mode is a string, armed and saturated are booleans and every other STEP
# group is an array.
_MODE, _ARMED, _SATURATED = STEP_INDEX["mode"], STEP_INDEX["armed"], STEP_INDEX["saturated"]
_FLAGS = {"armed": _ARMED, "saturated": _SATURATED}
_ARRAY_GROUPS = {name: part for name, part in STEP_GROUPS.items() if name not in ("mode", *_FLAGS)}
_SATURATED_DESCRIPTION = next(g.description for g in STEP_LAYOUT if g.name == "saturated")
_STEP_SCHEMA = {
    "title": "fofro.ControlStep",
    "description": "One 1 kHz control step of the FOFRO FC, paper frames: ENU global, FLU body, SI units.",
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "time_s": {"type": "number", "description": "vehicle time"},
        "mode": {"type": "string"},
        "armed": {"type": "boolean"},
        "saturated": {"type": "boolean", "description": _SATURATED_DESCRIPTION},
        **{
            group.name: {"type": "array", "items": {"type": "number"}, "description": group.description}
            for group in STEP_LAYOUT
            if group.name in _ARRAY_GROUPS
        },
    },
}


def step_to_json(step: int, time_us: int, values: tuple[float, ...]) -> dict[str, object]:
    try:
        mode = FlightMode.from_custom_mode(int(values[_MODE])).name
    except ValueError:
        mode = str(int(values[_MODE]))
    out: dict[str, object] = {
        "step": step, "time_s": time_us * 1e-6, "mode": mode, "armed": values[_ARMED] != 0.0,
        "saturated": values[_SATURATED] != 0.0,
    }  # fmt: skip
    for name, part in _ARRAY_GROUPS.items():
        out[name] = list(values[part])
    return out


def step_from_json(value: Mapping[str, Any]) -> tuple[float, ...]:
    """The STEP_RECORD tuple back from ``/fc/step`` JSON (floats round-trip exactly); KeyError or
    ValueError for JSON that is not a step record. A group that an older log lacks gets its
    stand-in (:data:`~fofro_fc.recording.GROUPS_ADDED_LATER`)."""
    mode = value["mode"]
    if not isinstance(mode, str):
        raise ValueError(f"/fc/step mode {mode!r} is not a string")
    custom_mode = FlightMode[mode].custom_mode if mode in FlightMode.__members__ else int(mode)
    flat = [0.0] * len(STEP_FIELDS)
    flat[_MODE] = float(custom_mode)
    for name, index in _FLAGS.items():
        flat[index] = 1.0 if _group(value, name) else 0.0
    for name, part in _ARRAY_GROUPS.items():
        group = _group(value, name)
        if not isinstance(group, list) or len(group) != part.stop - part.start:
            raise ValueError(f"/fc/step {name} is not a list of {part.stop - part.start} numbers: {group!r}")
        flat[part] = group
    return tuple(flat)


def _group(value: Mapping[str, Any], name: str) -> Any:
    """``value[name]``, or its stand-in in a log older than the group (KeyError otherwise)."""
    if name in value or name not in GROUPS_ADDED_LATER:
        return value[name]
    stand_in = GROUPS_ADDED_LATER[name]
    return value[stand_in] if isinstance(stand_in, str) else stand_in


_RECORD_TOPICS = {
    Kind.SIM_IN: "/mavlink/sim/in", Kind.SIM_OUT: "/mavlink/sim/out", Kind.WALL: "/fc/wall_clock",
    Kind.TICK: "/fc/tick", Kind.STEP: "/fc/step", Kind.EVENT: "/fc/events", Kind.SIGNING: "/fc/signing",
}  # fmt: skip


def record_topic(kind: int, payload: bytes) -> str:
    """The channel a record has of its own in a full log (and is listed under in a lean one)."""
    if kind in (Kind.GCS_IN, Kind.GCS_OUT):
        addr = unpack_address(payload)[0]
        base = "/mavlink/gcs/in" if kind == Kind.GCS_IN else "/mavlink/gcs/out"
        return base if addr == BROADCAST else f"{base}/{addr[0]}:{addr[1]}"
    return _RECORD_TOPICS[Kind(kind)]


class McapLogWriter:
    """Turns the record stream into an MCAP file (see the module docstring)."""

    def __init__(
        self,
        output: str | Path | BinaryIO,
        chunk_bytes: int = CHUNK_BYTES,
        batched: bool = False,
        max_bytes: int | None = None,
    ) -> None:
        self._file = open(output, "wb") if isinstance(output, str | Path) else output  # noqa: SIM115
        self._chunk_bytes = chunk_bytes
        self._batch: list[Record] | None = [] if batched else None
        self._batch_bytes = 0
        self._max_bytes = max_bytes
        self._unchecked_bytes = 0  # message bytes since the size was last checked
        self._last_time_us = 0
        self.stopped: str | None = None
        """Why the writer stopped recording (the size limit), or None."""
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"{WRITER_LIBRARY} {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._metadata: dict[str, object] | None = None
        self._view = FoxgloveView()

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
                elif (view_schema := channel_schema(schema)) is not None:
                    sid = self._writer.register_schema(schema, "jsonschema", encode_json(view_schema))
                elif schema == BATCH_SCHEMA:
                    sid = self._writer.register_schema(schema, "", b"")  # binary: logs.record_batch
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
        if self.stopped is not None:
            return
        self._last_time_us = time_us
        self._writer.add_message(
            self._channel(topic, schema, encoding), time_us * 1000, data, time.time_ns(), step & 0xFFFFFFFF
        )
        # The MCAP writer ends a chunk about every chunk_bytes of messages: check the limit
        # then, not only at the periodic flush, which a fast flight outruns.
        self._unchecked_bytes += len(data)
        if self._unchecked_bytes >= self._chunk_bytes:
            self._check_size()

    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        """One record of the FC's stream."""
        if self.stopped is not None:
            return
        if self._batch is not None and kind != Kind.META:  # META is the file's metadata
            self._batch.append((kind, step, time_us, payload))
            self._batch_bytes += len(payload)
            if self._batch_bytes >= self._chunk_bytes:
                self._write_batch()
        if kind == Kind.META:
            self._meta(step, time_us, payload)
        elif kind == Kind.STEP:
            if self._batch is None:
                values = STEP_RECORD.unpack(payload)
                self._put("/fc/step", "fofro.ControlStep", step, time_us,
                          encode_json(step_to_json(step, time_us, values)))  # fmt: skip
        elif kind == Kind.EVENT:
            self._event(step, time_us, json.loads(payload), payload)
        elif kind == Kind.SIGNING:
            if self._batch is None:  # batched, the verdicts are records of the batch
                verdicts = [Verdict(v).name.lower() for v in payload]
                self._put(
                    "/fc/signing", "fofro.SigningVerdicts", step, time_us, encode_json({"verdicts": verdicts})
                )
        elif self._batch is None:
            self._put_raw(kind, step, time_us, payload)
        self._foxglove(kind, step, time_us, payload)

    def _meta(self, step: int, time_us: int, payload: bytes) -> None:
        meta = json.loads(payload)
        self._metadata = meta
        self._writer.add_metadata(
            "fofro", {k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items()}
        )
        for name, value in meta.get("parameters", {}).items():
            self._put(
                "/fc/params", "fofro.Parameter", step, time_us, encode_json({"name": name, "value": value})
            )

    def _put_raw(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        """A frame or wall-clock record as its own message (the full profile)."""
        if kind in (Kind.WALL, Kind.TICK):
            (wall,) = _DOUBLE.unpack(payload)
            self._put(
                record_topic(kind, payload), "fofro.WallClock", step, time_us, encode_json({"wall_s": wall})
            )
        elif kind in (Kind.GCS_IN, Kind.GCS_OUT):
            frame = unpack_address(payload)[1]
            self._put(record_topic(kind, payload), MAVLINK_SCHEMA, step, time_us, frame, MAVLINK_ENCODING)
        elif kind in (Kind.SIM_IN, Kind.SIM_OUT):
            self._put(record_topic(kind, payload), MAVLINK_SCHEMA, step, time_us, payload, MAVLINK_ENCODING)

    def _write_batch(self) -> None:
        batch = self._batch
        if not batch:
            return
        _, step, time_us, _ = batch[0]
        self._put(BATCH_TOPIC, BATCH_SCHEMA, step, time_us, encode_batch(batch), BATCH_ENCODING)
        batch.clear()
        self._batch_bytes = 0

    def _event(self, step: int, time_us: int, event: Mapping[str, Any], raw: bytes) -> None:
        if self._batch is None:  # batched, the events are records of the batch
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

    def _foxglove(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        for topic, data in self._view.messages(kind, step, time_us, payload):
            self._put(topic, FOXGLOVE_CHANNELS[topic], step, time_us, data)

    def flush(self) -> None:
        """End the current chunk and push it to the file (crash safety); past ``max_bytes``,
        stop recording (:attr:`stopped` says why)."""
        if self.stopped is not None:
            return
        self._write_batch()
        self._writer.flush()
        self._file.flush()
        self._check_size()

    def _check_size(self) -> None:
        self._unchecked_bytes = 0
        if self.stopped is None and self._max_bytes is not None and self._file.tell() >= self._max_bytes:
            self._stop(
                f"the log reached its size limit of {self._max_bytes / 2**20:g} MiB; recording stopped"
            )

    def _stop(self, reason: str) -> None:
        """No more records: say so on /log and in the file's metadata, then finish the file."""
        self._put("/log", FOXGLOVE_CHANNELS["/log"], 0, self._last_time_us, encode_json({
            "timestamp": stamp(self._last_time_us), "level": 3, "message": reason,
            "name": "fofro logger", "file": "", "line": 0,
        }))  # fmt: skip
        self.stopped = reason  # no message after the /log one
        self._writer.add_metadata(END_METADATA, {"reason": reason})
        self._writer.flush()
        self._file.flush()

    def close(self) -> None:
        if self.stopped is None:
            self._write_batch()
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
    stopped: str | None = None  # why the logger stopped recording before the flight ended, or None

    def of(self, *kinds: Kind) -> Iterator[LogRecord]:
        wanted = set(kinds)
        return (r for r in self.records if r.kind in wanted)

    def step_times(self) -> dict[int, int]:
        """Control step → the vehicle time (µs) of the state it ran on, in step order: from
        the HIL_ACTUATOR_CONTROLS every step answers with (STEP records may be decimated).
        A frame the same as the one before, sequence number and all, is the answer to a state
        the simulator resent, not a step (it is recorded under the step that comes next)."""
        times: dict[int, int] = {}
        last = b""
        for r in self.of(Kind.SIM_OUT):
            if HIL_ACTUATOR_CONTROLS.matches(r.payload) and r.payload != last:
                times[r.step] = r.time_us
                last = r.payload
        return times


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
    if topic == "/fc/signing":
        verdicts = bytes(Verdict[name.upper()] for name in json.loads(msg.data)["verdicts"])
        return LogRecord(Kind.SIGNING, step, time_us, verdicts, topic)
    return None


def _add_batch(log: FlightLog, data: bytes) -> None:
    """The records of a lean log's batch, listed under the topics a full log has for them."""
    topics, records = log.topics, log.records
    for kind, step, time_us, payload in decode_batch(data):
        topic = record_topic(kind, payload)
        topics[topic] = topics.get(topic, 0) + 1
        records.append(LogRecord(Kind(kind), step, time_us, payload, topic))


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
                    if topic == BATCH_TOPIC:
                        _add_batch(log, record.data)
                        continue
                    log.topics[topic] = log.topics.get(topic, 0) + 1
                    rec = _record_from_message(topic, record)
                    if rec is not None:
                        log.records.append(rec)
                elif isinstance(record, Metadata) and record.name == "fofro":
                    log.metadata = {k: _maybe_json(v) for k, v in record.metadata.items()}
                elif isinstance(record, Metadata) and record.name == END_METADATA:
                    log.stopped = record.metadata.get("reason", "")
                elif isinstance(record, Schema):
                    continue
        except (
            McapError,
            EOFError,
            ValueError,
            KeyError,
            TypeError,
            struct.error,
            OSError,
        ) as exc:  # BatchFormatError too
            log.truncated = _damage(exc)
        except (zstandard.ZstdError, RuntimeError) as exc:  # RuntimeError: lz4.frame's corrupt data
            log.truncated = f"a chunk cannot be decompressed: corrupt data ({type(exc).__name__}: {exc})"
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
