"""A safety filter around any avoider (beyond the paper; see the avoider issue).

Each step it checks the inner avoider's command: flown for ``horizon`` seconds at constant
velocity (no farther than the final waypoint, where it stops), would it come within ``margin`` of any neighbour's combined radius (neighbours also
moving at their tracked velocities), or within its own radius of a static obstacle or
strong-wind boundary (the zero-velocity objects of paper III.C; rectangles are checked
exactly, other shapes by their closest points)? If not, the command stands. Otherwise the filter picks,
among speed fractions x heading changes, the command closest to the inner one (heading first,
then speed; stopping only when no moving command is safe) that is safe for twice the horizon,
else for the horizon; if none is, the one that stays safe longest.
How often it overrides is counted, so its influence can be reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_vehicles.avoider.base import Avoider, Command, Observation

# How far ahead and how wide: 0.5 s and 0.1 m, chosen on cases of env.sample_case (10 agents: at
# 1 s and 0.2 m the filter overrode the policy in 6% of decisions, extra time to goal p50/p75
# 0.08/1.47 s; at 0.5 s and 0.1 m in 1%, 0.01/0.88 s; no collision either way). Vehicles change
# velocity at once (eq. 2), so a short look suffices.
HORIZON = 0.5
MARGIN = 0.1
ESCAPE = 2.0  # a replacement command is checked for ESCAPE x HORIZON
STOPPED_SPEED = 0.05  # m/s: slower than this, a vehicle counts as stopped
SPEEDS = np.array([1.0, 0.75, 0.5, 0.25])
TURNS = np.radians([0, 15, -15, 30, -30, 45, -45, 60, -60, 90, -90, 120, -120, 150, -150, 180])
# candidates in order of preference: the smallest heading change first, then the highest speed;
# stopping comes last (were it preferred, a vehicle facing a stopped one would wait forever)
CANDIDATE_TURNS = np.append(np.repeat(TURNS, len(SPEEDS)), 0.0)
CANDIDATE_SPEEDS = np.append(np.tile(SPEEDS, len(TURNS)), 0.0)


def time_to_conflict(rel_position: np.ndarray, rel_velocity: np.ndarray, distance: np.ndarray | float) -> np.ndarray:
    """Earliest t >= 0 at which |p + v t| < distance, over the leading axes of p, v (..., 2) and
    distance (inf when never; 0 when already)."""
    p, v = np.asarray(rel_position, dtype=float), np.asarray(rel_velocity, dtype=float)
    if p.ndim == 1 and v.ndim == 1:
        p, v = p[None], v[None]
    px, py, vx, vy = p[..., 0], p[..., 1], v[..., 0], v[..., 1]
    a = vx * vx + vy * vy
    b = 2.0 * (px * vx + py * vy)
    c = px * px + py * py - np.square(distance)
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * np.maximum(a, 1e-12))
    hit = (a > 1e-12) & (disc >= 0) & (t >= 0)
    return np.where(c < 0, 0.0, np.where(hit, t, np.inf))


def first_rect_entry(position: np.ndarray, radius: float, rects: np.ndarray, velocities: np.ndarray, horizon: float) -> np.ndarray:
    """For each velocity (K, 2) flown straight from `position`, when it first comes within `radius`
    of a rectangle [x0, y0, x1, y1] (sampled every 0.05 s up to `horizon`; inf when never)."""
    if len(rects) == 0:
        return np.full(len(velocities), np.inf)
    times = np.linspace(0.0, horizon, max(int(horizon / 0.05), 1) + 1)[1:]
    points = position + velocities[:, None, :] * times[None, :, None]  # (K, S, 2)
    dx = np.maximum(np.maximum(rects[:, 0] - points[..., 0, None], 0.0), points[..., 0, None] - rects[:, 2])
    dy = np.maximum(np.maximum(rects[:, 1] - points[..., 1, None], 0.0), points[..., 1, None] - rects[:, 3])
    inside = (np.hypot(dx, dy) < radius * 0.999).any(axis=-1)  # (K, S)
    return np.where(inside.any(axis=1), times[np.argmax(inside, axis=1)], np.inf)


@dataclass(frozen=True)
class ConflictGeometry:
    """The neighbours of one decision as arrays: relative positions, velocities, conflict distances.

    Planned paths keep exactly the radius from static things (no margin); a mover gets
    ``margin`` on top, a stopped vehicle a tenth of it (it is predictable, and its goal may lie
    close to ours). A neighbour already inside its conflict distance is ``inside``: for it a
    candidate that opens the distance is safe and one that closes it conflicts now, so the
    filter steers out instead of freezing.
    """

    position: np.ndarray  # (M, 2), relative to the host
    velocity: np.ndarray  # (M, 2)
    hard: np.ndarray  # (M,) both radii
    reach: np.ndarray  # (M,) the conflict distance
    inside: np.ndarray  # (M,) bool
    moving: np.ndarray  # (M,) bool: a vehicle faster than STOPPED_SPEED

    @classmethod
    def of(cls, obs: Observation, margin: float) -> "ConflictGeometry":
        arrays = obs.arrays
        position, velocity, static = arrays.position - obs.position, arrays.velocity, arrays.static
        hard = arrays.radius + obs.radius
        moving = ~static & (np.hypot(velocity[:, 0], velocity[:, 1]) > STOPPED_SPEED)
        reach = np.where(static, hard * 0.999, hard + np.where(moving, margin, 0.1 * margin))
        inside = ~static & (np.hypot(position[:, 0], position[:, 1]) < reach)
        return cls(position, velocity, hard, reach, inside, moving)

    def first_conflict(self, velocities: np.ndarray) -> np.ndarray:
        """For each candidate velocity (K, 2), the earliest conflict time over all neighbours."""
        if len(self.hard) == 0:
            return np.full(len(velocities), np.inf)
        return self.conflict_times(velocities).min(axis=1)

    def conflict_times(self, velocities: np.ndarray) -> np.ndarray:
        """(K, M): when each candidate velocity (K, 2) first conflicts with each neighbour."""
        rel_v = self.velocity[None] - velocities[:, None]  # (K, M, 2): each neighbour as seen from us
        rel_p = self.position[None]  # broadcast against rel_v
        t = time_to_conflict(rel_p, rel_v, self.reach[None])
        if self.inside.any():
            closing = np.einsum("...i,...i->...", rel_p, rel_v) < 0
            escape = np.where(closing, 0.0, time_to_conflict(rel_p, rel_v, self.hard[None]))
            t = np.where(self.inside[None], escape, t)
        return t


class SafetyFilter:
    def __init__(self, inner: Avoider, horizon: float = HORIZON, margin: float = MARGIN, name: str | None = None) -> None:
        self.inner, self.horizon, self.margin = inner, horizon, margin
        self.name = name or f"safe-{inner.name}"
        self.decisions = 0
        self.overrides = 0

    @property
    def override_rate(self) -> float:
        return self.overrides / self.decisions if self.decisions else 0.0

    def _first_conflict(self, obs: Observation, neighbours: ConflictGeometry, velocities: np.ndarray) -> np.ndarray:
        """For each candidate velocity (K, 2), the earliest conflict time over all neighbours and rectangles."""
        entry = first_rect_entry(obs.position, obs.radius, obs.blocked_rects, velocities, self.horizon)
        return np.minimum(entry, neighbours.first_conflict(velocities))

    def decide(self, observation: Observation) -> Command:
        self.decisions += 1
        wanted = self.inner.decide(observation)
        if not observation.neighbours and len(observation.blocked_rects) == 0:
            return wanted
        horizon = self._horizon(observation, wanted)
        neighbours = ConflictGeometry.of(observation, self.margin)
        nominal = np.array([[wanted.speed * math.cos(wanted.heading), wanted.speed * math.sin(wanted.heading)]])
        if self._first_conflict(observation, neighbours, nominal)[0] > horizon:
            return wanted
        speeds = CANDIDATE_SPEEDS * max(wanted.speed, 0.25 * observation.max_speed)
        headings = wanted.heading + CANDIDATE_TURNS
        velocities = np.column_stack([speeds * np.cos(headings), speeds * np.sin(headings)])
        conflict = self._first_conflict(observation, neighbours, velocities)
        self.overrides += 1
        # a replacement must stay clear for twice the horizon where one can: one clear for just the
        # horizon may only postpone the conflict (slowing down before a head-on mover)
        safe = np.flatnonzero(conflict > self._horizon(observation, wanted, ESCAPE * self.horizon))
        if not len(safe):
            safe = np.flatnonzero(conflict > horizon)
        best = int(safe[0]) if len(safe) else int(np.argmax(conflict))  # candidates are ordered by preference
        return Command(float(speeds[best]), float(headings[best]))

    def _horizon(self, obs: Observation, wanted: Command, horizon: float | None = None) -> float:
        """How far ahead to look (default ``self.horizon``): the vehicle stops at its final waypoint, so no farther than that."""
        horizon = self.horizon if horizon is None else horizon
        if not obs.final_waypoint or wanted.speed <= 0:
            return horizon
        return min(horizon, float(np.hypot(*(obs.waypoint - obs.position))) / wanted.speed)
