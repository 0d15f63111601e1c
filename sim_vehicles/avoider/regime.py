"""The vehicles a policy is trained and validated for (a regime), and random encounter cases in it.

GA3C-CADRL trained on people-sized agents: 0.5-1.5 m/s, radii 0.2-0.8 m, decisions at 10 Hz,
cases a few metres across (``GA3C``). Our UAVs fly at up to 5 m/s with a 0.6 m radius, sense
8 m and decide at the control rate (``uav_regime``, from a scenario's ``[vehicles]`` and its
UAVs and movers). A case (``sample_case``) draws GA3C-CADRL's layouts (swaps, circles, random
squares; Everett et al. 2018, IV.A) at the regime's ``scale`` and, in the UAV regime, also:

- mixed speeds: in ``mixed_share`` of the cases a few agents fly at the slowest speed among
  agents at the fastest (a 1 m/s vehicle among 5 m/s ones);
- non-cooperative movers at up to the regime's ``mover_speed``, flying straight through
  (as the head-on obstacle of paper IV.C), no faster than the slowest learner of the case can
  get out of the way of (``escapable_speed``);
- static rectangles in ``rect_share`` of the cases (buildings, or regions above zeta: the
  policy sees both the same way, as their closest boundary points, paper III.C), placed across
  the agents' straight lines, clear of every start and goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.geometry import rectangle_distance
from planner.scenario import Scenario

LEARNER, NONCOOPERATIVE, STATIC = 0, 1, 2
MIN_MOVER_SPEED = 0.05  # m/s: a mover that may not come nearer creeps (every agent of a case file has a speed)
GOAL_TOLERANCE = 0.2  # m: an agent this near its goal has arrived (in training and in evaluation)
RECT_CLEARANCE = 0.5  # m between a rectangle and any start or goal, beyond the agent's radius


@dataclass(frozen=True)
class Regime:
    name: str
    radius: tuple[float, float] = (0.2, 0.8)
    speed: tuple[float, float] = (0.5, 1.5)
    sensing_range: float = 8.0
    decision_period: float = 0.1  # s between the policy's decisions (the environment's step)
    scale: float = 1.0  # layout size relative to GA3C-CADRL's cases
    mover_share: float = 0.1  # of the agents other than the first: non-cooperative movers
    static_share: float = 0.08  # of the agents other than the first: standing still
    mover_speed: tuple[float, float] | None = None  # movers' own speeds (None: the agents' range)
    mixed_share: float = 0.0  # of the cases: slow agents among fast ones
    rect_share: float = 0.0  # of the cases: one to three static rectangles
    rect_side: tuple[float, float] = (1.0, 4.0)  # m, before the scale

    @property
    def speed_normalised(self) -> bool:
        """Whether a policy for it sees lengths in seconds at its preferred speed (the UAV regime)."""
        return self.name != "ga3c"


GA3C = Regime("ga3c")


def uav_regime(scenario: Scenario | None = None) -> Regime:
    """The regime of a scenario's vehicles (default: the UAVs of our scenarios, 0.6 m, up to 5 m/s, 8 m, 20 Hz)."""
    radii, speeds, movers = [0.6], [5.0], [5.0]
    sensing, rate = 8.0, 20.0
    if scenario is not None:
        radii = [u.radius for u in scenario.uavs] + [o.radius for o in scenario.dynamic_obstacles]
        speeds = [u.max_speed for u in scenario.uavs]
        movers = [o.speed for o in scenario.dynamic_obstacles] or speeds
        sensing, rate = scenario.vehicles.sensing_range, scenario.vehicles.control_rate_hz
    fastest = max(speeds)
    slowest = min(1.0, fastest)
    return Regime("uav", radius=(min(radii), max(radii)), speed=(slowest, fastest), sensing_range=sensing,
                  decision_period=1.0 / rate, scale=(slowest + fastest) / 2, mover_share=0.15, static_share=0.05,
                  mover_speed=(slowest, max(movers)), mixed_share=0.3, rect_share=0.3)


REGIMES = ("ga3c", "uav")


def regime_named(name: str, scenario: Scenario | None = None) -> Regime:
    if name == "ga3c":
        return GA3C
    if name == "uav":
        return uav_regime(scenario)
    raise ValueError(f"unknown regime {name!r} (known: {', '.join(REGIMES)})")


@dataclass
class Case:
    start: np.ndarray  # (n, 2)
    goal: np.ndarray  # (n, 2)
    speed: np.ndarray  # (n,) preferred speeds
    radius: np.ndarray  # (n,)
    kind: np.ndarray  # (n,) LEARNER, NONCOOPERATIVE or STATIC
    rects: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # (r, 4): x_min, y_min, x_max, y_max

    def rows(self) -> np.ndarray:
        """The agents as the case files' rows [start_x, start_y, goal_x, goal_y, pref_speed, radius]."""
        return np.column_stack([self.start, self.goal, self.speed, self.radius])


