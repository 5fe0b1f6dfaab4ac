"""Deterministic replay: run the FC's commander, reference, control and allocation again on a
log's inputs, in the logged order and time, and compare every output bit for bit.

The log holds every input the FC consumed (datagrams, wall-clock readings, acting wall-clock
housekeeping); feeding them to a fresh :class:`~fofro_fc.onboard.Onboard` whose links are
offline reproduces the outputs exactly. With changed parameters the same run becomes an
open-loop what-if: the inputs stay those of the original flight.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fofro_core import airframe as airframe_mod
from fofro_core.constants import VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID
from fofro_core.signing import unsigned_frame
from fofro_core.udp_link import Address, MavlinkCodec
from fofro_fc.onboard import Onboard, OnboardConfig
from fofro_fc.params import Parameters
from fofro_fc.recording import (
    CONTROL_OUTPUT_KINDS,
    OUTPUT_KINDS,
    STEP_FIELDS,
    STEP_RECORD,
    Kind,
    pack_address,
    unpack_address,
)
from fofro_fc.sign_control import replay_start_key
from logs.mcap_log import FlightLog, LogRecord
from logs.recorder import BufferedRecorder

_DOUBLE = struct.Struct("<d")


class ReplayError(ValueError):
    """The log cannot be replayed (missing metadata, unknown parameter...)."""


class OfflineLink(MavlinkCodec):
    """A link with no socket: what the FC sends is captured by its recorder. ``mavlink1`` as
    on the live link (the simulator link takes MAVLink 2 only)."""

    def __init__(self, address: Address, mavlink1: bool = True) -> None:
        super().__init__(VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID, mavlink1)
        self.address = address

    def send_bytes(self, frame: bytes, addr: Address) -> None:
        """Nothing to send to: the recorder has the frame."""

    def close(self) -> None:
        """Nothing to close."""


@dataclass(frozen=True)
class Output:
    kind: Kind
    step: int
    time_us: int
    payload: bytes


class CaptureRecorder(BufferedRecorder):
    """Keeps the replayed FC's records in memory, in order."""

    def __init__(self) -> None:
        super().__init__(sink=None)
        self.records: list[Output] = []

    def record(self, kind: Kind, payload: bytes) -> None:
        self.records.append(Output(kind, self.step, self.time_us, bytes(payload)))

    def maybe_flush(self) -> None:
        """In memory: nothing to flush."""


@dataclass
class Divergence:
    step: int
    time_s: float
    what: str


@dataclass
class ReplayResult:
    """``outputs_compared`` of the log's outputs were compared with the replay's, and the
    first difference is ``divergence``; ``replayed`` holds every record the replay produced.
    ``cut_step``: the step the log ends inside of (:func:`ends_inside_step`), whose outputs
    past the log's end are not compared."""

    outputs_compared: int
    divergence: Divergence | None
    replayed: list[Output]
    cut_step: int | None = None

    @property
    def identical(self) -> bool:
        return self.divergence is None


def logged_parameters(log: FlightLog, overrides: Mapping[str, float] | None = None) -> Parameters:
    """The FC's parameter table at the logged flight's start (the log's metadata), with
    ``overrides`` applied; ReplayError if the log has none, ParameterError for an unknown or
    out-of-range override."""
    params = Parameters()
    logged = log.metadata.get("parameters")
    if not isinstance(logged, dict):
        raise ReplayError(f"{log.path}: the log has no parameter values in its metadata")
    for name, value in logged.items():
        params.set(name, value)
    for name, value in (overrides or {}).items():
        params.set(name, value)
    return params


