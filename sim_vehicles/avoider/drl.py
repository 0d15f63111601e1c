"""The onboard DRL avoider: the trained GA3C-CADRL-style policy, behind conflict detection
(``course.ClearCourse``: a clear course is flown straight, things standing still are turned
round (GA3C-CADRL's regime) and encounters with movers go to the policy; in the UAV regime every
conflict goes to the policy but a near miss that a small turn clears), with a ``Detour`` and the
safety filter around it.

Every decision period (the one it was trained at, stored with its weights: 0.1 s for
GA3C-CADRL's regime, the control period for the UAV regime) the policy draws one of its 11
actions from its softmax at ``TEMPERATURE`` (the stochastic policy pi of paper III.C, sharpened;
each vehicle's draws are seeded, so runs repeat) given the GA3C-CADRL observation of the current waypoint and the
tracked neighbours (static obstacles and strong-wind boundaries among them, as zero-velocity
objects); the command is held in between. A far waypoint is shown LOOKAHEAD metres ahead on the
planned leg (``pursuit_target``), so the vehicle keeps to its path. The forward pass is plain numpy (``NumpyPolicy``).

Why a temperature: training keeps the softmax wide (its entropy bonus), and drawn at 1 a vehicle
with nothing near weaves 15 degrees either side of its line (it keeps straight in 37% of draws
9 m from its goal), which costs time. At 0.25 it keeps straight in about three draws of four;
at 0 (the most probable action) symmetric encounters deadlock more often. Chosen on cases of
our own generator (``env.sample_case``), not the shared test cases.
Two regimes' weights ship in this package (``regime.Regime``), each pair with the commands and
commits that made it in the ``.json`` beside it. The vehicles fly the UAV regime's:
``weights/policy-uav`` for ``drl``, trained behind the course (PPO, then taught a teacher's
decisions in conflict: the geometric teacher's, then the action teacher's, ``distill --course
--teacher geometric|actions``), and
``weights/policy-uav-alone`` for ``drl-raw``, taught what the whole ``drl`` avoider does
(``distill``, last with the detour's goals in its input, ``distill --detour``, kept off the actions
the avoider's filter would not let stand, ``--unsafe-weight``, and shown each block's sides, ``--wall-points``)
to fly every decision itself, and flown with the detour it was taught with (stages 11 and 12; stages 8-10 flew without it; stage 12 is the mean of ten DAgger snapshots, ``soup``); both see speed-normalised observations and decide
every control step. The temperature was chosen for the PPO-trained weights; the distilled ones
keep it (drawn at 0, an earlier snapshot of the ``drl`` network collided in one of 150 4-agent
validation cases). GA3C-CADRL's regime (0.5-1.5 m/s agents at 10 Hz, the shared test cases)
keeps the first ones, ``weights/policy`` and ``weights/policy-alone``
(``sim-vehicles avoider eval --regime ga3c``). Vehicles fly the ``.npz`` copies (numpy only, so
flight never imports torch); training and the benchmark use the ``.pt`` files.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.geometry import wall_points
from planner.scenario import Vehicles
from sim_vehicles.avoider import weights
from sim_vehicles.avoider.base import Command, Observation, norm
from sim_vehicles.avoider.course import ClearCourse
from sim_vehicles.avoider.inference import ACTIONS, NumpyPolicy, drawn
from sim_vehicles.avoider.observation import build, in_seconds, max_rows
from sim_vehicles.avoider.observation import warm_up as observation_warm_up
from sim_vehicles.avoider.safety import SafetyFilter
from sim_vehicles.avoider.way_round import REACHED, sensed_obstacles, way_round
from sim_vehicles.avoider.way_round import warm_up as way_round_warm_up

SHIPPED = Path(__file__).resolve().parent / "weights"
WEIGHTS = SHIPPED / "policy-uav.npz"  # drl: the UAV regime, trained behind the course (torch's copy: .pt)
ALONE_WEIGHTS = SHIPPED / "policy-uav-alone.npz"  # drl-raw: the UAV regime, trained to fly alone
GA3C_WEIGHTS = SHIPPED / "policy.npz"  # GA3C-CADRL's regime, behind the course and alone
GA3C_ALONE_WEIGHTS = SHIPPED / "policy-alone.npz"
TEMPERATURE = 0.25  # the softmax is drawn at logits / TEMPERATURE; 0 takes the most probable action
LOOKAHEAD = 10.0  # the policy was trained on goals up to ~20 m away: a farther waypoint is seen 10 m ahead on its leg


def pursuit_target(position: np.ndarray, leg_start: np.ndarray | None, waypoint: np.ndarray, lookahead: float = LOOKAHEAD) -> np.ndarray:
    """The goal the policy is shown for a far waypoint: ``lookahead`` metres ahead of the vehicle's
    foot on the leg (pure pursuit, so a vehicle pushed aside comes back to the planned path), or,
    with no leg, that far along the line to the waypoint."""
    if leg_start is not None:
        leg = waypoint - leg_start
        length = norm(leg)
        if length > 1e-9:  # scalar arithmetic, the same numbers as numpy's dot and clip (this runs every control step)
            dx, dy = float(position[0] - leg_start[0]), float(position[1] - leg_start[1])
            along = min(max((dx * float(leg[0]) + dy * float(leg[1])) / length, 0.0), length) + lookahead
            return waypoint if along >= length else leg_start + leg * (along / length)
    gap = waypoint - position
    return position + gap * (lookahead / norm(gap))


@dataclass
class Detour:
    """Beyond the paper: a way round a local minimum. A vehicle that has not come ``progress``
    metres closer to its waypoint for ``patience`` seconds is shown another goal for a while.
    Facing static things it senses (buildings, strong-wind regions; and those it sensed at its earlier
    ways round to this waypoint, ``remember``) it is shown the first corner
    of a way round them (``way_round``: a local search over what it senses, as PX4's local planner
    does) until it is within reach of it or twice the time the corner is away has passed. Else
    (typically a wall of vehicles parked at their goals, which the policy will not squeeze
    through, or no way round in sight) its goal is turned ``angle`` to the left for ``length``
    seconds, so it skirts the obstacle. Always the left, on every vehicle, like a rule of the road:
    two detouring vehicles do not mirror each other (on GA3C-CADRL's 10-agent cases, turning the
    same way freed 14 of 17 stuck cases; alternating sides, which undoes the last detour, freed 8).
    """

    patience: float = 4.0
    length: float = 3.0
    progress: float = 0.3
    angle: float = math.radians(75)
    best: float = math.inf
    stalled: float = 0.0
    remaining: float = 0.0
    waypoint: tuple[float, float] | None = None
    via: np.ndarray | None = None  # the corner of a way round static things, while it is flown to
    seen: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # static rectangles seen at this waypoint's ways round

    def remember(self, rects: np.ndarray) -> np.ndarray:
        """The static rectangles a way round to this waypoint keeps clear of: `rects`, in sight now, and those
        seen at its earlier ways round. A block just out of sensing range is still there: forgotten, the way
        round went over a corner from one side and back from the other as a block came in and out of range."""
        if len(rects):
            self.seen = np.unique(np.vstack([self.seen, np.round(rects, 3)]), axis=0)
        return self.seen

    def target(self, position: np.ndarray, waypoint: np.ndarray, shown: np.ndarray, elapsed: float,
               obstacles: Callable[[], np.ndarray] = lambda: np.zeros((0, 4)), radius: float = 0.0, speed: float = 1.0) -> np.ndarray:
        """The goal to show the policy instead of `shown` (the waypoint or its pursuit point), given what a way
        round must keep clear of (``way_round.sensed_obstacles``, asked only when one is searched) and the
        vehicle's radius and preferred speed."""
        key = (float(waypoint[0]), float(waypoint[1]))
        distance = norm(waypoint - position)
        if key != self.waypoint:
            self.waypoint, self.best, self.stalled, self.remaining, self.via = key, distance, 0.0, 0.0, None
            self.seen = np.zeros((0, 4))
            return shown
        if distance < self.best - self.progress:
            self.best, self.stalled = distance, 0.0
        else:
            self.stalled += elapsed
        reached = self.via is not None and norm(self.via - position) <= REACHED
        if reached or (self.remaining <= 0 and self.stalled >= self.patience):
            # a corner reached leads to the next one, if the target is still out of sight
            self.remaining, self.stalled = (0.0 if reached else self.length), 0.0
            self.via = way_round(position, shown, obstacles(), radius, toward=waypoint)
            if self.via is not None:
                self.remaining = max(self.length, 2 * norm(self.via - position) / max(speed, 1e-6))
            if reached:
                self.best = distance
        if self.remaining <= 0:
            self.via = None
            return shown
        self.remaining -= elapsed
        self.best = min(self.best, distance)
        if self.via is not None:
            return self.via
        c, s = math.cos(self.angle), math.sin(self.angle)
        gap = shown - position
        return position + np.array([c * gap[0] - s * gap[1], s * gap[0] + c * gap[1]])


