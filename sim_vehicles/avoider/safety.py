"""A safety filter around any avoider (beyond the paper; see the avoider issue).

Each step it checks the inner avoider's command: flown for ``horizon`` seconds at constant
velocity (no farther than the final waypoint, where it stops), would it come within ``margin`` of any neighbour's combined radius (neighbours also
moving at their tracked velocities), or within its own radius of a static obstacle or
strong-wind boundary (the zero-velocity objects of paper III.C; rectangles are checked
exactly, other shapes by their closest points)? If not, the command stands. Otherwise the filter picks,
among speed fractions x heading changes, the command closest to the inner one (``Candidates``: heading
first, then speed, in GA3C-CADRL's regime; the least progress lost along it in the UAV regime; stopping
only when no moving command is safe) that is safe for twice the horizon
(a vehicle that slowed down also tries fractions of its full speed), else for the horizon; if
none is, the one that touches nothing longest (a block, or a vehicle without the margin), then
the one a neighbour turning or stopping would touch last, then the one clear of the margin
longest. Any vehicle may also stop dead or turn at once (eq. 2: at its goal, or back to it after
a dodge), so within the next control step a command must not touch any place a moving neighbour
can reach from where it is now at its speed either (and, while the host is at rest, any place a vehicle
at rest beside it can reach at the host's speed: both may set off in the same step). A replacement is
looked at as far as its own arrival at the final waypoint, not the wanted command's.
How often it overrides is counted, so its influence can be reported.

With ``dodge`` (the UAV regime's avoider) the horizon is at least the time the vehicle takes to
move its own width aside, (2 radius + margin) / max speed: a 1 m/s UAV needs 1.3 s to clear a
5 m/s mover's line, and a 0.5 s look would see the conflict too late (GA3C-CADRL's regime keeps 0.5 s).
Beside a block, which may close the near side, a faster mover closing in is looked at for as long as
crossing its whole way takes (``SafetyFilter._crossing_time``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from planner.geometry import rectangle_distance

from sim_vehicles.avoider.base import Avoider, Command, NeighbourList, Observation, norm

# How far ahead and how wide: 0.5 s and 0.1 m, chosen on cases of env.sample_case (10 agents: at
# 1 s and 0.2 m the filter overrode the policy in 6% of decisions, extra time to goal p50/p75
# 0.08/1.47 s; at 0.5 s and 0.1 m in 1%, 0.01/0.88 s; no collision either way). Vehicles change
# velocity at once (eq. 2), so a short look suffices.
HORIZON = 0.5
MARGIN = 0.1
ESCAPE = 2.0  # a replacement command is checked for ESCAPE x HORIZON
ARRIVAL_MISS = 0.2  # m: a course passing the final waypoint this near stops there (the regime's GOAL_TOLERANCE)
STOPPED_SPEED = 0.05  # m/s: slower than this, a vehicle counts as stopped
SPEEDS = np.array([1.0, 0.75, 0.5, 0.25])
TURNS = np.radians([0, 15, -15, 30, -30, 45, -45, 60, -60, 90, -90, 120, -120, 150, -150, 180])


@dataclass(frozen=True, eq=False)
class Candidates:
    """The replacement commands a filter tries, in its order of preference (heading changes `turns` at speed
    fractions `speeds`), stopping last: were it preferred, a vehicle facing a stopped one would wait forever.
    One decision checks the ``checked_*`` rows: the wanted command (turn 0 at its own speed, set per
    decision), then the candidates."""

    turns: np.ndarray
    speeds: np.ndarray

    @classmethod
    def ordered_by(cls, cost: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> "Candidates":
        """Every turn x speed, cheapest ``cost(turns, speeds)`` first, ties in the order of ``TURNS`` (each with
        every speed of ``SPEEDS``, highest first); then the stop."""
        turns, speeds = np.repeat(TURNS, len(SPEEDS)), np.tile(SPEEDS, len(TURNS))
        order = np.argsort(np.round(cost(turns, speeds), 9), kind="stable")
        return cls(np.append(turns[order], 0.0), np.append(speeds[order], 0.0))

    @functools.cached_property
    def checked_turns(self) -> np.ndarray:
        return np.append(0.0, self.turns)

    @functools.cached_property
    def checked_speeds(self) -> np.ndarray:
        return np.append(1.0, self.speeds)

    @functools.cached_property
    def checked_units(self) -> np.ndarray:
        return np.column_stack([np.cos(self.checked_turns), np.sin(self.checked_turns)])


# GA3C-CADRL's regime: the smallest heading change first, then the highest speed
HEADING_FIRST = Candidates.ordered_by(lambda turns, speeds: np.zeros(len(turns)))
# the UAV regime: the least progress lost along the wanted command, 1 - fraction x cos(turn), so a 30 degree
# turn at speed (0.13) comes before three quarters of the speed straight on (0.25). Heading first, a quarter
# of the speed on the wanted heading was often the first clear for the escape look: it costs three quarters
# of a step's progress, where a 15 degree turn costs 3%. On 1000 2-agent validation cases (`cases --regime
# uav --agents 2 --count 1000 --seed 99000`) extra time p50/p75/p90 went from 0.0208/0.072/1.10 s to
# 0.0185/0.061/0.83 (ORCA 0.0201/0.089/2.69), on 300 10-agent ones (seed 9993) from -0.003/0.135/0.651 to
# -0.006/0.121/0.564, and fewer overrides left more of the decisions in conflict to the policy (66.1 to 71.7%
# and 53.3 to 55.3%).
PROGRESS_FIRST = Candidates.ordered_by(lambda turns, speeds: 1 - speeds * np.cos(turns))


@numba.njit(cache=True)
def turned(units: np.ndarray, heading: float) -> np.ndarray:
    """Unit vectors (K, 2) of turns from heading 0, rotated to `heading`: the directions of the candidates."""
    c, s = math.cos(heading), math.sin(heading)
    out = np.empty_like(units)
    for k in range(units.shape[0]):
        out[k, 0] = units[k, 0] * c - units[k, 1] * s
        out[k, 1] = units[k, 0] * s + units[k, 1] * c
    return out


def time_to_conflict(rel_position: np.ndarray, rel_velocity: np.ndarray, distance: np.ndarray | float) -> np.ndarray:
    """Earliest t >= 0 at which |p + v t| < distance, over the leading axes of p, v (..., 2) and
    distance (inf when never; 0 when already). The plain form for given pairs; the filter and the
    course use ``ConflictGeometry``, which expands it over all candidates at once."""
    p, v = np.asarray(rel_position, dtype=float), np.asarray(rel_velocity, dtype=float)
    if p.ndim == 1 and v.ndim == 1:
        p, v = p[None], v[None]
    return _earliest_root((v * v).sum(axis=-1), -(p * v).sum(axis=-1), (p * p).sum(axis=-1) - np.square(distance))


def _earliest_root(a: np.ndarray, opening: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Earliest t >= 0 at which a t^2 - 2 opening t + c < 0, i.e. |p + v t|^2 < d^2 with a = |v|^2,
    opening = -p.v (positive while closing in) and c = |p|^2 - d^2: 0 when c < 0 already, inf
    when never (moving apart, or passing wide)."""
    return np.where(c < 0, 0.0, _entry_from_outside(a, opening, c))


