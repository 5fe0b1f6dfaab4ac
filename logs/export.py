"""``fofro log export``: CSV per topic, or a MAVLink telemetry log (.tlog) of the raw frames.

Both work from :func:`logs.mcap_log.read_log`, so a truncated log exports what was recovered.

CSV (one file per topic, named after it: ``/fc/step`` → ``fc_step.csv``,
``/mavlink/gcs/in/127.0.0.1:14550`` → ``mavlink_gcs_in_127.0.0.1_14550.csv``):

- ``fc_step.csv``: ``step, time_s`` then :data:`fofro_fc.recording.STEP_FIELDS` (ENU/FLU, SI; ``mode``
  as its MAVLink custom_mode number, ``armed`` 0/1), then ``mode_name``. Floats are written with
  ``repr`` so they read back bit for bit.
- ``mavlink_*.csv``: one row per MAVLink frame of the topic's datagrams: ``step, time_s, msgid,
  type, sysid, compid, seq`` then the decoded fields (pymavlink, common dialect) as
  ``TYPE.field`` columns, arrays flattened as ``TYPE.field[i]``. A datagram that is not a
  sequence of valid frames gives one ``BAD_DATA`` row (``msgid`` -1) with its bytes in hex.
- ``fc_events.csv``: ``step, time_s`` then the union of the event JSON keys.
- ``fc_wall_clock.csv``, ``fc_tick.csv``: ``step, time_s, wall_s`` (the FC's monotonic clock, s).
- ``fc_params.csv``: ``step, time_s, name, value``: the start values (metadata), then changes.

The Foxglove channels (``/tf``, ``/vehicle/*``, ``/log``) and ``/fc/mode`` are views of
``/fc/step`` and ``/fc/events`` and are not exported again.

tlog: every valid frame of the ``/mavlink/*`` topics (GCS in/out, simulator in/out), in log
order, each preceded by its timestamp as a big-endian uint64 in µs since the Unix epoch, as
pymavlink's ``mavlogfile`` (mavlogdump.py, MAVProxy's mavplayback.py and MAVExplorer) reads
it. The timestamp is the run's start wall time (metadata ``started_utc``) plus the vehicle time.
"""

from __future__ import annotations

import csv
import datetime as dt
import re
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.cliutil import CliError, output_directory, progress_printer
from fofro_core.modes import FlightMode
from fofro_core.udp_link import split_frames
from fofro_fc.recording import STEP_FIELDS, STEP_RECORD, Kind, unpack_address
from logs.info import events, parameter_changes, start_parameters
from logs.mcap_log import FlightLog, LogRecord

MAVLINK_KINDS = (Kind.GCS_IN, Kind.GCS_OUT, Kind.SIM_IN, Kind.SIM_OUT)
_TLOG_STAMP = struct.Struct(">Q")
_DOUBLE = struct.Struct("<d")


@dataclass(frozen=True)
class Frame:
    """One MAVLink frame of a logged datagram; ``message`` is None for bytes that are not a
    valid frame (then ``data`` is the whole datagram)."""

    record: LogRecord
    data: bytes
    message: mavlink.MAVLink_message | None


def datagram(record: LogRecord) -> bytes:
    """The raw MAVLink bytes of a /mavlink/* record (without the GCS address prefix)."""
    if record.kind in (Kind.GCS_IN, Kind.GCS_OUT):
        return unpack_address(record.payload)[1]
    return record.payload


def mavlink_frames(log: FlightLog, kinds: tuple[Kind, ...] = MAVLINK_KINDS) -> Iterator[Frame]:
    """The frames of the log's MAVLink records of ``kinds``, in log order, decoded with
    pymavlink. Datagrams are cut into frames the way the FC cuts them
    (:func:`fofro_core.udp_link.split_frames`)."""
    mav = mavlink.MAVLink(None)
    for rec in log.of(*kinds):
        data = datagram(rec)
        frames = split_frames(data)
        if not frames:
            yield Frame(rec, data, None)
            continue
        for frame in frames:
            try:
                msg = mav.decode(bytearray(frame))
            except Exception:  # pymavlink raises bare MAVError, struct.error, ... for bad frames
                msg = None
            yield Frame(rec, frame, msg)


def topic_file_name(topic: str) -> str:
    """A file-system-safe name for a topic: ``/fc/step`` → ``fc_step``."""
    name = re.sub(r"[^A-Za-z0-9.\-]+", "_", topic.strip("/"))
    return name or "root"


def start_epoch_us(log: FlightLog) -> int:
    """The run's start as µs since the Unix epoch (metadata ``started_utc``), 0 if unknown."""
    text = log.metadata.get("started_utc")
    if isinstance(text, str):
        try:
            start = dt.datetime.fromisoformat(text)
        except ValueError:
            return 0
        if start.tzinfo is None:
            start = start.replace(tzinfo=dt.UTC)
        return round(start.timestamp() * 1e6)
    return 0


def _progress(total: int) -> Callable[[int], None]:
    """A per-item callback printing progress on stderr at most every 2000 items, if a TTY."""
    report = progress_printer(float(total), unit="records")
    if report is None:
        return lambda _done: None

    def tick(done: int) -> None:
        if done % 2000 == 0 or done == total:
            report(float(done))

    return tick


def _end_progress() -> None:
    if sys.stderr.isatty():
        print(file=sys.stderr)