def weights_for(course: bool, regime: str = "uav") -> Path:
    """The shipped weights for the policy behind the course (``drl``) or alone (``drl-raw``), of the UAV
    regime (what the vehicles fly) or of GA3C-CADRL's."""
    if regime == "ga3c":
        return GA3C_WEIGHTS if course else GA3C_ALONE_WEIGHTS
    return WEIGHTS if course else ALONE_WEIGHTS


def load_policy(path: Path = WEIGHTS) -> NumpyPolicy:
    """The onboard network from a weights file (.npz without torch; a .pt or training checkpoint through torch)."""
    return NumpyPolicy(weights.load(path))


class DrlPolicy:
    """The learned policy; bare (no course, no filter) it is the paper's DRL, ``drl-raw``: every command is the network's.
    `detour` None: as its weights were taught (with the detour's goals only if ``distill --detour`` taught them)."""

    name = "drl-raw"

    def __init__(self, policy: NumpyPolicy | None = None, sensing_range: float = Vehicles.sensing_range, temperature: float = TEMPERATURE,
                 seed: int = 0, detour: bool | None = None, course: ClearCourse | None = None) -> None:
        self.policy = policy or load_policy(weights_for(course is not None))
        self.sensing_range = sensing_range
        self.temperature = temperature
        self.rng = np.random.default_rng(seed)
        self._held: Command | None = None
        self._since = math.inf
        detour = self.policy.detour if detour is None else detour
        self.detour = Detour() if detour else None
        if detour:
            way_round_warm_up()
        self.course = course
        self.decisions = 0
        self.drawn = 0  # decisions the policy made (the others were clear courses)
        self.conflicts = 0  # decisions whose straight course was in conflict (all of them for the bare policy)
        self.last = "policy"  # who made the last decision: "policy" or "course"
        self.shown: np.ndarray | None = None
        observation_warm_up()  # compiled now, as the forward pass
        if self.policy.wall_points > 0:  # and the walk round a block's sides
            wall_points(np.zeros(2), np.array([[1.0, 1.0, 2.0, 2.0]]), 1.0, sensing_range)

    def decide(self, observation: Observation) -> Command:
        self._since += observation.dt
        period = self.policy.decision_period
        if self._held is not None and self._since < period - 1e-9:
            return self._held
        target = observation.waypoint
        distance = norm(target - observation.position)
        if distance > LOOKAHEAD:
            target = pursuit_target(observation.position, observation.leg_start, target)
        if self.detour is not None:
            target = self.detour.target(observation.position, observation.waypoint, target, min(self._since, period),
                                        lambda: sensed_obstacles(observation, self.detour.remember(observation.blocked_rects)),
                                        observation.radius, observation.max_speed)
        self.shown = target  # the goal this decision was made for: the waypoint, its pursuit point or the detour's
        at_corner = self.detour is not None and self.detour.via is not None
        command, conflict = (None, True) if self.course is None else self.course.resolve(observation, target, at_corner)
        self.conflicts += conflict
        self.last = "course" if command is not None else "policy"
        if command is None:
            command = self._draw(observation, target, distance)
        self._held, self._since = command, 0.0
        self.decisions += 1
        return command

    def observe(self, observation: Observation, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The policy's input: the host vector and the others within its sensing range (GA3C-CADRL's observation),
        with the blocks' sides for a network shown them."""
        n = observation.arrays
        position, velocity, radius = n.position, n.velocity, n.radius
        walls = self.policy.wall_points
        if walls > 0 and len(observation.blocked_rects):
            sides = wall_points(observation.position, observation.blocked_rects, walls * observation.max_speed, self.sensing_range)
            position, velocity = np.vstack([position, sides]), np.vstack([velocity, np.zeros_like(sides)])
            radius = np.concatenate([radius, np.zeros(len(sides))])
        host, others = build(observation.position, observation.heading, target, observation.max_speed,
                             observation.radius, position, velocity, radius, self.sensing_range, max_rows(walls > 0))
        return in_seconds(host, others, observation.max_speed) if self.policy.speed_normalised else (host, others)

    def _draw(self, observation: Observation, target: np.ndarray, distance: float) -> Command:
        """The policy's command: one action drawn from its softmax at the temperature."""
        self.drawn += 1
        logits = self.policy.logits(*self.observe(observation, target))
        choice = int(np.argmax(logits)) if self.temperature <= 0 else drawn(logits, self.temperature, self.rng.random())
        fraction, turn = ACTIONS[choice]
        speed = min(fraction * observation.max_speed, distance / observation.dt)
        return Command(speed, observation.heading + turn)


def make_drl(seed: int = 0, policy: NumpyPolicy | None = None, sensing_range: float = Vehicles.sensing_range,
             temperature: float = TEMPERATURE, detour: bool = True) -> SafetyFilter:
    """The ``drl`` avoider: the learned policy behind conflict detection, with its detour, inside the safety filter.
    A policy of the UAV regime (speed-normalised) was trained among static rectangles and still agents:
    it resolves those conflicts too, where GA3C-CADRL's regime leaves them to the course's turns, the
    course eases off near misses with a small turn before asking it (``ClearCourse.nudge``), and its
    filter looks as far ahead as a slow UAV needs to step out of a fast mover's way (``dodge``)."""
    policy = policy or load_policy(weights_for(course=True))
    uav = policy.speed_normalised
    course = ClearCourse(turn_round_static=not uav, nudge=uav)
    return SafetyFilter(DrlPolicy(policy, sensing_range, temperature, seed, detour=detour, course=course), name="drl", dodge=uav)
