"""The STATUSTEXT texts a vehicle sends and the ground station reads back.

Each text has one formatter (the vehicle's side) and one parser (the station's side), so the
two cannot drift apart. A STATUSTEXT carries at most 50 characters: every formatter keeps to it,
shortening the free-form part (a crash reason) where needed.
"""

from __future__ import annotations

import re

MAX_LENGTH = 50

_CRASH = re.compile(r"^UAV (\d+) crashed: (.*)$")
_FILTER = re.compile(r"^UAV (\d+) safety filter: ([0-9.]+)% of (\d+) overridden$")
_SEPARATION = re.compile(r"^UAV (\d+) lost separation with (vehicle|obstacle) (\d+)$")


def _fit(text: str) -> str:
    return text if len(text) <= MAX_LENGTH else text[:MAX_LENGTH - 1] + "~"


def crash(uav_id: int, reason: str) -> str:
    return _fit(f"UAV {uav_id} crashed: {reason}")


def parse_crash(text: str) -> tuple[int, str] | None:
    """(UAV id, reason) of a crash report, else None."""
    m = _CRASH.match(text)
    return (int(m.group(1)), m.group(2)) if m else None


def filter_report(uav_id: int, override_rate: float, decisions: int) -> str:
    """The safety filter's share of overridden commands, sent at the end of a mission."""
    return _fit(f"UAV {uav_id} safety filter: {100.0 * override_rate:.1f}% of {decisions} overridden")


def parse_filter_report(text: str) -> tuple[int, float, int] | None:
    """(UAV id, overridden percent, decisions) of a filter report, else None."""
    m = _FILTER.match(text)
    return (int(m.group(1)), float(m.group(2)), int(m.group(3))) if m else None


def separation_lost(uav_id: int, kind: str, ident: int) -> str:
    return _fit(f"UAV {uav_id} lost separation with {kind} {ident}")


def parse_separation_lost(text: str) -> tuple[int, str, int] | None:
    """(UAV id, the other's kind, its id) of a loss-of-separation report, else None."""
    m = _SEPARATION.match(text)
    return (int(m.group(1)), m.group(2), int(m.group(3))) if m else None
