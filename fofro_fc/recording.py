"""The flight controller's record stream: what the onboard logger captures, in the order the
FC consumed or produced it.

Every input that can change the FC's behaviour is a record: the datagrams it consumed (GCS and
simulator) and the wall-clock readings its decisions used (link-loss timeouts need wall
time, DESIGN.md "Time"). Replaying the inputs in order therefore reproduces every output bit
for bit. Records are tagged with the control step that consumed or produced them and the
vehicle time at that moment.

On the wire (FC → logger process) a record is ``HEADER`` then the payload.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import socket
import struct
import subprocess
from collections.abc import Sequence
from enum import IntEnum
from pathlib import Path
from typing import NamedTuple, Protocol

from fofro_core import __version__
from fofro_core import state as state_vector
from fofro_core.quaternion import Vec3
from fofro_fc.reference import Reference

HEADER = struct.Struct("<BIQI")  # kind, control step, vehicle time µs, payload length
ADDRESS = struct.Struct("<4sH")  # IPv4 address, port


class Kind(IntEnum):
    META = 1  # JSON: version, git revision, airframe, parameters, command line
    GCS_IN = 2  # ADDRESS + datagram from a ground station
    SIM_IN = 3  # datagram from the simulator
    GCS_OUT = 4  # ADDRESS (0.0.0.0:0 = every peer) + frame to ground stations
    SIM_OUT = 5  # frame to the simulator
    WALL = 6  # float64: the wall clock (s) the following inputs were handled at
    TICK = 7  # float64: wall-clock housekeeping that acted (simulator hello or link loss)
    STEP = 8  # STEP_RECORD: one control step's outputs
    EVENT = 9  # JSON: mode change, parameter change, STATUSTEXT
    # One byte per signed frame of the GCS_IN datagram just before, in frame order: the
    # fofro_core.signing.Verdict the FC gave it. Replay cannot check a signature (no log holds
    # the key), so it takes these instead; only signed frames' verdicts need the key.
    SIGNING = 10


OUTPUT_KINDS = frozenset({Kind.GCS_OUT, Kind.SIM_OUT, Kind.STEP, Kind.EVENT})
# The control path alone: every control step's record and every frame to the simulator. A log
# from an FC version with other telemetry (streams added since) still replays these exactly.
CONTROL_OUTPUT_KINDS = frozenset({Kind.SIM_OUT, Kind.STEP})


class LogProfile(NamedTuple):
    """What a flight log keeps. Every input and every frame out are always kept (replay needs
    them); the profiles differ in the derived STEP records and the container.

    Attributes:
        step_record_every: the FC records the STEP of control steps whose tag is a multiple
            of this; replay recomputes all steps and compares those.
        batched: records go into the MCAP file as columnar batches (:mod:`logs.record_batch`)
            instead of one message per record.
    """

    step_record_every: int
    batched: bool


LOG_PROFILES: dict[str, LogProfile] = {
    # ≤ 10 MiB per vehicle-minute: STEP at 50 Hz (Foxglove's pose rate), batches.
    "lean": LogProfile(step_record_every=20, batched=True),
    # Every STEP, one MCAP message per record (the format of the first logs).
    "full": LogProfile(step_record_every=1, batched=False),
}
DEFAULT_LOG_PROFILE = "lean"


def _named(prefix: str, suffixes: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{s}" for s in suffixes)


class StepGroup(NamedTuple):
    """One quantity of the STEP record: its name, the names of its fields, what it is."""

    name: str
    fields: tuple[str, ...]
    description: str


# One control step, in the controller's frames (ENU/FLU, SI; rotor speeds in airframe units),
# group by group in record order. Readers look groups and fields up by name (STEP_GROUPS,
# STEP_INDEX); only pack_step relies on the order.
STEP_LAYOUT: tuple[StepGroup, ...] = (
    StepGroup("mode", ("mode",), "custom_mode (PX4 numbering), as a float"),
    StepGroup("armed", ("armed",), "1 armed, 0 disarmed"),
    StepGroup("pos_d", _named("pos_d", "xyz"), "P_d, m"),
    StepGroup("vel_d", _named("vel_d", "xyz"), "V_d, m/s"),
    StepGroup("acc_d", _named("acc_d", "xyz"), "A_d, m/s^2"),
    StepGroup("q_d", _named("q_d", "0123"), "Q_d, body→ENU"),
    StepGroup("omega_d", _named("omega_d", "xyz"), "ω_d, rad/s"),
    StepGroup("omega_dot_d", _named("omega_dot_d", "xyz"), "ω̇_d, rad/s^2"),
    StepGroup("S", _named("S", "123"), "attitude sliding variable (45)"),
    StepGroup("S_prime", _named("Sp", "123"), "position sliding variable (56)"),
    StepGroup("F", _named("F", "xyz"), "F_a, N, FLU"),
    StepGroup("M", _named("M", "xyz"), "M_a, N·m, FLU"),
    StepGroup("rotor_speed", tuple(f"Omega_{i}" for i in range(1, 13)), "Ω_1..Ω_12, airframe units"),
    StepGroup("pos", state_vector.FIELDS[state_vector.POSITION], "P, m"),
    StepGroup("vel", state_vector.FIELDS[state_vector.VELOCITY], "V, m/s"),
    StepGroup("q", state_vector.FIELDS[state_vector.ATTITUDE], "Q, body→ENU"),
    StepGroup("omega", state_vector.FIELDS[state_vector.BODY_RATES], "ω, rad/s, FLU"),
    StepGroup("F_allocated", _named("Falloc", "xyz"), "force the rotors make, N, FLU (F unless saturated)"),
    StepGroup("M_allocated", _named("Malloc", "xyz"), "torque the rotors make, N·m (M unless saturated)"),
    StepGroup("saturated", ("saturated",), "1: F, M out of the rotors' reach; F_/M_allocated made instead"),
)
GROUPS_ADDED_LATER: dict[str, str | float] = {
    "F_allocated": "F",
    "M_allocated": "M",
    "saturated": 0.0,
}
"""STEP groups that older logs lack, and what stands for them there: the group to copy, or a
value. Before issue 10 the FC's allocation (23) + (33) knew no rotor limit, so the wrench it
allocated was always the commanded one, unsaturated; a log read back with these stand-ins
replays bit for bit on today's FC, whose allocation gives the same on an airframe that
stays within its limit."""
STEP_FIELDS: tuple[str, ...] = tuple(name for group in STEP_LAYOUT for name in group.fields)
STEP_INDEX: dict[str, int] = {name: i for i, name in enumerate(STEP_FIELDS)}
"""Field name → its index in an unpacked STEP record."""
STEP_GROUPS: dict[str, slice] = {
    group.name: slice(STEP_INDEX[group.fields[0]], STEP_INDEX[group.fields[-1]] + 1) for group in STEP_LAYOUT
}
"""Group name → its slice of an unpacked STEP record."""
STEP_RECORD = struct.Struct("<" + "d" * len(STEP_FIELDS))
_pack_step_record = STEP_RECORD.pack
BROADCAST = ("0.0.0.0", 0)


def pack_step(
    custom_mode: int,
    armed: bool,
    ref: Reference,
    attitude_sliding: Vec3,
    position_sliding: Vec3,
    force_flu_n: Vec3,
    torque_flu_nm: Vec3,
    rotor_speeds: Sequence[float],
    state: Sequence[float],
    allocated_force_flu_n: Vec3,
    allocated_torque_flu_nm: Vec3,
    saturated: bool,
) -> bytes:
    """One control step as a STEP record (:data:`STEP_LAYOUT` order)."""
    return _pack_step_record(
        custom_mode, 1.0 if armed else 0.0,
        *ref.pos_enu_m, *ref.vel_enu_mps, *ref.acc_enu_mps2, *ref.q_d, *ref.omega_d_radps,
        *ref.omega_dot_d_radps2, *attitude_sliding, *position_sliding, *force_flu_n, *torque_flu_nm,
        *rotor_speeds, *state, *allocated_force_flu_n, *allocated_torque_flu_nm, 1.0 if saturated else 0.0,
    )  # fmt: skip


class Recorder(Protocol):
    """What the flight controller records into: the onboard logger, a replay's capture, or
    nothing. ``step`` and ``time_us`` tag the records that follow (the control step that
    consumes or produced them, and the vehicle time). ``failure`` is None while records reach
    the log, else what stopped them (the logger process died)."""

    step: int
    time_us: int
    failure: str | None

    def record(self, kind: Kind, payload: bytes) -> None: ...

    def event(self, value: dict[str, object]) -> None: ...

    def maybe_flush(self) -> None: ...


class NullRecorder:
    """The recorder when logging is off: keeps the tags, records nothing."""

    failure: str | None = None  # nothing to fail

    def __init__(self) -> None:
        self.step = 0
        self.time_us = 0

    def record(self, kind: Kind, payload: bytes) -> None:
        """Nothing is kept."""

    def event(self, value: dict[str, object]) -> None:
        """Nothing is kept."""

    def maybe_flush(self) -> None:
        """Nothing to flush."""


def pack_address(addr: tuple[str, int]) -> bytes:
    return ADDRESS.pack(socket.inet_aton(addr[0]), addr[1])


def unpack_address(payload: bytes) -> tuple[tuple[str, int], bytes]:
    """(address, rest) of a GCS_IN / GCS_OUT payload."""
    ip, port = ADDRESS.unpack_from(payload)
    return (socket.inet_ntoa(ip), port), payload[ADDRESS.size :]


def encode_json(value: object) -> bytes:
    return json.dumps(value, separators=(",", ":")).encode()


def run_metadata(airframe: dict[str, object], params: dict[str, float], argv: list[str]) -> dict[str, object]:
    """What every log says about its run: package version, git revision, airframe, parameters."""
    return {
        "package": "fofro",
        "version": __version__,
        "git_revision": _git_revision(),
        "airframe": airframe,
        "parameters": params,
        "command_line": argv,
        "started_utc": dt.datetime.now(dt.UTC).isoformat(),
        "pid": os.getpid(),
    }


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None
