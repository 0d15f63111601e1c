"""Zenoh sessions a test opens: forged payloads, and sessions as a member of a credentials directory."""

from __future__ import annotations

import json
from pathlib import Path

from utm_protocol import credentials
from utm_protocol.bus import Bus, make_config


def forged(ident: int, t: float, p, status: str = "flying", vel=(0.0, 0.0)) -> bytes:
    """A well-formed vehicle state for a UAV that may not exist."""
    return json.dumps({"v": 1, "kind": "vehicle", "id": ident, "t": t, "p": list(map(float, p)), "vel": list(vel), "r": 0.6,
                       "status": status, "tracked": []}).encode()


def member_bus(directory: Path, member: str, endpoint: str, mode: str = "peer") -> Bus:
    """A session joining `endpoint` with `member`'s certificate from `directory` (a "client" talks only to its router)."""
    return Bus(make_config([], [endpoint], mode=mode, credentials=credentials.load(directory, member)))