def _layout(rng: np.random.Generator, n: int, radius: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GA3C-CADRL's layouts at `scale`: (starts, goals, radii), the radii shrunk until every start and goal is apart."""
    layout = rng.choice(["swap", "circle", "random"], p=[0.2, 0.3, 0.5]) if n > 1 else "random"
    for _ in range(100):
        if layout == "circle":
            r = rng.uniform(max(2.0, 0.6 * n), 2.0 + 0.8 * n) * scale
            angles = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2 * np.pi / n + rng.normal(0, 0.1, n)
            start = r * np.column_stack([np.cos(angles), np.sin(angles)])
            goal = -start
        elif layout == "swap":
            half = rng.uniform(2.0, 6.0) * scale
            offsets = (np.arange(n) - (n - 1) / 2) * rng.uniform(1.8, 3.0) * scale
            start = np.column_stack([np.where(np.arange(n) % 2 == 0, -half, half), offsets])
            goal = start * np.array([-1.0, 1.0])
        else:
            side = rng.uniform(2.5, 3.5 + 0.45 * n) * scale  # as dense as GA3C-CADRL's random cases: ~4 m for 2-4 agents, ~8 m for 10
            start = rng.uniform(-side, side, (n, 2))
            goal = rng.uniform(-side, side, (n, 2))
        if _apart(start, radius) and _apart(goal, radius):
            break
        radius = radius * 0.9
    return start, goal, radius


def _apart(points: np.ndarray, radius: np.ndarray) -> bool:
    gap = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1)) - (radius[:, None] + radius[None]) - 0.2
    np.fill_diagonal(gap, 1.0)
    return bool((gap > 0).all())


def sample_case(rng: np.random.Generator, n: int, regime: Regime = GA3C) -> Case:
    """One random case of `n` agents in `regime` (agent 0 always a learner)."""
    radius = rng.uniform(*regime.radius, n)
    speed = rng.uniform(*regime.speed, n)
    start, goal, radius = _layout(rng, n, radius, regime.scale)
    kind = np.full(n, LEARNER)
    if n > 1:
        others = rng.random(n)
        kind[others < regime.mover_share] = NONCOOPERATIVE
        kind[(others >= regime.mover_share) & (others < regime.mover_share + regime.static_share)] = STATIC
        kind[0] = LEARNER
    if regime != GA3C:  # GA3C's regime draws its cases as the shipped weights' validation sets were drawn
        kind = _free_goals(start, goal, radius, kind)
    goal = np.where((kind == STATIC)[:, None], start, goal)
    if n > 1 and regime.mixed_share > 0 and rng.random() < regime.mixed_share:  # GA3C's cases draw nothing more
        slow = rng.permutation(n)[: int(rng.integers(1, n // 3 + 2))]
        speed = np.full(n, regime.speed[1])
        speed[slow] = regime.speed[0]
    if regime.mover_speed is not None:
        mover = np.maximum(np.minimum(rng.uniform(*regime.mover_speed, n), _escapable(start, speed, kind, regime)), MIN_MOVER_SPEED)
        speed = np.where(kind == NONCOOPERATIVE, mover, speed)
    rects = np.zeros((0, 4))
    if regime.rect_share > 0 and rng.random() < regime.rect_share:
        rects = _rects(rng, start, goal, radius, kind, regime)
    return Case(start, goal, speed, radius, kind, rects)


def escapable_speed(learner_speed: float, regime: Regime, distance: float | None = None) -> float:
    """The fastest mover a learner of this speed can get out of the way of, head on, with time to react.

    Seen at distance S (the sensing range, or nearer where the mover starts nearer), a mover at u
    closing head on leaves (S - d) / (u + v) seconds to move d = both radii and a margin aside at
    v: u <= v (S - d) / d. Half of that leaves the other half of the time to react (a 1 m/s UAV
    among our 8 m-sensing ones meets movers of up to 2.4 m/s; from 2.2 m/s on it meets any of up
    to 5 m/s)."""
    aside = 2 * regime.radius[1] + 0.2
    seen = regime.sensing_range if distance is None else min(distance, regime.sensing_range)
    return 0.5 * learner_speed * max(seen - aside, 0.0) / aside


def _escapable(start: np.ndarray, speed: np.ndarray, kind: np.ndarray, regime: Regime) -> np.ndarray:
    """(n,) for each agent as a mover: the fastest every learner of the case can escape from where they start."""
    learners = np.flatnonzero(kind == LEARNER)
    apart = np.hypot(*(start[:, None] - start[None, learners]).transpose(2, 0, 1))  # (n, learners)
    caps = [[escapable_speed(speed[i], regime, apart[j, k]) for k, i in enumerate(learners)] for j in range(len(start))]
    return np.min(np.array(caps), axis=1)


def _free_goals(start: np.ndarray, goal: np.ndarray, radius: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """The kinds with every agent that would stand still on another's goal (a circle's antipode) flying instead.
    Until none does: an agent made to fly has a goal of its own, which another still one may stand on (one
    pass left a learner's goal 0.49 m from a still agent, a case no avoider could solve)."""
    blocking = np.hypot(*(start[:, None] - goal[None]).transpose(2, 0, 1)) < radius[:, None] + radius[None] + 0.2  # [still, goal of]
    np.fill_diagonal(blocking, False)
    while True:
        freed = np.where((blocking & (kind == STATIC)[:, None] & (kind != STATIC)[None, :]).any(axis=1), LEARNER, kind)
        if (freed == kind).all():
            return kind
        kind = freed


def _rects(rng: np.random.Generator, start: np.ndarray, goal: np.ndarray, radius: np.ndarray, kind: np.ndarray,
           regime: Regime) -> np.ndarray:
    """One to three rectangles centred on points of the learners' straight lines, clear of starts and goals."""
    learners = np.flatnonzero(kind == LEARNER)
    points = np.concatenate([start, goal])
    reach = np.concatenate([radius, radius]) + RECT_CLEARANCE
    rects = []
    for _ in range(int(rng.integers(1, 4))):
        for _ in range(20):
            i = int(rng.choice(learners))
            centre = start[i] + rng.uniform(0.3, 0.7) * (goal[i] - start[i])
            half = rng.uniform(*regime.rect_side, 2) * regime.scale / 2
            rect = np.array([centre[0] - half[0], centre[1] - half[1], centre[0] + half[0], centre[1] + half[1]])
            if (rectangle_distance(points, rect[None])[:, 0] > reach).all():
                rects.append(rect)
                break
    return np.array(rects).reshape(-1, 4)
