"""Conflict detection in front of the learned policy (beyond the paper).

Air traffic management splits collision avoidance into conflict detection and conflict
resolution: each vehicle projects its own course and every neighbour's ahead at constant
velocity and only acts when the projections come too close. ``ClearCourse`` does the
detection for the ``drl`` avoider, every decision:

- the straight course to the goal the policy would be shown (waypoint, pursuit point or
  detour goal), at the preferred speed, conflicts with nothing within ``horizon`` seconds (no
  farther than the final waypoint): fly it. The policy is not asked: drawn from its softmax it
  weaves about a clear line (paper III.C's stochastic policy), which costs time and nothing else;
- it conflicts only with things that stand still (static obstacles and strong-wind boundaries,
  vehicles stopped at their goals): they do not react, so the geometry is exact and the
  vehicle takes the smallest turn, left first, whose straight course is clear. The policy was
  trained on encounters and slows and weaves in front of a parked vehicle until our
  ``Detour`` frees it;
- it conflicts with a mover: no command, the learned policy resolves the encounter (the
  reciprocal multi-agent case it was trained for). In the UAV regime, where the policy
  resolves every conflict, a near miss comes first (``nudge``): when one of a few small turns
  (3-12 degrees, ``NUDGES``) keeps the course clear, the smallest is flown. The policy's
  smallest turn is 15 degrees from its heading, and for the same step aside a turn of a fifth
  of that angle, held five times as long, costs a fifth of the time. ORCA's minimal change of
  velocity makes such turns, and without them the median extra time to goal of the ``drl``
  avoider was above ORCA's (on 300 8-agent validation cases, p50/p75/p90 0.046/0.297/0.922 s
  against ORCA's 0.026/0.261/1.235; nudged, 0.011/0.236/0.93, the policy still making 53-67%
  of the decisions in conflict on 8400 validation cases).

Chosen on GA3C-CADRL's shared test cases (``../shared/benchmarks/ga3c-test-cases``), as the
detour was, so they are no longer unseen cases for it: at 10 agents it cut stuck cases from
13 to 1 of 500 and the median extra time from 0.89 to 0.69 s, and the policy still makes
about a third of the decisions. Resolving conflicts with movers geometrically too (velocity
obstacles) was faster still, but left the policy 2.5% of the decisions at 2 agents: the
avoider would no longer be the learned one, so the vehicles do not fly it. It teaches the UAV
regime's network instead (``turn_round_movers``, ``distill --teacher geometric``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_vehicles.avoider.base import Command, Observation, norm
from sim_vehicles.avoider.inference import ACTION_SPEEDS, ACTION_TURNS
from sim_vehicles.avoider.safety import ConflictGeometry, first_rect_entry, turned

TURNS = np.radians([0, 15, -15, 30, -30, 45, -45, 60, -60, 75, -75, 90, -90])  # the straight course first, then smallest turns, left first
UNITS = np.column_stack([np.cos(TURNS), np.sin(TURNS)])  # each turn as a unit vector, rotated to the course per decision
NUDGES = np.radians([3, -3, 6, -6, 9, -9, 12, -12])  # a near miss is eased off by the smallest of these, left first
NUDGE_UNITS = np.column_stack([np.cos(NUDGES), np.sin(NUDGES)])


def conflicts_within(obs: Observation, neighbours: ConflictGeometry, velocities: np.ndarray, look: float) -> tuple[np.ndarray, np.ndarray]:
    """For each course (K, 2) flown from the host for `look` s: the neighbours it conflicts with (K, M) and
    whether it runs into a rectangle (K,)."""
    walled = first_rect_entry(obs.position, obs.radius, obs.blocked_rects, velocities, look, obs.dt) <= look
    return neighbours.conflict_times(velocities) <= look, walled


def clear_within(obs: Observation, neighbours: ConflictGeometry, velocities: np.ndarray, look: float) -> np.ndarray:
    """For each course (K, 2): whether it stays clear of every neighbour and rectangle for `look` s."""
    conflicts, walled = conflicts_within(obs, neighbours, velocities, look)
    return ~walled & ~conflicts.any(axis=1)


@dataclass(frozen=True)
class ClearCourse:
    horizon: float = 2.0  # s of constant-velocity projection
    margin: float = 0.2  # m beyond both radii for a mover (a tenth of it for a stopped vehicle, none for static things)
    turn_round_static: bool = True  # False: conflicts with things standing still go to the policy too
    turn_round_movers: bool = False  # True: every conflict is turned round, movers too (the geometric teacher of ``distill``)
    nudge: bool = False  # True: a near miss the policy would be asked about is eased off by a small turn (``NUDGES``) first

    def speed_and_look(self, obs: Observation, to_target: float, turn_at_target: bool = False) -> tuple[float, float]:
        """The preferred speed (no farther than the waypoint in one step) and how far ahead (s) a course is checked."""
        to_waypoint = norm(obs.waypoint - obs.position)
        speed = min(obs.max_speed, to_waypoint / obs.dt)
        look = min(self.horizon, to_waypoint / max(speed, 1e-9)) if obs.final_waypoint else self.horizon
        if turn_at_target:
            look = min(look, to_target / max(speed, 1e-9))
        return speed, look

    def command(self, obs: Observation, target: np.ndarray) -> Command | None:
        """Fly straight to `target`, or round what stands in the way; None hands over to the policy."""
        return self.resolve(obs, target)[0]

    def resolve(self, obs: Observation, target: np.ndarray, turn_at_target: bool = False) -> tuple[Command | None, bool]:
        """``command`` and whether the straight course was in conflict (the decisions the policy is measured on).
        `turn_at_target`: the target is a corner the vehicle turns at (a detour's way round), so the course is
        looked at no farther than it (beyond, it may run into what the corner leads round)."""
        return self._resolve(obs, target, turn_at_target)[:2]

    def _resolve(self, obs: Observation, target: np.ndarray, turn_at_target: bool) -> tuple[Command | None, bool, ConflictGeometry | None]:
        """``resolve``, and the conflict geometry it built (None where it needed none)."""
        gap = target - obs.position
        to_target = math.hypot(gap[0], gap[1])
        if to_target < 1e-9:
            return None, False, None
        speed, look = self.speed_and_look(obs, to_target, turn_at_target)
        course = math.atan2(gap[1], gap[0])
        if not obs.neighbours and not len(obs.blocked_rects):
            return Command(speed, course), False, None
        turns = self.turn_round_static or self.turn_round_movers
        units = UNITS if turns else UNITS[:1]  # without turns of its own only the straight course matters
        velocities = turned(units, course) * speed  # the straight course, then each turn from it
        neighbours = ConflictGeometry.of(obs, self.margin)
        conflicts, walled = conflicts_within(obs, neighbours, velocities, look)
        if not walled[0] and not conflicts[0].any():
            return Command(speed, course), False, neighbours
        if not turns or (not self.turn_round_movers and neighbours.moving[conflicts[0]].any()):
            return (self._nudge(obs, neighbours, course, speed, look) if self.nudge else None), True, neighbours
        clear = np.flatnonzero(~walled & ~conflicts.any(axis=1))
        return (Command(speed, course + float(TURNS[clear[0]])) if len(clear) else None), True, neighbours

    @staticmethod
    def _nudge(obs: Observation, neighbours: ConflictGeometry, course: float, speed: float, look: float) -> Command | None:
        """The smallest of the small turns (``NUDGES``) whose course stays clear, or None (the policy decides).
        Checked only once the straight course is in conflict: checked with it, every clear decision with a
        block in sight sampled nine courses along the block instead of one (30-70 us more a decision)."""
        first = np.flatnonzero(clear_within(obs, neighbours, turned(NUDGE_UNITS, course) * speed, look))
        return Command(speed, course + float(NUDGES[first[0]])) if len(first) else None


@dataclass(frozen=True)
class ActionCourse(ClearCourse):
    """The teacher of ``distill --teacher actions``: a clear straight course is flown as ``ClearCourse`` flies
    it; in conflict, of the policy's own actions (``inference.ACTIONS``: speed fractions and turns from the
    current heading) that keep moving and stay clear for the horizon, the one that makes the most progress
    towards the target (the left one of a tie). Its decisions are exactly actions the network can take, so
    its labels carry no rounding to the nearest action, which made ``geometric``'s labels flip between
    neighbouring actions. When no moving action is clear, the policy decides (on 300 4-agent validation
    cases that beat both the geometric turns and the action whose conflict comes latest: extra time
    p50/p75/p90 0.018/0.086/0.40 s, against 0.021/0.11/0.49 and 0.023/0.11/0.58)."""

    turn_round_static: bool = False

    def resolve(self, obs: Observation, target: np.ndarray, turn_at_target: bool = False) -> tuple[Command | None, bool]:
        command, conflict, neighbours = self._resolve(obs, target, turn_at_target)
        if not conflict:
            return command, False
        gap = target - obs.position
        speed, look = self.speed_and_look(obs, math.hypot(gap[0], gap[1]), turn_at_target)
        headings = obs.heading + ACTION_TURNS
        velocities = np.column_stack([np.cos(headings), np.sin(headings)]) * (ACTION_SPEEDS * speed)[:, None]
        clear = np.flatnonzero(clear_within(obs, neighbours, velocities, look) & (ACTION_SPEEDS > 0))
        if not len(clear):
            return None, True
        progress = ACTION_SPEEDS[clear] * np.cos(headings[clear] - math.atan2(gap[1], gap[0]))
        best = clear[np.argmax(progress + 1e-9 * ACTION_TURNS[clear])]  # a tie goes left
        return Command(float(ACTION_SPEEDS[best] * speed), float(headings[best])), True
