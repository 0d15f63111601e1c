"""MAVLink over UDP: every datagram holds whole frames (mavlink.io "MAVLink over UDP").

A UDP datagram arrives whole or not at all, so a frame the end of a datagram cuts short can
never be completed by the next one. pymavlink's parser keeps such a start of a frame and waits
for the bytes its header promises: two bytes ``FD FF`` from anyone (a MAVLink 2 header that
announces 255 payload bytes) made a vehicle swallow the station's next 13 heartbeats and
commands as the rest of that frame, signed or not. Both sides parse each datagram on its own.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink


def parse_datagram(parser: mavlink.MAVLink, data: bytes) -> list[Any]:
    """Every message in one datagram, BAD_DATA included; whatever is left of a frame cut short is
    dropped, so the next datagram starts afresh (also when pymavlink raises, which it does on some
    malformed input despite robust parsing; the exception is passed on)."""
    try:
        return parser.parse_buffer(data) or []
    finally:
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
