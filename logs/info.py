"""``fofro log info``: a text summary of a flight log.

Everything is in vehicle time (the ``log_time`` of the MCAP messages, s since FC start); rates
are messages per second of vehicle time. The summary is derived from :func:`logs.mcap_log.read_log`
only, so it works on truncated files and says how much was recovered.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, TextIO

from fofro_fc.recording import Kind
from logs.mcap_log import FlightLog, LogRecord
from logs.signing_log import signing_counters


@dataclass(frozen=True)
class ModeChange:
    """A mode or arming change: vehicle time (s), control step, mode name, armed, failsafe."""

    time_s: float
    step: int
    mode: str
    armed: bool
    failsafe: str | None


@dataclass(frozen=True)
class Failsafe:
    """A failsafe seen in the log; ``source`` is "mode" (a mode event's failsafe) or "statustext"."""

    time_s: float
    step: int
    source: str
    text: str


@dataclass(frozen=True)
class ParamChange:
    """A parameter changed after start: ``old`` is None for a name the start values lacked."""

    time_s: float
    step: int
    name: str
    old: float | None
    new: float


def events(log: FlightLog) -> Iterable[tuple[LogRecord, dict[str, Any]]]:
    """The EVENT records with their decoded JSON objects (undecodable ones are skipped)."""
    for rec in log.of(Kind.EVENT):
        try:
            value = json.loads(rec.payload)
        except ValueError:
            continue
        if isinstance(value, dict):
            yield rec, value


def mode_timeline(log: FlightLog) -> list[ModeChange]:
    """Every mode / arming change, in log order."""
    return [
        ModeChange(rec.time_us * 1e-6, rec.step, str(ev.get("mode")), bool(ev.get("armed")),
                   None if ev.get("failsafe") is None else str(ev.get("failsafe")))
        for rec, ev in events(log)
        if ev.get("type") == "mode"
    ]  # fmt: skip


def failsafes(log: FlightLog) -> list[Failsafe]:
    """Mode events that carry a failsafe reason, and STATUSTEXT events mentioning a failsafe."""
    out = []
    for rec, ev in events(log):
        t = rec.time_us * 1e-6
        if ev.get("type") == "mode" and ev.get("failsafe"):
            out.append(Failsafe(t, rec.step, "mode", f"{ev.get('mode')}: {ev['failsafe']}"))
        elif ev.get("type") == "statustext" and "failsafe" in str(ev.get("text", "")).lower():
            out.append(Failsafe(t, rec.step, "statustext", str(ev["text"])))
    return out


def start_parameters(log: FlightLog) -> dict[str, float]:
    """The parameter values at FC start (file metadata)."""
    params = log.metadata.get("parameters")
    return dict(params) if isinstance(params, dict) else {}


def parameter_changes(log: FlightLog) -> list[ParamChange]:
    """Parameter events whose value differs from the one in force before (start values from
    the metadata, then earlier events)."""
    current: dict[str, float | None] = dict(start_parameters(log))
    out = []
    for rec, ev in events(log):
        if ev.get("type") != "param" or "name" not in ev:
            continue
        name = str(ev["name"])
        try:
            new = float(ev["value"])
        except (KeyError, TypeError, ValueError):
            continue
        old = current.get(name)
        if old is None or old != new:
            out.append(ParamChange(rec.time_us * 1e-6, rec.step, name, old, new))
        current[name] = new
    return out


@dataclass(frozen=True)
class SimSession:
    """A new simulator session the FC joined (a restarted simulator)."""

    time_s: float
    step: int
    session: int
    why: str


def sim_sessions(log: FlightLog) -> list[SimSession]:
    """The new simulator sessions, in log order (vehicle time restarts at each)."""
    return [
        SimSession(rec.time_us * 1e-6, rec.step, int(ev.get("session", 0)), str(ev.get("why", "")))
        for rec, ev in events(log)
        if ev.get("type") == "sim_session"
    ]


def link_counters(log: FlightLog) -> dict[str, dict[str, int]] | None:
    """The last ``link_counters`` event: the simulator's counters ("sim": steps, resends, late,
    duplicates...) and the FC's ("fc": repeated, late and refused states, time jumps...)."""
    last = None
    for _, ev in events(log):
        if ev.get("type") == "link_counters":
            last = ev
    if last is None:
        return None
    return {side: dict(last.get(side) or {}) for side in ("sim", "fc")}


def vehicle_time_span(log: FlightLog) -> tuple[float, float] | None:
    """(first, last) vehicle time of the records, s, or None when there are none."""
    if not log.records:
        return None
    times = [r.time_us for r in log.records]
    return min(times) * 1e-6, max(times) * 1e-6


def _fmt_bytes(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    size = n / 1024
    for unit in ("KiB", "MiB"):
        if size < 1024:
            return f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} GiB"


def _table(rows: list[tuple[str, ...]], right: set[int], indent: str = "  ") -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for row in rows:
        cells = [
            c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True))
        ]
        lines.append((indent + "  ".join(cells)).rstrip())
    return lines


