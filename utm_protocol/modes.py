"""PX4's flight modes as MAVLink carries them (px4_custom_mode.h).

HEARTBEAT.custom_mode holds the main mode in bits 16-23 and the sub mode in bits 24-31;
MAV_CMD_DO_SET_MODE takes them as param2 (main) and param3 (sub) with
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in param1. MAVSDK sends these to any non-ArduPilot autopilot.
"""

from __future__ import annotations

MAIN_POSCTL = 3
MAIN_AUTO = 4
AUTO_LOITER = 3
AUTO_MISSION = 4


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main mode and sub mode."""
    return (main << 16) | (sub << 24)


def split_custom_mode(mode: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT.custom_mode."""
    return (mode >> 16) & 0xFF, (mode >> 24) & 0xFF


MISSION = custom_mode(MAIN_AUTO, AUTO_MISSION)  # AUTO.MISSION
LOITER = custom_mode(MAIN_AUTO, AUTO_LOITER)  # AUTO.LOITER
POSITION = custom_mode(MAIN_POSCTL)  # POSCTL
