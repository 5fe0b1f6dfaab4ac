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

import json
import socket
import struct
from enum import IntEnum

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


INPUT_KINDS = frozenset({Kind.GCS_IN, Kind.SIM_IN, Kind.WALL, Kind.TICK})
OUTPUT_KINDS = frozenset({Kind.GCS_OUT, Kind.SIM_OUT, Kind.STEP, Kind.EVENT})

# One control step, in the controller's frames (ENU/FLU, SI; rotor speeds in airframe units).
STEP_FIELDS: tuple[str, ...] = (
    "mode", "armed",
    "pos_d_x", "pos_d_y", "pos_d_z", "vel_d_x", "vel_d_y", "vel_d_z", "acc_d_x", "acc_d_y", "acc_d_z",
    "q_d_0", "q_d_1", "q_d_2", "q_d_3", "omega_d_x", "omega_d_y", "omega_d_z",
    "omega_dot_d_x", "omega_dot_d_y", "omega_dot_d_z",
    "S_1", "S_2", "S_3", "Sp_1", "Sp_2", "Sp_3",
    "F_x", "F_y", "F_z", "M_x", "M_y", "M_z",
    *(f"Omega_{i}" for i in range(1, 13)),
    "X", "Y", "Z", "Vx", "Vy", "Vz", "q0", "q1", "q2", "q3", "wx", "wy", "wz",
)  # fmt: skip
STEP_RECORD = struct.Struct("<" + "d" * len(STEP_FIELDS))
BROADCAST = ("0.0.0.0", 0)


def pack_address(addr: tuple[str, int]) -> bytes:
    return ADDRESS.pack(socket.inet_aton(addr[0]), addr[1])


def unpack_address(payload: bytes) -> tuple[tuple[str, int], bytes]:
    """(address, rest) of a GCS_IN / GCS_OUT payload."""
    ip, port = ADDRESS.unpack_from(payload)
    return (socket.inet_ntoa(ip), port), payload[ADDRESS.size :]


def encode_json(value: object) -> bytes:
    return json.dumps(value, separators=(",", ":")).encode()
