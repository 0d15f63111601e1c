"""The onboard avoiders a vehicle can fly, by name, and their codes in the UTM_AVOIDER parameter."""

from __future__ import annotations

AVOIDER_CODES = {"straight": 0, "drl": 1, "safe": 2, "drl-raw": 3}
AVOIDER_NAMES = tuple(sorted(AVOIDER_CODES))
DEFAULT_AVOIDER = "drl"
DESCRIPTIONS = {
    "drl": "the learned policy behind conflict detection, inside the safety filter (the default)",
    "drl-raw": "the learned policy alone (the paper's DRL)",
    "safe": "straight at the waypoint inside the safety filter",
    "straight": "straight at the waypoint, no avoidance",
}


def avoider_of_code(code: int) -> str | None:
    """The avoider a UTM_AVOIDER value selects, or None for a value that names none."""
    return next((name for name, c in AVOIDER_CODES.items() if c == code), None)


def help_text() -> str:
    return "; ".join(f"{name}: {DESCRIPTIONS[name]}" for name in ("drl", "drl-raw", "safe", "straight"))