def _entry_from_outside(a: np.ndarray, opening: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``_earliest_root`` where c >= 0 (outside the distance at t = 0)."""
    disc = opening * opening - a * c
    t = (opening - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a, 1e-12)
    return np.where((disc >= 0) & (opening > 0), t, np.inf)


def first_rect_entry(position: np.ndarray, radius: float, rects: np.ndarray, velocities: np.ndarray, horizon: float,
                     step: float = 0.05) -> np.ndarray:
    """For each velocity (K, 2) flown straight from `position`, when it first comes within `radius`
    of a rectangle [x0, y0, x1, y1] (inf when never). Sampled at whole control steps `step` (at most
    every 0.05 s, then with the first step too) and at `horizon`, so the position the vehicle reaches at
    its next step is among the samples: spread evenly over a horizon that is no whole number of steps,
    they missed it, and a vehicle rounding a block's corner touched it."""
    if len(rects) == 0:
        return np.full(len(velocities), np.inf)
    grid = max(step, 0.05)
    times = grid * np.arange(1, int(horizon / grid + 1e-9) + 1)
    if step < grid:
        times = np.append(step, times)
    if not len(times) or times[-1] < horizon - 1e-9:
        times = np.append(times, horizon)
    points = position + velocities[:, None, :] * times[None, :, None]  # (K, S, 2)
    inside = (rectangle_distance(points, rects) < radius).any(axis=-1)  # (K, S); a vehicle touching one slides along it
    return np.where(inside.any(axis=1), times[np.argmax(inside, axis=1)], np.inf)


@dataclass(frozen=True, slots=True)
class ConflictGeometry:
    """The neighbours of one decision as arrays: relative positions, velocities, conflict distances.

    Planned paths keep exactly the radius from static things (no margin); a mover gets
    ``margin`` on top, a stopped vehicle a tenth of it (it is predictable, and its goal may lie
    close to ours). A neighbour already inside its conflict distance is ``inside``: for it a
    candidate that opens the distance is safe and one that closes it conflicts now, so the
    filter steers out instead of freezing.

    For candidate velocities w against neighbours at p moving at u, the relative velocity is
    u - w, so the quadratic of ``time_to_conflict`` expands into terms of one neighbour
    (|u|^2, p.u, |p|^2 - d^2, kept here) and the products w.u and w.p of each pair. A compiled
    kernel (``_conflict_kernel``) walks the (K, M) pairs: a decision checks dozens of candidates
    against its neighbours every control step, and a numpy expression per term cost more than
    the arithmetic.
    """

    hard: np.ndarray  # (M,) both radii
    reach: np.ndarray  # (M,) the conflict distance
    inside: np.ndarray  # (M,) bool
    moving: np.ndarray  # (M,) bool: a vehicle faster than STOPPED_SPEED
    touching: np.ndarray  # (M,) bool: within reach now (inside, or overlapping a static point)
    velocity: np.ndarray  # (M, 2) u
    offset: np.ndarray  # (M, 2) p
    speed_sq: np.ndarray  # (M,) |u|^2
    closing: np.ndarray  # (M,) p.u
    c_reach: np.ndarray  # (M,) |p|^2 - reach^2
    c_hard: np.ndarray  # (M,) |p|^2 - hard^2

    @classmethod
    def of(cls, obs: Observation, margin: float) -> "ConflictGeometry":
        n = obs.arrays
        hard, moving, c_hard = _margin_free_terms(obs)
        reach, c_reach, touching, inside = _reach_terms(hard, n.static, moving, n.distance_sq, float(margin))
        return cls(hard, reach, inside, moving, touching, np.ascontiguousarray(n.velocity), n.offset,
                   n.speed_sq, n.closing, c_reach, c_hard)

    def first_conflict(self, velocities: np.ndarray, hold: float = 0.0, free_speed: np.ndarray | None = None) -> np.ndarray:
        """For each candidate velocity (K, 2), the earliest conflict time over all neighbours. With `hold` > 0,
        also when it first touches (both radii, no margin) any place a neighbour can reach from where it is now
        at its `free_speed` (``free_speeds``), if within `hold` s: any vehicle may stop dead or turn at once
        (eq. 2), and the constant-velocity look alone let a 5 m/s UAV fly into one that had just arrived ahead
        of it, and two 5 m/s UAVs that had just dodged each other turn back to their goals at the same step and touch."""
        if hold > 0 and free_speed is None:
            raise ValueError("first_conflict: a hold needs the neighbours' free speeds")
        out = np.empty(len(velocities))
        _first_conflict_kernel(np.ascontiguousarray(velocities, dtype=float), self.velocity, self.offset, self.speed_sq, self.closing,
                               self.c_reach, self.c_hard, self.hard, self.inside, self.touching,
                               self.hard if free_speed is None else free_speed, float(hold), out)  # unread without a hold
        return out

    def conflict_times(self, velocities: np.ndarray) -> np.ndarray:
        """(K, M): when each candidate velocity (K, 2) first conflicts with each neighbour."""
        out = np.empty((len(velocities), len(self.hard)))
        _conflict_kernel(np.ascontiguousarray(velocities, dtype=float), self.velocity, self.offset, self.speed_sq, self.closing,
                         self.c_reach, self.c_hard, self.inside, self.touching, out)
        return out


@numba.njit(cache=True)
def _reach_terms(hard, static, moving, distance_sq, margin):
    """Each neighbour's conflict distance (``ConflictGeometry``'s rule), |p|^2 minus its square, and whether
    the host is within it already (touching) and, of a thing that is not static, inside."""
    m = hard.shape[0]
    reach, c_reach = np.empty(m), np.empty(m)
    touching, inside = np.empty(m, dtype=np.bool_), np.empty(m, dtype=np.bool_)
    for j in range(m):
        if static[j]:
            reach[j] = hard[j] * 0.999
        else:
            reach[j] = hard[j] + (margin if moving[j] else 0.1 * margin)
        c_reach[j] = distance_sq[j] - reach[j] * reach[j]
        touching[j] = c_reach[j] < 0
        inside[j] = touching[j] and not static[j]
    return reach, c_reach, touching, inside


@numba.njit(cache=True)
def _first_conflict_kernel(w, u, p, speed_sq, closing, c_reach, c_hard, hard, inside, touching, free_speed, hold, out):
    """The minimum over neighbours of ``_conflict_kernel``'s times, for each candidate w (K, 2), into `out` (K,);
    with `hold` > 0, of the times at which w touches what a neighbour can reach from p at its `free_speed`
    (``_reach_entry_time``) too, where not after `hold`."""
    for k in range(w.shape[0]):
        wx, wy = w[k, 0], w[k, 1]
        w_sq = wx * wx + wy * wy
        first = np.inf
        for m in range(u.shape[0]):
            opening = (wx * p[m, 0] + wy * p[m, 1]) - closing[m]
            if touching[m]:
                t = np.inf if inside[m] and opening <= 0 and c_hard[m] >= 0 else 0.0
            else:
                t = _entry_time(speed_sq[m] + w_sq - 2.0 * (wx * u[m, 0] + wy * u[m, 1]), opening, c_reach[m])
            if hold > 0 and free_speed[m] > 0 and c_hard[m] >= 0:
                held = _reach_entry_time(w_sq, wx * p[m, 0] + wy * p[m, 1], c_hard[m], hard[m], free_speed[m])
                if held <= hold:
                    t = min(t, held)
            first = min(first, t)
        out[k] = first


@numba.njit(cache=True, inline="always")
def _reach_entry_time(w_sq, w_dot_p, c_hard, hard, speed):
    """When a host flying w first touches (both radii, `hard`) a neighbour at p that may fly any way at its
    `speed` from now on: |p - w t| < hard + speed t, i.e. (|w|^2 - speed^2) t^2 - 2 (w.p + hard speed) t
    + |p|^2 - hard^2 < 0 (inf when never). Written as c / (opening + sqrt(disc)), the earliest root holds
    whatever the sign of the leading term (a host slower than the neighbour is caught in the end)."""
    a = w_sq - speed * speed
    opening = w_dot_p + hard * speed
    disc = opening * opening - a * c_hard
    if disc < 0:
        return np.inf
    denominator = opening + math.sqrt(disc)
    return c_hard / denominator if denominator > 0 else np.inf


@numba.njit(cache=True, inline="always")
def _entry_time(a, opening, c):
    """``_entry_from_outside`` for one pair."""
    disc = opening * opening - a * c
    if disc >= 0 and opening > 0:
        return (opening - math.sqrt(disc)) / max(a, 1e-12)
    return np.inf


@numba.njit(cache=True)
def _conflict_kernel(w, u, p, speed_sq, closing, c_reach, c_hard, inside, touching, out):
    """``_entry_from_outside`` for every pair of candidate velocity w (K, 2) and neighbour (M): the
    relative speed |u - w|^2 = |u|^2 + |w|^2 - 2 w.u and the opening -p.(u - w) = w.p - p.u, into `out`
    (K, M). A neighbour within reach already (``touching``) conflicts now, unless it is ``inside`` and the
    candidate opens the distance (and they do not overlap)."""
    for k in range(w.shape[0]):
        wx, wy = w[k, 0], w[k, 1]
        w_sq = wx * wx + wy * wy
        for m in range(u.shape[0]):
            opening = (wx * p[m, 0] + wy * p[m, 1]) - closing[m]
            if touching[m]:
                out[k, m] = np.inf if inside[m] and opening <= 0 and c_hard[m] >= 0 else 0.0
                continue
            out[k, m] = _entry_time((speed_sq[m] + w_sq) - 2.0 * (wx * u[m, 0] + wy * u[m, 1]), opening, c_reach[m])


@numba.njit(cache=True)
def _arrival_kernel(w, gx, gy, miss_sq):
    """``SafetyFilter._arrivals`` for velocities w (K, 2) and the waypoint at (gx, gy) from the host: the time each
    passes closest to it, where that is ahead and no farther from it than sqrt(miss_sq); else inf."""
    out = np.empty(w.shape[0])
    for k in range(w.shape[0]):
        at = (w[k, 0] * gx + w[k, 1] * gy) / max(w[k, 0] * w[k, 0] + w[k, 1] * w[k, 1], 1e-12)
        dx, dy = gx - w[k, 0] * at, gy - w[k, 1] * at
        out[k] = at if at > 0 and dx * dx + dy * dy <= miss_sq else np.inf
    return out


def free_speeds(obs: Observation) -> np.ndarray:
    """(M,) the speed at which each neighbour may fly any way from now on: a mover's own; for a vehicle at rest
    beside a host at rest too, the host's top speed (the fleet's, as far as the host knows), since both may
    set off in the same control step; 0 for static things and for a stopped vehicle beside a moving host (it
    has arrived, and a host that kept clear of where it might go could not park beside it). Two 5 m/s UAVs
    starting 0.25 m apart, each seeing the other at rest and nudging past it, touched at their first step
    (test case 86 of ``cases --regime uav --agents 10 --count 500 --seed 7710``, looked at after that table
    was made). Built once per observation, and only by the filter's reach check that reads it."""
    speeds = obs.__dict__.get("_free_speeds")
    if speeds is None:
        n = obs.arrays
        at_rest = float(obs.velocity @ obs.velocity) <= STOPPED_SPEED**2
        moving = _margin_free_terms(obs)[1]
        speeds = obs.__dict__["_free_speeds"] = np.where(moving, np.sqrt(n.speed_sq), obs.max_speed if at_rest else 0.0) * ~n.static
    return speeds


def _margin_free_terms(obs: Observation) -> tuple[np.ndarray, ...]:
    """The terms of ``ConflictGeometry`` that no margin changes, built once per observation (the
    course and the filter both ask, with margins of their own), kept as functools.cached_property
    keeps its value: in the instance's __dict__."""
    terms = obs.__dict__.get("_conflict_terms")
    if terms is None:
        n = obs.arrays
        hard = n.radius + obs.radius
        moving = ~n.static & (n.speed_sq > STOPPED_SPEED**2)
        terms = obs.__dict__["_conflict_terms"] = (hard, moving, n.distance_sq - hard * hard)
    return terms


@functools.cache
def warm_up() -> None:
    """Compile (or load from numba's cache) the conflict kernels now, not at a vehicle's first conflict in
    flight: from a cold cache that takes a second or more, in which a fleet at 50x would fall behind."""
    obs = Observation(np.zeros(2), np.zeros(2), 0.5, 1.0, 0.0, np.ones(2), False, 0.05,
                      NeighbourList(np.array([[1.0, 0.0]]), np.array([[-1.0, 0.0]]), np.array([0.5]), ["vehicle"]))
    ConflictGeometry.of(obs, MARGIN).first_conflict(turned(HEADING_FIRST.checked_units, 0.0))
    _arrival_kernel(np.ones((1, 2)), 1.0, 1.0, ARRIVAL_MISS**2)


class SafetyFilter:
    def __init__(self, inner: Avoider, horizon: float = HORIZON, margin: float = MARGIN, name: str | None = None, dodge: bool = False) -> None:
        warm_up()
        self.inner, self.horizon, self.margin, self.dodge = inner, horizon, margin, dodge
        self.candidates = PROGRESS_FIRST if dodge else HEADING_FIRST
        self.name = name or f"safe-{inner.name}"
        self.decisions = 0
        self.overrides = 0
        self.overridden: dict[str, int] = {}  # overrides by who made the inner decision (the inner avoider's `last`, if it says)

    @property
    def override_rate(self) -> float:
        return self.overrides / self.decisions if self.decisions else 0.0

    def horizon_for(self, obs: Observation) -> float:
        """How far ahead this decision looks (s): with ``dodge``, long enough to step out of a mover's way,
        across it where a block may close the near side (``_crossing_time``)."""
        if not self.dodge:
            return self.horizon
        return max(self.horizon, (2 * obs.radius + self.margin) / max(obs.max_speed, 1e-6), self._crossing_time(obs))

    def _crossing_time(self, obs: Observation) -> float:
        """The time to cross the whole way of a mover that is faster than the vehicle and closing in, while a
        block is nearer than that mover's conflict distance (0 when there is none).

        The dodge look is the time to step one's own width aside, out of a mover's way on the side the vehicle
        is on. A block that near may close that side, and a mover faster than the vehicle cannot be outrun: the
        way out is across the mover's line, twice its conflict distance (2 (r + r_j) + margin) at the vehicle's
        speed. Found on validation case 189 of ``cases --regime uav --agents 10 --count 1000 --seed 9983``: a
        1.5 m/s UAV along a block's south side, 0.33 m from it, a 2.7 m/s mover closing from behind on a line
        that rose into its own; the filter stepped in 0.8 s before contact, with no way out left. Kept in the
        observation, as ``free_speeds`` is: the look and the replacement (``_at_speed``) both ask."""
        if not len(obs.blocked_rects) or not obs.neighbours:
            return 0.0
        key = ("_crossing_time", self.margin)
        if key not in obs.__dict__:
            obs.__dict__[key] = self._crossing_time_now(obs)
        return obs.__dict__[key]

    def _crossing_time_now(self, obs: Observation) -> float:
        n = obs.arrays
        faster = ~n.static & (n.speed_sq > obs.max_speed**2)
        if not faster.any():
            return 0.0
        closing = (n.offset * (n.velocity - obs.velocity)).sum(axis=1) < 0
        reach = _margin_free_terms(obs)[0] + self.margin  # both radii, as the conflict geometry's
        near_block = float(rectangle_distance(obs.position, obs.blocked_rects).min())
        crossing = faster & closing & (reach > near_block)
        return float(2 * reach[crossing].max() - self.margin) / max(obs.max_speed, 1e-6) if crossing.any() else 0.0

    def _first_conflict(self, obs: Observation, neighbours: ConflictGeometry, velocities: np.ndarray, horizon: float) -> np.ndarray:
        """For each candidate velocity (K, 2), the earliest conflict time over all neighbours (and what they can
        reach within the next control step) and rectangles."""
        return np.minimum(neighbours.first_conflict(velocities, obs.dt, free_speeds(obs)), self._wall_entry(obs, velocities, horizon))

    @staticmethod
    def _wall_entry(obs: Observation, velocities: np.ndarray, horizon: float) -> np.ndarray | float:
        """When each candidate velocity first touches a rectangle (``first_rect_entry``; inf with none in sight)."""
        if not len(obs.blocked_rects):
            return np.inf
        return first_rect_entry(obs.position, obs.radius, obs.blocked_rects, velocities, horizon, obs.dt)

    def decide(self, observation: Observation) -> Command:
        self.decisions += 1
        wanted = self.inner.decide(observation)
        if not observation.neighbours and len(observation.blocked_rects) == 0:
            return wanted
        arrival = self._arrival(observation, wanted)
        look = self.horizon_for(observation)
        horizon = min(look, arrival)
        # the wanted command first, then the candidates: one evaluation serves both the check and the search
        candidates = self.candidates
        speeds = candidates.checked_speeds * max(wanted.speed, 0.25 * observation.max_speed)
        speeds[0] = wanted.speed
        velocities = turned(candidates.checked_units, wanted.heading) * speeds[:, None]
        geometry = ConflictGeometry.of(observation, self.margin)
        conflict = self._first_conflict(observation, geometry, velocities, ESCAPE * look)
        if conflict[0] > horizon:
            return wanted
        self.overrides += 1
        maker = getattr(self.inner, "last", self.inner.name)
        self.overridden[maker] = self.overridden.get(maker, 0) + 1
        return self._replacement(observation, geometry, wanted, speeds[1:], velocities[1:], conflict[1:], look)

    def clear(self, obs: Observation, velocities: np.ndarray) -> np.ndarray:
        """Which of these velocities (K, 2) the filter would let stand, wanted: none comes into conflict within its
        look (or before it arrives, for one that reaches the final waypoint)."""
        if not obs.neighbours and len(obs.blocked_rects) == 0:
            return np.ones(len(velocities), dtype=bool)
        look = self.horizon_for(obs)
        conflict = self._first_conflict(obs, ConflictGeometry.of(obs, self.margin), velocities, ESCAPE * look)
        return conflict > np.minimum(look, self._arrivals(obs, velocities))

    def _replacement(self, obs: Observation, geometry: ConflictGeometry, wanted: Command, speeds: np.ndarray, velocities: np.ndarray,
                     conflict: np.ndarray, look: float) -> Command:
        """The candidate (`speeds`, `velocities` and their `conflict` times, at fractions of the wanted speed)
        that replaces a conflicting command: the first clear for twice the look, the escape (one clear for just
        the look may only postpone the conflict: slowing down before a head-on mover; beside a block with a faster
        mover closing in, the first at speed, ``_at_speed``), else one at fractions
        of the full speed clear for it, else the first clear for the look, else the least bad. Each candidate
        is looked at no farther than its own arrival (``_arrivals``)."""
        candidates = self.candidates
        headings = wanted.heading + candidates.turns
        arrivals = self._arrivals(obs, velocities)
        safe = np.flatnonzero(conflict > np.minimum(ESCAPE * look, arrivals))
        if len(safe) and self.dodge and self._crossing_time(obs) > 0:
            safe = self._at_speed(safe, speeds)
        if not len(safe) and wanted.speed < obs.max_speed:
            # a vehicle that slowed down may have to speed up again to get out of a mover's way (a 1.6 m/s
            # mover catches a 2.6 m/s UAV fleeing at half speed), and when nothing stays clear, a faster
            # command may still be the least bad (out of a pocket of blocks that a mover crosses)
            fast_speeds = candidates.speeds[:-1] * obs.max_speed  # the last candidate stops, as the others' does
            fast = turned(candidates.checked_units[1:-1], wanted.heading) * fast_speeds[:, None]
            fast_conflict, fast_arrivals = self._first_conflict(obs, geometry, fast, ESCAPE * look), self._arrivals(obs, fast)
            clear = np.flatnonzero(fast_conflict > np.minimum(ESCAPE * look, fast_arrivals))
            if len(clear):
                return Command(float(fast_speeds[clear[0]]), wanted.heading + float(candidates.turns[clear[0]]))
            speeds, headings = np.append(speeds, fast_speeds), np.append(headings, wanted.heading + candidates.turns[:-1])
            velocities, conflict = np.vstack([velocities, fast]), np.append(conflict, fast_conflict)
            arrivals = np.append(arrivals, fast_arrivals)
        if not len(safe):
            safe = np.flatnonzero(conflict > np.minimum(look, arrivals))
        best = int(safe[0]) if len(safe) else self._least_bad(obs, velocities, conflict, np.minimum(ESCAPE * look, arrivals))
        return Command(float(speeds[best]), float(headings[best]))

    @staticmethod
    def _at_speed(safe: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Of the clear candidates (indices `safe` into `speeds`), those at the top speed looked at, if any: beside a
        block, a faster mover closing in is got out of at speed. The smallest change clear for the escape look was
        often a quarter of the speed on the same heading, which stays in the mover's way with little to spare: a
        1.5 m/s UAV flying along a block's wall, a 2.68 m/s mover coming through the block on a line 1 m south of
        it, crept north at 0.38 m/s until a third vehicle closed the way north and the mover caught it (validation
        case 584 of ``cases --regime uav --agents 10 --count 1000 --seed 9993``)."""
        at_speed = safe[speeds[safe] >= speeds.max() - 1e-9]
        return at_speed if len(at_speed) else safe

    def _least_bad(self, obs: Observation, velocities: np.ndarray, conflict: np.ndarray, escape: np.ndarray) -> int:
        """When no candidate stays clear, the one that touches nothing longest (a block, or a vehicle
        without the margin, flying on as it does), then the one that a neighbour turning or stopping
        would touch last, then the one clear of the margin longest: coming within a passing vehicle's
        margin, or its reach, is no collision, and ranked by the margin's conflict alone a step into a
        wall beat it (a 1 m/s UAV squeezed between a block and a 2.3 m/s UAV passing it slid into the block)."""
        touching, walls = ConflictGeometry.of(obs, 0.0), self._wall_entry(obs, velocities, float(escape.max()))
        certain = np.minimum(touching.first_conflict(velocities), walls)
        possible = np.minimum(touching.first_conflict(velocities, obs.dt, free_speeds(obs)), walls)
        return int(np.lexsort((-conflict, -np.minimum(possible, escape), -np.minimum(certain, escape)))[0])

    @staticmethod
    def _arrivals(obs: Observation, velocities: np.ndarray) -> np.ndarray:
        """When each candidate velocity (K, 2) reaches the final waypoint, where the vehicle stops: inf for one
        that passes it by farther than ``ARRIVAL_MISS`` (or when the waypoint is not the final one). A
        candidate that flees looks its whole way: checked only as far as the wanted command's arrival, a
        1 m/s UAV 0.6 m from its goal, on a 1.7 m/s mover's line, was steered each step to the smallest
        turn clear for 0.6 s, along the mover's line, until it was caught (test case 89 of
        ``cases --regime uav --agents 6 --count 500 --seed 7706``, looked at after that table was made)."""
        if not obs.final_waypoint:
            return np.full(len(velocities), np.inf)
        gap = obs.waypoint - obs.position
        return _arrival_kernel(np.ascontiguousarray(velocities, dtype=float), float(gap[0]), float(gap[1]), ARRIVAL_MISS**2)

    @staticmethod
    def _arrival(obs: Observation, wanted: Command) -> float:
        """When the wanted command reaches the final waypoint, where the vehicle stops (inf when it is not the final one):
        the filter looks no farther ahead than that."""
        if not obs.final_waypoint or wanted.speed <= 0:
            return math.inf
        return norm(obs.waypoint - obs.position) / wanted.speed