# -- CSV ----------------------------------------------------------------------------------


def _num(value: object) -> object:
    return repr(value) if isinstance(value, float) else value


def _message_fields(msg: mavlink.MAVLink_message) -> dict[str, object]:
    out: dict[str, object] = {}
    kind = msg.get_type()
    for name in msg.get_fieldnames():
        value = getattr(msg, name)
        if isinstance(value, bytes):
            value = value.decode("utf-8", "replace").rstrip("\x00")
        if isinstance(value, list | tuple):
            for i, item in enumerate(value):
                out[f"{kind}.{name}[{i}]"] = _num(item)
        else:
            out[f"{kind}.{name}"] = _num(value)
    return out


def _write_csv(path: Path, columns: list[str], rows: list[dict[str, object]]) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    return path


def _mode_name(custom_mode: float) -> str:
    try:
        return FlightMode.from_custom_mode(int(custom_mode)).name
    except ValueError:
        return str(int(custom_mode))


def export_csv(log: FlightLog, out_dir: Path) -> list[Path]:
    """Write one CSV per topic into ``out_dir`` (created); returns the files written, sorted.
    See the module docstring for the columns."""
    output_directory(out_dir)
    tick = _progress(len(log.records))
    tables: dict[str, tuple[list[str], list[dict[str, object]]]] = {}

    def table(topic: str, fixed: tuple[str, ...]) -> tuple[list[str], list[dict[str, object]]]:
        if topic not in tables:
            tables[topic] = (list(fixed), [])
        return tables[topic]

    def add(topic: str, fixed: tuple[str, ...], row: dict[str, object]) -> None:
        columns, rows = table(topic, fixed)
        known = set(columns)
        columns.extend(k for k in row if k not in known)
        rows.append(row)

    done = 0
    step_columns = ("step", "time_s", *STEP_FIELDS, "mode_name")
    for rec in log.of(Kind.STEP):
        values = STEP_RECORD.unpack(rec.payload)
        row: dict[str, object] = {"step": rec.step, "time_s": repr(rec.time_us * 1e-6)}
        row.update(zip(STEP_FIELDS, map(repr, values), strict=True))
        row["mode_name"] = _mode_name(values[0])
        add(rec.topic, step_columns, row)
        done += 1
        tick(done)

    frame_columns = ("step", "time_s", "msgid", "type", "sysid", "compid", "seq")
    for frame in mavlink_frames(log):
        rec, msg = frame.record, frame.message
        row = {"step": rec.step, "time_s": repr(rec.time_us * 1e-6)}
        if msg is None:
            row.update(msgid=-1, type="BAD_DATA", data_hex=frame.data.hex())
        else:
            row.update(msgid=msg.get_msgId(), type=msg.get_type(), sysid=msg.get_srcSystem(),
                       compid=msg.get_srcComponent(), seq=msg.get_seq())  # fmt: skip
            row.update(_message_fields(msg))
        add(rec.topic, frame_columns, row)
        done += 1
        tick(done)

    for rec, event in events(log):
        row = {"step": rec.step, "time_s": repr(rec.time_us * 1e-6)}
        row.update((k, _num(v)) for k, v in event.items())
        add(rec.topic, ("step", "time_s", "type"), row)
    for rec in log.of(Kind.WALL, Kind.TICK):
        (wall,) = _DOUBLE.unpack(rec.payload)
        add(rec.topic, ("step", "time_s", "wall_s"),
            {"step": rec.step, "time_s": repr(rec.time_us * 1e-6), "wall_s": repr(wall)})  # fmt: skip

    params = [
        {"step": 0, "time_s": "0.0", "name": n, "value": _num(v)} for n, v in start_parameters(log).items()
    ]
    params += [{"step": c.step, "time_s": repr(c.time_s), "name": c.name, "value": repr(c.new)}
               for c in parameter_changes(log)]  # fmt: skip
    if params:
        tables["/fc/params"] = (["step", "time_s", "name", "value"], params)

    written = [
        _write_csv(out_dir / f"{topic_file_name(topic)}.csv", columns, rows)
        for topic, (columns, rows) in sorted(tables.items())
    ]
    _end_progress()
    return written


# -- tlog ---------------------------------------------------------------------------------


def export_tlog(log: FlightLog, out_path: Path) -> Path:
    """Write the log's valid MAVLink frames (all /mavlink/* topics, log order) as a .tlog;
    returns ``out_path``. Raises CliError when the log holds no MAVLink frames."""
    if not any(True for _ in log.of(*MAVLINK_KINDS)):
        raise CliError(f"{log.path}: no /mavlink/* channel with frames to export")
    epoch_us = start_epoch_us(log)
    total = sum(1 for _ in log.of(*MAVLINK_KINDS))
    tick = _progress(total)
    try:
        fh = out_path.open("wb")
    except OSError as exc:
        raise CliError(f"cannot write {out_path}: {exc.strerror}") from None
    last: LogRecord | None = None
    done = 0
    with fh:
        for frame in mavlink_frames(log):
            if frame.record is not last:
                last = frame.record
                done += 1
                tick(done)
            if frame.message is None:
                continue  # garbage would desynchronise every tlog reader
            fh.write(_TLOG_STAMP.pack(epoch_us + frame.record.time_us))
            fh.write(frame.data)
    _end_progress()
    return out_path
