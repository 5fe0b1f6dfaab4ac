"""A fast MAVLink 2 codec, generated from pymavlink's dialect metadata.

pymavlink's general path costs 7-25 µs per message on a 1 kHz loop (a header object, a
bytearray, a pure-Python CRC object per frame). Its generated classes already say everything a
codec needs: the wire-order fields (``ordered_fieldnames``), array lengths, the ``struct``
format (``unpacker``) and the CRC extra. From those this module builds:

- :func:`pack_message`: any pymavlink message object → the frame pymavlink would pack, byte
  for byte; the payload expression is compiled once per message class, the way mavgen writes
  pymavlink's own ``pack`` methods, and the frame is put together with one ``struct`` call and
  the same CRC-16/MCRF4XX (fastcrc, which pymavlink uses too). Signed links go to pymavlink.
- :class:`WireCodec`: one message type as flat tuples in wire order, both ways, for the
  lockstep messages ODOMETRY, HIL_ACTUATOR_CONTROLS and ESC_STATUS; it can decode only some of
  the values (:data:`ODOMETRY_STATE`: the state and its session number, no covariances).

``tests/test_fc_wire.py`` checks both against pymavlink, with hypothesis, for every message of
the development dialect (a superset of common).

ESC_STATUS (291, MAVLink common.xml) is missing from pymavlink 2.4.50's common and development
dialects, so its format is written out here (:class:`EscStatusFormat`) from its XML definition;
the test derives the CRC extra and the wire order from that XML with pymavlink's own generator.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import ClassVar, Protocol

import fastcrc
from pymavlink.dialects.v20 import common as mavlink

_crc = fastcrc.crc16.mcrf4xx
# STX, length, incompat flags, compat flags, seq, system, component, msgid low 16 bits, high 8
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_STX_V2 = 0xFD

Payload = Callable[[mavlink.MAVLink_message], bytes]


def build_frame(mav: mavlink.MAVLink, msg_id: int, crc_extra: bytes, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame of ``payload`` from ``mav`` (its ids and sequence counter,
    which it advances: pymavlink leaves that to ``send``)."""
    payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncation, one byte at least
    body = _HEADER.pack(
        _STX_V2, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16
    )[1:] + payload  # fmt: skip
    mav.seq = (mav.seq + 1) % 256
    return b"\xfd" + body + _CRC.pack(_crc(body + crc_extra))


def _wire_fields(message_class: type[mavlink.MAVLink_message]) -> list[tuple[str, int, bool]]:
    """(name, array length or 0, whether a char array) of each field, in wire order."""
    lengths = dict(zip(message_class.ordered_fieldnames, message_class.array_lengths))  # wire order
    types = dict(zip(message_class.fieldnames, message_class.fieldtypes))  # declaration order
    return [(name, lengths[name], types[name] == "char") for name in message_class.ordered_fieldnames]


def _payload_function(message_class: type[mavlink.MAVLink_message]) -> Payload:
    """``message → payload bytes``, compiled from the class's metadata: the fields in wire
    order, arrays element by element, char arrays from their raw bytes (as mavgen does)."""
    args = []
    for name, n, is_char in _wire_fields(message_class):
        if n and is_char:
            args.append(f"m._{name}_raw")
        elif n:
            args.extend(f"m.{name}[{i}]" for i in range(n))
        else:
            args.append(f"m.{name}")
    namespace = {"pack": message_class.unpacker.pack}
    exec(f"def payload(m):\n    return pack({', '.join(args)})\n", namespace)
    function: Payload = namespace["payload"]
    return function


_PAYLOADS: dict[type, tuple[Payload, bytes]] = {}


