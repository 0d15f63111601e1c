"""How a parameter's value travels in PARAM_VALUE / PARAM_SET's float field, the way PX4 packs it
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32 parameter's four bytes are copied into the
float's bytes, not converted. Both sides read a value by its type, so INT32 5 is 5, never 7e-45."""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def pack(kind: int, value: float | int) -> float:
    """The float that carries `value` on the wire."""
    if kind == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def unpack(kind: int, wire: float) -> float | int:
    """The value a wire float of parameter type `kind` carries."""
    if kind == INT32:
        return struct.unpack("<i", struct.pack("<f", wire))[0]
    return float(wire)
