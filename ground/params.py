"""Parameter values on the wire.

PARAM_VALUE and PARAM_SET carry every value in one float32 field. Integer parameters travel
either C-cast (``float(value)``: ArduPilot, MAVProxy, and vehicles that advertise
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST or its deprecated alias PARAM_FLOAT) or bytewise
(the integer's bytes reinterpreted as a float: PX4, and vehicles that advertise
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mavlink

_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}  # fmt: skip
_FLOAT32 = struct.Struct("<f")
_FLOAT32_EXACT_INT = 2**24  # every integer up to this magnitude is exact in float32


ParamValue = int | float


def is_integer_type(param_type: int) -> bool:
    """Whether a MAV_PARAM_TYPE holds an integer that fits the 4-byte value field."""
    return param_type in _INT_FORMATS


def encode_value(value: ParamValue, param_type: int, bytewise: bool) -> float:
    """The float to put in PARAM_SET's ``param_value``; ValueError if the type cannot hold it."""
    if param_type == mavlink.MAV_PARAM_TYPE_REAL32:
        as_float = float(value)
        if not math.isfinite(as_float):
            raise ValueError(f"value must be finite, got {value}")
        try:
            return as_float32(as_float)
        except OverflowError:
            raise ValueError(f"value {value} out of range for a float32 parameter") from None
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        raise ValueError(f"unsupported parameter type {param_type}")
    if isinstance(value, float) and not value.is_integer():
        raise ValueError(f"integer parameter needs an integer value, got {value}")
    try:
        packed_int = struct.pack(fmt, int(value))
    except struct.error:
        raise ValueError(f"value {int(value)} out of range for {_type_name(param_type)}") from None
    if not bytewise:
        if abs(int(value)) > _FLOAT32_EXACT_INT:
            raise ValueError(f"value {int(value)} is not exact as a float (C-cast encoding)")
        return float(int(value))
    packed = packed_int.ljust(4, b"\0")
    as_float = _FLOAT32.unpack(packed)[0]
    # Bit patterns of signalling NaNs (int32 in [-8388607, -4194305] and [2139095041,
    # 2143289343]) are quieted by the CPU on the float32 → float64 → float32 round trip
    # that pymavlink's Python float field implies, so they cannot be sent bytewise.
    if _FLOAT32.pack(as_float) != packed:
        raise ValueError(f"value {int(value)} cannot be sent bytewise through a float field")
    return as_float


def as_float32(value: float) -> float:
    """``value`` rounded to float32, as it will read back from the wire."""
    return _FLOAT32.unpack(_FLOAT32.pack(value))[0]


def decode_value(param_value: float, param_type: int, bytewise: bool) -> ParamValue:
    """The value a PARAM_VALUE's ``param_value`` field carries for ``param_type``."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return param_value
    if not bytewise:
        return int(param_value)
    size = struct.calcsize(fmt)
    return struct.unpack(fmt, _FLOAT32.pack(param_value)[:size])[0]


def _type_name(param_type: int) -> str:
    return mavlink.enums["MAV_PARAM_TYPE"][param_type].name