def pack_message(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """``msg`` as the frame ``msg.pack(mav)`` makes, then ``mav.seq`` advanced."""
    if mav.signing.sign_outgoing:
        out: bytes = msg.pack(mav)  # signing is rare and pymavlink's own
        mav.seq = (mav.seq + 1) % 256
        return out
    cls = type(msg)
    entry = _PAYLOADS.get(cls)
    if entry is None:
        entry = _PAYLOADS[cls] = (_payload_function(cls), bytes((cls.crc_extra,)))
    payload, crc_extra = entry
    return build_frame(mav, cls.id, crc_extra, payload(msg))


class MessageFormat(Protocol):
    """What the codec needs of a message type: a pymavlink message class has all three."""

    id: int
    crc_extra: int
    unpacker: struct.Struct


class EscStatusFormat:
    """ESC_STATUS (291) as MAVLink's common.xml defines it: ``index`` (uint8, the first ESC of
    the message), ``time_usec`` (uint64), ``rpm`` (int32[4]), ``voltage`` and ``current``
    (float[4]); wire order by field size, 57 bytes."""

    id: ClassVar[int] = 291
    crc_extra: ClassVar[int] = 10
    unpacker: ClassVar[struct.Struct] = struct.Struct("<Q4i4f4fB")  # time_usec, rpm, voltage, current, index


class WireCodec:
    """Pack and unpack one message type; fields are flat tuples in wire order.

    Args:
        message_class: the pymavlink class, e.g. ``MAVLink_odometry_message``, or a
            :class:`MessageFormat` written out.
        values: the indices of the wire-order values :meth:`unpack` returns, ascending (arrays
            count per element, see :func:`value_indices`); default all. The others are skipped.
    """

    def __init__(
        self,
        message_class: MessageFormat | type[mavlink.MAVLink_message],
        values: Sequence[int] | None = None,
    ) -> None:
        self.msg_id: int = message_class.id
        self._crc_extra = bytes((message_class.crc_extra,))
        self._struct: struct.Struct = message_class.unpacker
        fmt = self._struct.format
        if values is not None:  # the wanted values' codes, pad bytes for the others
            codes = _expanded(fmt[1:])
            if list(values) != sorted(set(values)) or not set(values) <= set(range(len(codes))):
                raise ValueError(f"values must be ascending indices below {len(codes)}, got {values}")
            wanted = set(values)
            fmt = "<" + "".join(c if i in wanted else f"{struct.calcsize(c)}x" for i, c in enumerate(codes))
            fmt = fmt.rstrip("0123456789x")  # no trailing pad: a shorter frame still unpacks in place
        self._unpacker = struct.Struct(fmt)
        self._size = self._unpacker.size
        self._id_bytes = bytes((self.msg_id & 0xFF, (self.msg_id >> 8) & 0xFF, self.msg_id >> 16))

    def pack(self, mav: mavlink.MAVLink, *fields: object) -> bytes:
        """A frame from ``mav`` (its system/component ids and sequence counter)."""
        return build_frame(mav, self.msg_id, self._crc_extra, self._struct.pack(*fields))

    def unpack(self, frame: bytes) -> tuple | None:
        """The fields of ``frame`` if it is exactly one valid, unsigned frame of this type,
        else None (the caller falls back to pymavlink, which explains what is wrong)."""
        n = len(frame)
        if (
            n < 12
            or frame[0] != _STX_V2
            or frame[2] != 0
            or n != frame[1] + 12
            or frame[7:10] != self._id_bytes
        ):
            return None
        if _crc(frame[1:-2] + self._crc_extra) != frame[-2] | frame[-1] << 8:
            return None
        if n - 12 >= self._size:
            return self._unpacker.unpack_from(frame, 10)
        return self._unpacker.unpack((frame[10:-2] + bytes(self._size))[: self._size])  # truncated zeros

    def matches(self, frame: bytes) -> bool:
        """Whether ``frame`` starts as a MAVLink 2 frame of this type (no other check)."""
        return len(frame) >= 10 and frame[0] == _STX_V2 and frame[7:10] == self._id_bytes

    @staticmethod
    def source(frame: bytes) -> tuple[int, int]:
        """(system id, component id) of a frame."""
        return frame[5], frame[6]


def value_indices(message_class: type[mavlink.MAVLink_message], *names: str) -> tuple[int, ...]:
    """The indices in a message's flat wire-order values of the fields ``names`` (an array
    field has one value per element, a char array one), in wire order."""
    fields = _wire_fields(message_class)
    unknown = set(names) - {name for name, _, _ in fields}
    if unknown:
        raise ValueError(f"{message_class.msgname} has no field {', '.join(sorted(unknown))}")
    out: list[int] = []
    index = 0
    for name, n, is_char in fields:
        count = 1 if is_char else n or 1
        if name in names:
            out.extend(range(index, index + count))
        index += count
    return tuple(out)


def _expanded(fmt: str) -> list[str]:
    """A ``struct`` format as one code per value: ``"Q4fB"`` → Q f f f f B; ``"50s"`` stays one."""
    out, count = [], ""
    for ch in fmt:
        if ch.isdigit():
            count += ch
        elif ch == "s":
            out.append(count + ch)
            count = ""
        else:
            out.extend(ch * int(count or 1))
            count = ""
    return out


ODOMETRY = WireCodec(mavlink.MAVLink_odometry_message)
ODOMETRY_STATE = WireCodec(
    mavlink.MAVLink_odometry_message,
    values=value_indices(
        mavlink.MAVLink_odometry_message,
        "time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed",
        "reset_counter",
    ),
)  # fmt: skip
"""ODOMETRY's time_usec, x, y, z, q[4], vx, vy, vz, rollspeed, pitchspeed, yawspeed and
reset_counter (the simulator's session number, :mod:`fofro_core.sim_link`) only."""
HIL_ACTUATOR_CONTROLS = WireCodec(mavlink.MAVLink_hil_actuator_controls_message)
ESC_STATUS = WireCodec(EscStatusFormat)
