"""A safety filter around any avoider (beyond the paper; see the avoider issue).

Each step it checks the inner avoider's command: flown for ``horizon`` seconds at constant
velocity (no farther than the final waypoint, where it stops), would it come within ``margin`` of any neighbour's combined radius (neighbours also
moving at their tracked velocities), or within its own radius of a static obstacle or
strong-wind boundary (the zero-velocity objects of paper III.C; rectangles are checked
exactly, other shapes by their closest points)? If not, the command stands. Otherwise the filter picks,
among speed fractions x heading changes, the safe command closest to the inner one (heading
first, then speed); if none is safe for the whole horizon, the one that stays safe longest.
How often it overrides is counted, so its influence can be reported.
"""

from __future__ import annotations

import math

import numpy as np

from sim_vehicles.avoider.base import Avoider, Command, Neighbour, Observation

STOPPED_SPEED = 0.05  # m/s: slower than this, a vehicle counts as stopped
SPEEDS = (1.0, 0.75, 0.5, 0.25, 0.0)
TURNS = tuple(math.radians(d) for d in (0, 15, -15, 30, -30, 45, -45, 60, -60, 90, -90, 120, -120, 150, -150, 180))


def time_to_conflict(rel_position: np.ndarray, rel_velocity: np.ndarray, distance: float) -> np.ndarray:
    """Earliest t >= 0 at which |p + v t| < distance, per row (inf when never; 0 when already)."""
    p, v = np.atleast_2d(rel_position), np.atleast_2d(rel_velocity)
    a = np.einsum("ij,ij->i", v, v)
    b = 2.0 * np.einsum("ij,ij->i", p, v)
    c = np.einsum("ij,ij->i", p, p) - np.square(distance)
    out = np.full(len(p), np.inf)
    inside = c < 0
    out[inside] = 0.0
    disc = b * b - 4 * a * c
    hit = ~inside & (a > 1e-12) & (disc >= 0)
    t = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit])
    out[hit] = np.where(t >= 0, t, np.inf)
    return out


class SafetyFilter:
    def __init__(self, inner: Avoider, horizon: float = 2.0, margin: float = 0.3, name: str | None = None) -> None:
        self.inner, self.horizon, self.margin = inner, horizon, margin
        self.name = name or f"safe-{inner.name}"
        self.decisions = 0
        self.overrides = 0

    @property
    def override_rate(self) -> float:
        return self.overrides / self.decisions if self.decisions else 0.0

    def _first_conflict(self, obs: Observation, velocities: np.ndarray) -> np.ndarray:
        """For each candidate velocity (K, 2), the earliest conflict time over all neighbours and rectangles."""
        worst = self._first_entry(obs, velocities)
        for n in obs.neighbours:
            worst = np.minimum(worst, self._neighbour_conflict(obs, n, velocities))
        return worst

    def _neighbour_conflict(self, obs: Observation, n: Neighbour, velocities: np.ndarray) -> np.ndarray:
        """When each candidate first conflicts with one neighbour.

        Planned paths keep exactly the radius from static things (no margin); a mover gets
        ``margin`` on top, a stopped vehicle a tenth of it (it is predictable, and its goal may
        lie close to ours). Once inside the margin, a candidate that opens the distance is safe
        and one that closes it conflicts now, so the filter steers out instead of freezing.
        """
        rel_p = np.broadcast_to(n.position - obs.position, velocities.shape)
        rel_v = n.velocity - velocities  # the neighbour as seen from us
        hard = n.radius + obs.radius
        if n.kind == "static":
            return time_to_conflict(rel_p, rel_v, hard * 0.999)
        moving = float(np.hypot(*n.velocity)) > STOPPED_SPEED
        reach = hard + (self.margin if moving else 0.1 * self.margin)
        if float(np.hypot(*rel_p[0])) >= reach:
            return time_to_conflict(rel_p, rel_v, reach)
        closing = np.einsum("ij,ij->i", rel_p, rel_v) < 0
        return np.where(closing, 0.0, time_to_conflict(rel_p, rel_v, hard))

    def _first_entry(self, obs: Observation, velocities: np.ndarray) -> np.ndarray:
        """For each candidate velocity, when its straight flight first comes within the radius of a blocked rectangle."""
        rects = obs.blocked_rects
        if len(rects) == 0:
            return np.full(len(velocities), np.inf)
        times = np.linspace(0.0, self.horizon, int(self.horizon / 0.05) + 1)[1:]
        points = obs.position + velocities[:, None, :] * times[None, :, None]  # (K, S, 2)
        dx = np.maximum(np.maximum(rects[:, 0] - points[..., 0, None], 0.0), points[..., 0, None] - rects[:, 2])
        dy = np.maximum(np.maximum(rects[:, 1] - points[..., 1, None], 0.0), points[..., 1, None] - rects[:, 3])
        inside = (np.hypot(dx, dy) < obs.radius * 0.999).any(axis=-1)  # (K, S)
        return np.where(inside.any(axis=1), times[np.argmax(inside, axis=1)], np.inf)

    def decide(self, observation: Observation) -> Command:
        self.decisions += 1
        wanted = self.inner.decide(observation)
        if not observation.neighbours and len(observation.blocked_rects) == 0:
            return wanted
        horizon = self._horizon(observation, wanted)
        nominal = np.array([[wanted.speed * math.cos(wanted.heading), wanted.speed * math.sin(wanted.heading)]])
        if self._first_conflict(observation, nominal)[0] > horizon:
            return wanted
        base_speed = max(wanted.speed, 0.25 * observation.max_speed)
        candidates = [(s * base_speed, wanted.heading + turn) for turn in TURNS for s in SPEEDS]
        velocities = np.array([[s * math.cos(h), s * math.sin(h)] for s, h in candidates])
        conflict = self._first_conflict(observation, velocities)
        self.overrides += 1
        safe = np.flatnonzero(conflict > horizon)
        best = int(safe[0]) if len(safe) else int(np.argmax(conflict))  # candidates are ordered by preference
        speed, heading = candidates[best]
        return Command(speed, heading)

    def _horizon(self, obs: Observation, wanted: Command) -> float:
        """How far ahead to look: the vehicle stops at its final waypoint, so no farther than that."""
        if not obs.final_waypoint or wanted.speed <= 0:
            return self.horizon
        return min(self.horizon, float(np.hypot(*(obs.waypoint - obs.position))) / wanted.speed)