def build_replay_fc(
    log: FlightLog, overrides: dict[str, float] | None = None
) -> tuple[Onboard, CaptureRecorder]:
    logged_airframe, cfg = log.metadata.get("airframe"), log.metadata.get("config")
    if not isinstance(logged_airframe, dict) or not isinstance(cfg, dict):
        raise ReplayError(f"{log.path}: the log's metadata lacks the airframe or the FC configuration")
    airframe = airframe_mod.from_mapping(logged_airframe, source=f"{log.path} metadata")
    try:
        lat, lon, alt = cfg["origin"]
        config = OnboardConfig(
            sim_address=_address(cfg["sim_address"]),
            gcs_outputs=tuple(_address(a) for a in cfg["gcs_outputs"]),
            origin=(float(lat), float(lon), float(alt)),
            step_record_every=int(cfg.get("step_record_every", 1)),  # logs before lean ones: 1
            # The log holds no key: a stand-in says whether one was set, and the logged
            # verdicts (Kind.SIGNING) stand in for checking signatures.
            signing_key=replay_start_key(bool(cfg.get("signing", False))),
            signing_from_log=True,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ReplayError(
            f"{log.path}: the FC configuration in the log's metadata is malformed: {exc!r}"
        ) from None
    params = logged_parameters(log, overrides)
    wall = [0.0]
    capture = CaptureRecorder()
    fc = Onboard(
        airframe, params, config, wall_clock=lambda: wall[0], recorder=capture,
        links=(OfflineLink(config.sim_address, mavlink1=False), OfflineLink(("127.0.0.1", 0))),
    )  # fmt: skip
    capture.records.clear()  # the replay's own META is not an output to compare
    return fc, capture


def _address(value: Any) -> Address:
    """A logged (host, port) pair (JSON); TypeError or ValueError if it is not one."""
    host, port = value
    return str(host), int(port)


def replay(
    log: FlightLog,
    overrides: dict[str, float] | None = None,
    progress: Callable[[float], None] | None = None,
    control_only: bool = False,
) -> ReplayResult:
    """Feed the log's inputs to a fresh FC and compare its outputs with the logged ones: all of
    them, or with ``control_only`` the control path (:data:`CONTROL_OUTPUT_KINDS`)."""
    compared = CONTROL_OUTPUT_KINDS if control_only else OUTPUT_KINDS
    if not any(r.kind == Kind.SIM_IN for r in log.records):
        source = log.metadata.get("source", "the FC was never given a state")
        raise ReplayError(f"{log.path}: nothing to replay: the log has no FC inputs ({source})")
    fc, capture = build_replay_fc(log, overrides)
    expected = [_as_replayed(r) for r in log.records if r.kind in compared]
    records = log.records
    total = len(records)
    for i, rec in enumerate(records):
        if rec.kind == Kind.WALL:
            fc.set_wall_time(_double(rec.payload))
        elif rec.kind == Kind.GCS_IN:
            if i + 1 < total and records[i + 1].kind == Kind.SIGNING:
                fc.signing.use_logged_verdicts(records[i + 1].payload)
            addr, data = unpack_address(rec.payload)
            fc.handle_gcs_datagram(data, addr)
        elif rec.kind == Kind.SIM_IN:
            fc.handle_sim_datagram(rec.payload)
        elif rec.kind == Kind.TICK:
            fc.wall_tasks(_double(rec.payload))
        if progress is not None and i % 20000 == 0:
            progress(i / total)
    replayed = [r for r in capture.records if r.kind in compared]
    cut_step = ends_inside_step(log, expected, replayed)
    divergence = first_divergence(expected, replayed if cut_step is None else replayed[: len(expected)])
    if divergence is not None:
        cut_step = None  # the log is not a prefix of the replay: the cut explains nothing
    return ReplayResult(min(len(expected), len(replayed)), divergence, capture.records, cut_step)


def ends_inside_step(log: FlightLog, expected: list[Output], replayed: list[Output]) -> int | None:
    """The control step a log ends inside of, or None if it ends after a complete one.

    A log is a prefix of the FC's record stream: a ``kill -9`` of the FC leaves what reached
    the logger, which finishes the file (possibly inside a step), and a damaged file is read
    up to its last good chunk. The outputs the replay produces past the log's last record,
    tagged with that record's step or later, are then missing from the log, not a divergence.
    """
    if len(replayed) <= len(expected) or not log.records:
        return None
    last_step = log.records[-1].step
    if replayed[len(expected)].step < last_step:
        return None  # an extra output before the end: a divergence, not a cut
    return last_step


def _as_replayed(record: LogRecord) -> Output:
    """A logged output as the replayed FC produces it: without the key it cannot sign, so a
    signed GCS frame is compared by its unsigned form (signature apart, every byte counts)."""
    payload = record.payload
    if record.kind == Kind.GCS_OUT:
        addr, frame = unpack_address(payload)
        payload = pack_address(addr) + unsigned_frame(frame)
    return Output(record.kind, record.step, record.time_us, payload)


def _double(payload: bytes) -> float:
    return _DOUBLE.unpack(payload)[0]


def first_divergence(expected: list[Output], replayed: list[Output]) -> Divergence | None:
    for i, (a, b) in enumerate(zip(expected, replayed)):
        if a == b:
            continue
        what = describe_difference(a, b)
        if a.kind != Kind.STEP:
            # The step's own record names the quantity (F_z, Omega_11...) better than a frame.
            step_a = _step_record(expected, i, a.step)
            step_b = _step_record(replayed, i, a.step)
            if step_a is not None and step_b is not None and step_a != step_b:
                what = f"{describe_difference(step_a, step_b)} (first seen in {what})"
        return Divergence(a.step, a.time_us * 1e-6, what)
    if len(expected) != len(replayed):
        longer, name = (expected, "log") if len(expected) > len(replayed) else (replayed, "replay")
        extra = longer[min(len(expected), len(replayed))]
        return Divergence(
            extra.step,
            extra.time_us * 1e-6,
            f"the {name} has {abs(len(expected) - len(replayed))} more outputs, from a {extra.kind.name}",
        )
    return None


def _step_record(outputs: list[Output], start: int, step: int) -> Output | None:
    """The STEP record of ``step`` at or after index ``start``."""
    for out in outputs[start:]:
        if out.step != step:
            return None
        if out.kind == Kind.STEP:
            return out
    return None


def describe_difference(a: Output, b: Output) -> str:
    """Which field of which output differs first, with both values."""
    if a.kind != b.kind:
        return f"output kind: log {a.kind.name}, replay {b.kind.name}"
    if (a.step, a.time_us) != (b.step, b.time_us):
        return (
            f"{a.kind.name} tagged step {a.step} at {a.time_us} µs in the log, "
            f"step {b.step} at {b.time_us} µs in replay"
        )
    if a.kind == Kind.STEP:
        for name, x, y in zip(STEP_FIELDS, STEP_RECORD.unpack(a.payload), STEP_RECORD.unpack(b.payload)):
            if x != y and not (math.isnan(x) and math.isnan(y)):
                return f"STEP field {name}: log {x!r}, replay {y!r}"
    if a.kind == Kind.EVENT:
        return f"EVENT: log {json.loads(a.payload)}, replay {json.loads(b.payload)}"
    frame_a, frame_b = a.payload, b.payload
    if a.kind == Kind.GCS_OUT:
        (addr_a, frame_a), (addr_b, frame_b) = unpack_address(a.payload), unpack_address(b.payload)
        if addr_a != addr_b:
            return f"GCS_OUT destination: log {addr_a}, replay {addr_b}"
    return _frame_difference(a.kind.name, frame_a, frame_b)


def _frame_difference(where: str, frame_a: bytes, frame_b: bytes) -> str:
    mav = mavlink.MAVLink(None)
    try:
        ma, mb = mav.decode(bytearray(frame_a)), mav.decode(bytearray(frame_b))
    except Exception:
        return f"{where} frame bytes differ"
    if ma.get_type() != mb.get_type():
        return f"{where} message: log {ma.get_type()}, replay {mb.get_type()}"
    for name in ma.get_fieldnames():
        va, vb = getattr(ma, name), getattr(mb, name)
        if va != vb:
            if isinstance(va, list | tuple) and isinstance(vb, list | tuple) and len(va) == len(vb):
                i = next(k for k, (x, y) in enumerate(zip(va, vb)) if x != y)
                return f"{where} {ma.get_type()}.{name}[{i}]: log {va[i]!r}, replay {vb[i]!r}"
            return f"{where} {ma.get_type()}.{name}: log {va!r}, replay {vb!r}"
    return f"{where} {ma.get_type()} header differs (sequence {ma.get_seq()} vs {mb.get_seq()})"