def format_info(log: FlightLog) -> str:
    """The summary printed by ``fofro log info``."""
    meta = log.metadata
    lines: list[str] = []

    def field(label: str, value: object) -> None:
        lines.append(f"{label + ':':<14}{value}")

    size = log.path.stat().st_size if log.path.exists() else 0
    field("File", f"{log.path} ({_fmt_bytes(size)})")
    field("Software", f"{meta.get('package', '?')} {meta.get('version', '?')}, "
                      f"git revision {meta.get('git_revision') or 'none'}")  # fmt: skip
    airframe = meta.get("airframe")
    if isinstance(airframe, dict):
        extra = f", mass {airframe['mass_kg']} kg" if "mass_kg" in airframe else ""
        field("Airframe", f"{airframe.get('name', '?')}{extra}")
    else:
        field("Airframe", "unknown")
    field("Parameters", f"{len(start_parameters(log))} at start")
    if "started_utc" in meta:
        field("Started", f"{meta['started_utc']} (UTC wall clock)")
    command = meta.get("command_line")
    if isinstance(command, list):
        field("Command", " ".join(str(a) for a in command))

    span = vehicle_time_span(log)
    duration = span[1] - span[0] if span else 0.0
    if span:
        steps = [r.step for r in log.records]
        field("Duration", f"{duration:.3f} s vehicle time ({span[0]:.3f} → {span[1]:.3f} s, "
                          f"steps {min(steps)} → {max(steps)})")  # fmt: skip
    else:
        field("Duration", "no records")
    if log.truncated:
        field("Status", "TRUNCATED or damaged file, read best-effort")
        reason = log.truncated.strip().rstrip(":")
        field("  stopped at", "unexpected end of file (cut short)" if reason == "EndOfFile" else reason)
        last = f", up to t = {span[1]:.3f} s" if span else ""
        field("  recovered", f"{sum(log.topics.values())} messages, {len(log.records)} records{last}")
    elif log.stopped:
        field("Status", f"finished properly, but before the flight ended: {log.stopped}")
    else:
        field("Status", "complete (file finished properly)")
    config = log.metadata.get("config")
    every = config.get("step_record_every", 1) if isinstance(config, dict) else 1
    field(
        "Step records", "every control step" if every == 1 else f"every {every}th control step (lean profile)"
    )

    lines.append("")
    lines.append("Topics:")
    if log.topics:
        rows: list[tuple[str, ...]] = [("topic", "messages", "rate (Hz)")]
        for topic, count in sorted(log.topics.items()):
            rate = f"{count / duration:.1f}" if duration > 0 else "-"
            rows.append((topic, str(count), rate))
        lines += _table(rows, right={1, 2})
    else:
        lines.append("  none")

    lines.append("")
    lines.append("Mode timeline:")
    modes = mode_timeline(log)
    if modes:
        rows = [("t (s)", "step", "mode", "armed", "failsafe")]
        rows += [(f"{m.time_s:.3f}", str(m.step), m.mode, "yes" if m.armed else "no", m.failsafe or "")
                 for m in modes]  # fmt: skip
        lines += _table(rows, right={0, 1})
    else:
        lines.append("  no mode events")

    lines.append("")
    lines.append("Simulator link (last counters the log holds):")
    counters = link_counters(log)
    if counters is None:
        lines.append("  no counters in the log")
    else:
        for side, label in (("sim", "simulator"), ("fc", "flight controller")):
            values = counters[side]
            text = ", ".join(f"{name.replace('_', ' ')} {value}" for name, value in values.items())
            lines.append(f"  {label + ':':<19}{text or 'none reported'}")
    sessions = sim_sessions(log)
    if sessions:
        rows = [("t (s)", "step", "new session", "why")]
        rows += [(f"{s.time_s:.3f}", str(s.step), str(s.session), s.why) for s in sessions]
        lines += _table(rows, right={0, 1, 2})

    lines.append("")
    lines.append("Failsafes:")
    fs = failsafes(log)
    if fs:
        rows = [("t (s)", "step", "source", "what")]
        rows += [(f"{f.time_s:.3f}", str(f.step), f.source, f.text) for f in fs]
        lines += _table(rows, right={0, 1})
    else:
        lines.append("  none")

    signing = signing_counters(log)
    if signing is not None:
        c = signing
        lines.append("")
        lines.append("MAVLink signing (GCS frames received):")
        lines.append(f"  accepted {c.accepted} signed, {c.exempt} exempt (HEARTBEAT, RADIO_STATUS); dropped "
                     f"{c.dropped}: unsigned {c.unsigned}, bad signature {c.bad_signature}, replayed "
                     f"{c.replayed}, MAVLink 1 {c.mavlink1}")  # fmt: skip

    lines.append("")
    lines.append("Parameters changed:")
    changes = parameter_changes(log)
    if changes:
        rows = [("t (s)", "step", "name", "old", "", "new")]
        rows += [(f"{c.time_s:.3f}", str(c.step), c.name, "unset" if c.old is None else f"{c.old:g}", "→",
                  f"{c.new:g}") for c in changes]  # fmt: skip
        lines += _table(rows, right={0, 1, 3})
    else:
        lines.append("  none")
    return "\n".join(lines)


def print_info(log: FlightLog, out: TextIO | None = None) -> None:
    """Print :func:`format_info` on ``out`` (default stdout). A closed stdout pipe (``| head``)
    ends the output quietly."""
    if out is not None:
        print(format_info(log), file=out)
        return
    try:
        print(format_info(log))
        sys.stdout.flush()
    except BrokenPipeError:
        # Python's documented idiom: point stdout at /dev/null so the exit-time flush is quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
