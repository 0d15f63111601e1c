"""Heartbeats and silence on the vehicles' clock: what both sides agree "lost" means.

Both sides heartbeat once a simulated second (PX4 SITL's 1 Hz on its own clock), so that a
silence counted in simulated seconds means the same at any speed-up: ``COM_DL_LOSS_T`` on a
vehicle, the station's ``lost_after``. Two bounds hold in wall time: at most every
``MIN_PERIOD_S`` (ten a second: a fleet of hundreds must not drown in its own heartbeats) and at
least every ``MAX_PERIOD_S`` (MAVSDK and QGroundControl time a link out in wall time). A silence
is also never judged shorter than ``MIN_SILENCE_S`` of wall time nor three heartbeat periods, so
the scheduling of a busy host is not taken for a lost link; at 50x that floor is 50 simulated s.
"""

from __future__ import annotations

MIN_PERIOD_S = 0.1
MAX_PERIOD_S = 1.0
MIN_SILENCE_S = 1.0  # two sessions saw 0.5 s pauses of a whole process on a loaded 2-core host mark every vehicle lost at 50x
FIRST_HEARTBEAT_S = 20.0  # wall seconds a station waits for vehicles already running (`--connect-timeout`)
SPAWNED_FIRST_HEARTBEAT_S = 120.0  # for vehicles it starts itself: their first start compiles their kernels (numba's cache)


def heartbeat_period(speedup: float) -> float:
    """Wall seconds between heartbeats: one simulated second, within the wall-time bounds."""
    return min(MAX_PERIOD_S, max(MIN_PERIOD_S, 1.0 / speedup))


def silence_limit(simulated_s: float, speedup: float) -> float:
    """Wall seconds without a heartbeat after which a link counts as lost, for a limit of `simulated_s`."""
    return max(simulated_s / speedup, MIN_SILENCE_S, 3.0 * heartbeat_period(speedup))
