"""A fast MAVLink 2 codec for the two lockstep messages, ODOMETRY and HIL_ACTUATOR_CONTROLS.

Every control step packs one and parses the other on each side of the simulator link, and
pymavlink's general-purpose path costs about 7-10 µs per message there (object construction,
field reordering, per-call CRC objects). This codec packs and unpacks the wire-order payload
with the message's own ``struct`` format and CRC extra taken from pymavlink's generated
classes, and checks the frame with the same CRC-16/MCRF4XX (fastcrc, which pymavlink uses
too). ``tests/test_fc_wire.py`` checks it against pymavlink both ways. Everything else on the
links goes through pymavlink.
"""

from __future__ import annotations

import struct

import fastcrc
from pymavlink.dialects.v20 import common as mavlink

_crc = fastcrc.crc16.mcrf4xx
# STX, length, incompat flags, compat flags, seq, system, component, msgid low 16 bits, high 8
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_STX_V2 = 0xFD


class WireCodec:
    """Pack and unpack one message type; fields are flat tuples in wire order.

    Args:
        message_class: the pymavlink class, e.g. ``MAVLink_odometry_message``.
    """

    def __init__(self, message_class: type[mavlink.MAVLink_message]) -> None:
        self.msg_id: int = message_class.id
        self._crc_extra = bytes((message_class.crc_extra,))
        self._struct: struct.Struct = message_class.unpacker
        self._size = self._struct.size
        self._id_low, self._id_high = self.msg_id & 0xFFFF, self.msg_id >> 16

    def pack(self, mav: mavlink.MAVLink, *fields: object) -> bytes:
        """A frame from ``mav`` (its system/component ids and sequence counter)."""
        payload = self._struct.pack(*fields).rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncation
        header = _HEADER.pack(
            _STX_V2, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, self._id_low, self._id_high
        )
        mav.seq = (mav.seq + 1) % 256
        body = header[1:] + payload
        return header[:1] + body + _CRC.pack(_crc(body + self._crc_extra))

    def unpack(self, frame: bytes) -> tuple | None:
        """The fields of ``frame`` if it is exactly one valid, unsigned frame of this type,
        else None (the caller falls back to pymavlink, which explains what is wrong)."""
        n = len(frame)
        if n < 12 or frame[0] != _STX_V2 or frame[2] != 0:
            return None
        length = frame[1]
        if n != length + 12 or (frame[7] | frame[8] << 8 | frame[9] << 16) != self.msg_id:
            return None
        body = frame[1 : 10 + length]
        if _crc(body + self._crc_extra) != _CRC.unpack_from(frame, n - 2)[0]:
            return None
        payload = frame[10 : 10 + length]
        if length < self._size:
            payload += bytes(self._size - length)
        return self._struct.unpack(payload[: self._size])

    @staticmethod
    def source(frame: bytes) -> tuple[int, int]:
        """(system id, component id) of a frame."""
        return frame[5], frame[6]


ODOMETRY = WireCodec(mavlink.MAVLink_odometry_message)
HIL_ACTUATOR_CONTROLS = WireCodec(mavlink.MAVLink_hil_actuator_controls_message)
