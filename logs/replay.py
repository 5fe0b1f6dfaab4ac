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
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from fofro_fc import airframe as airframe_mod
from fofro_fc.onboard import COMPONENT_ID, SYSTEM_ID, Onboard, OnboardConfig
from fofro_fc.params import Parameters
from fofro_fc.udp_link import Address, MavlinkCodec
from logs.mcap_log import FlightLog
from logs.recorder import Recorder
from logs.records import OUTPUT_KINDS, STEP_FIELDS, STEP_RECORD, Kind, unpack_address

_DOUBLE = struct.Struct("<d")


class ReplayError(ValueError):
    """The log cannot be replayed (missing metadata, unknown parameter...)."""


class OfflineLink(MavlinkCodec):
    """A link with no socket: what the FC sends is captured by its recorder."""

    def __init__(self, address: Address) -> None:
        super().__init__(SYSTEM_ID, COMPONENT_ID)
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


class CaptureRecorder(Recorder):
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
    outputs_compared: int
    divergence: Divergence | None
    replayed: list[Output]

    @property
    def identical(self) -> bool:
        return self.divergence is None


def _parameters(log: FlightLog, overrides: dict[str, float]) -> Parameters:
    params = Parameters()
    logged = log.metadata.get("parameters")
    if not isinstance(logged, dict):
        raise ReplayError(f"{log.path}: the log has no parameter values in its metadata")
    for name, value in logged.items():
        params.set(name, value)
    for name, value in overrides.items():
        params.set(name, value)  # ParamError names an unknown or out-of-range one
    return params


def build_replay_fc(
    log: FlightLog, overrides: dict[str, float] | None = None
) -> tuple[Onboard, CaptureRecorder]:
    meta = log.metadata
    if not isinstance(meta.get("airframe"), dict) or not isinstance(meta.get("config"), dict):
        raise ReplayError(f"{log.path}: the log's metadata lacks the airframe or the FC configuration")
    airframe = airframe_mod.from_mapping(meta["airframe"], source=f"{log.path} metadata")  # type: ignore[arg-type]
    cfg = meta["config"]
    config = OnboardConfig(
        sim_address=tuple(cfg["sim_address"]),  # type: ignore[index,arg-type]
        gcs_outputs=tuple(tuple(a) for a in cfg["gcs_outputs"]),  # type: ignore[index,misc]
        origin=tuple(cfg["origin"]),  # type: ignore[index,arg-type]
    )
    params = _parameters(log, overrides or {})
    wall = [0.0]
    capture = CaptureRecorder()
    fc = Onboard(
        airframe, params, config, wall_clock=lambda: wall[0], recorder=capture,
        links=(OfflineLink(config.sim_address), OfflineLink(("127.0.0.1", 0))),
    )  # fmt: skip
    capture.records.clear()  # the replay's own META is not an output to compare
    return fc, capture


def replay(
    log: FlightLog, overrides: dict[str, float] | None = None, progress: Callable[[float], None] | None = None
) -> ReplayResult:
    """Feed the log's inputs to a fresh FC and compare its outputs with the logged ones."""
    if not any(r.kind == Kind.SIM_IN for r in log.records):
        source = log.metadata.get("source", "the FC was never given a state")
        raise ReplayError(f"{log.path}: nothing to replay: the log has no FC inputs ({source})")
    fc, capture = build_replay_fc(log, overrides)
    expected = [Output(r.kind, r.step, r.time_us, r.payload) for r in log.records if r.kind in OUTPUT_KINDS]
    total = len(log.records)
    for i, rec in enumerate(log.records):
        if rec.kind == Kind.WALL:
            fc.set_wall_time(_double(rec.payload))
        elif rec.kind == Kind.GCS_IN:
            addr, data = unpack_address(rec.payload)
            fc.handle_gcs_datagram(data, addr)
        elif rec.kind == Kind.SIM_IN:
            fc.handle_sim_datagram(rec.payload)
        elif rec.kind == Kind.TICK:
            fc.wall_tasks(_double(rec.payload))
        if progress is not None and i % 20000 == 0:
            progress(i / total)
    replayed = [r for r in capture.records if r.kind in OUTPUT_KINDS]
    if log.truncated:
        # The cut lost the outputs of the last inputs that survived: compare what both have.
        replayed = replayed[: len(expected)]
    return ReplayResult(
        min(len(expected), len(replayed)), first_divergence(expected, replayed), capture.records
    )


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
