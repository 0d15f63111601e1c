"""A vectorised multi-agent training environment in the style of GA3C-CADRL's (numpy).

E environments of N agents each, with the vehicles' point-mass dynamics (eq. 2) at a decision
period of ``dt`` (0.1 s). Cases are swaps, circles and random layouts with random preferred
speeds (0.5-1.5 m/s) and radii (0.2-0.8 m); some agents are non-cooperative (they fly straight
at their goals) and some are static. Random layouts put starts and goals in a square of half
side 2.5 to 3.5 + 0.45 N m. Sensing is limited to ``sensing_range``.

Reward (after GA3C-CADRL): +1 on reaching the goal (within 0.2 m), -0.25 on a collision, and
-0.1 + gap / 2 while the gap to another object is below 0.2 m; plus a small progress term
(0.05 per metre towards the goal) to speed up learning on this CPU-only budget. An agent that
arrives or collides stops where it is and stays visible as a static object; an agent past 8x
its straight-line time is stuck. An environment starts a new case when its learners are done.

With a ``course`` (``course.ClearCourse``, as the ``drl`` avoider flies) the learners are
trained as they are deployed: where the course is clear, or only things standing still are in
the way, the course steers them (``course_commands``) and the policy decides only the rest,
the encounters with movers.
"""

from __future__ import annotations

import numpy as np

from planner.scenario import Vehicles
from sim_vehicles.avoider.base import Neighbour, Observation
from sim_vehicles.avoider.course import ClearCourse
from sim_vehicles.avoider.inference import ACTIONS
from sim_vehicles.avoider.observation import build_batch

LEARNER, NONCOOPERATIVE, STATIC = 0, 1, 2
GOAL_TOLERANCE = 0.2
SPEED_FRACTION = np.array([a[0] for a in ACTIONS])
TURN = np.array([a[1] for a in ACTIONS])


def sample_case(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(starts (n, 2), goals (n, 2), preferred speeds, radii, kinds) of one random case."""
    radius = rng.uniform(0.2, 0.8, n)
    speed = rng.uniform(0.5, 1.5, n)
    layout = rng.choice(["swap", "circle", "random"], p=[0.2, 0.3, 0.5]) if n > 1 else "random"
    for _ in range(100):
        if layout == "circle":
            r = rng.uniform(max(2.0, 0.6 * n), 2.0 + 0.8 * n)
            angles = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2 * np.pi / n + rng.normal(0, 0.1, n)
            start = r * np.column_stack([np.cos(angles), np.sin(angles)])
            goal = -start
        elif layout == "swap":
            half = rng.uniform(2.0, 6.0)
            offsets = (np.arange(n) - (n - 1) / 2) * rng.uniform(1.8, 3.0)
            start = np.column_stack([np.where(np.arange(n) % 2 == 0, -half, half), offsets])
            goal = start * np.array([-1.0, 1.0])
        else:
            side = rng.uniform(2.5, 3.5 + 0.45 * n)  # as dense as GA3C-CADRL's random cases: ~4 m for 2-4 agents, ~8 m for 10
            start = rng.uniform(-side, side, (n, 2))
            goal = rng.uniform(-side, side, (n, 2))
        gap = np.hypot(*(start[:, None] - start[None]).transpose(2, 0, 1)) - (radius[:, None] + radius[None]) - 0.2
        gap_goal = np.hypot(*(goal[:, None] - goal[None]).transpose(2, 0, 1)) - (radius[:, None] + radius[None]) - 0.2
        np.fill_diagonal(gap, 1.0)
        np.fill_diagonal(gap_goal, 1.0)
        if (gap > 0).all() and (gap_goal > 0).all():
            break
        radius = radius * 0.9
    kind = np.full(n, LEARNER)
    if n > 1:
        others = rng.random(n)
        kind[others < 0.1] = NONCOOPERATIVE
        kind[(others >= 0.1) & (others < 0.18)] = STATIC
        kind[0] = LEARNER
    goal = np.where((kind == STATIC)[:, None], start, goal)
    return start, goal, speed, radius, kind


class MultiAgentEnv:
    def __init__(self, envs: int, agents: int, rng: np.random.Generator, dt: float = 0.1, sensing_range: float = Vehicles.sensing_range,
                 course: ClearCourse | None = None) -> None:
        self.E, self.N, self.rng, self.dt, self.sensing_range = envs, agents, rng, dt, sensing_range
        self.course = course
        shape = (envs, agents)
        self.position = np.zeros(shape + (2,))
        self.goal = np.zeros(shape + (2,))
        self.velocity = np.zeros(shape + (2,))
        self.heading = np.zeros(shape)
        self.speed = np.zeros(shape)
        self.radius = np.zeros(shape)
        self.kind = np.zeros(shape, dtype=int)
        self.active = np.zeros(shape, dtype=bool)
        self.steps = np.zeros(envs, dtype=int)
        self.limit = np.zeros(shape, dtype=int)
        self.outcomes = {"goal": 0, "collision": 0, "stuck": 0}
        for e in range(envs):
            self._reset(e)

    def _reset(self, e: int) -> None:
        start, goal, speed, radius, kind = sample_case(self.rng, self.N)
        self.position[e], self.goal[e], self.speed[e], self.radius[e], self.kind[e] = start, goal, speed, radius, kind
        self.velocity[e] = 0.0
        to_goal = goal - start
        self.heading[e] = np.arctan2(to_goal[:, 1], to_goal[:, 0]) + self.rng.normal(0, 0.3, self.N)
        self.active[e] = kind != STATIC
        straight = np.hypot(to_goal[:, 0], to_goal[:, 1]) / np.maximum(speed, 1e-6)
        self.limit[e] = np.ceil(8 * np.maximum(straight, 1.0) / self.dt).astype(int)
        self.steps[e] = 0

    def observe(self):
        visible = np.ones((self.E, self.N), dtype=bool)
        return build_batch(self.position, self.heading, self.goal, np.where(self.active, self.speed, 0.0), self.radius,
                           self.velocity, visible, self.sensing_range)

    def course_commands(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(steered, speed, heading), each (E, N): the learners the course steers and its commands."""
        steered = np.zeros((self.E, self.N), dtype=bool)
        speed, heading = np.zeros((self.E, self.N)), np.zeros((self.E, self.N))
        if self.course is None:
            return steered, speed, heading
        for e, i in zip(*np.nonzero(self.active & (self.kind == LEARNER))):
            command = self.course.command(self._observation(e, i), self.goal[e, i])
            if command is not None:
                steered[e, i], speed[e, i], heading[e, i] = True, command.speed, command.heading
        return steered, speed, heading

    def _observation(self, e: int, i: int) -> Observation:
        """Agent i of environment e as a vehicle sees itself and the others within sensing range."""
        gap = np.hypot(*(self.position[e] - self.position[e, i]).T) - self.radius[e]
        others = tuple(Neighbour(self.position[e, j], self.velocity[e, j], float(self.radius[e, j]))
                       for j in np.flatnonzero(gap <= self.sensing_range) if j != i)
        return Observation(self.position[e, i], self.velocity[e, i], float(self.radius[e, i]), float(self.speed[e, i]),
                           float(self.heading[e, i]), self.goal[e, i], True, self.dt, others)

    def step(self, actions: np.ndarray, steered: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply (E, N) action indices for the learners, except those `steered` (``course_commands``).
        Returns (reward, done, learner mask before the step)."""
        learner = self.active & (self.kind == LEARNER)
        to_goal = self.goal - self.position
        dist_before = np.hypot(to_goal[..., 0], to_goal[..., 1])
        heading = np.where(learner, self.heading + TURN[actions], np.arctan2(to_goal[..., 1], to_goal[..., 0]))
        speed = np.where(learner, SPEED_FRACTION[actions] * self.speed, np.minimum(self.speed, dist_before / self.dt))
        if steered is not None:
            mask, course_speed, course_heading = steered
            heading, speed = np.where(mask, course_heading, heading), np.where(mask, course_speed, speed)
        speed = np.where(self.active, speed, 0.0)
        self.heading = np.where(self.active, heading, self.heading)
        self.velocity = np.stack([speed * np.cos(self.heading), speed * np.sin(self.heading)], axis=-1)
        self.position = self.position + self.velocity * self.dt
        self.steps += 1

        to_goal = self.goal - self.position
        dist_after = np.hypot(to_goal[..., 0], to_goal[..., 1])
        rel = self.position[:, :, None] - self.position[:, None, :]
        gap = np.hypot(rel[..., 0], rel[..., 1]) - (self.radius[:, :, None] + self.radius[:, None, :])
        gap[:, np.arange(self.N), np.arange(self.N)] = np.inf
        nearest = gap.min(axis=-1)
        reward = 0.05 * (dist_before - dist_after)
        close = (nearest > 0) & (nearest < 0.2)
        reward = np.where(close, reward - 0.1 + nearest / 2, reward)
        collided = self.active & (nearest <= 0)
        arrived = self.active & ~collided & (dist_after < GOAL_TOLERANCE) & (self.kind != STATIC)
        stuck = self.active & ~collided & ~arrived & (self.steps[:, None] >= self.limit)
        reward = np.where(arrived, reward + 1.0, reward)
        reward = np.where(collided, reward - 0.25, reward)
        done = collided | arrived | stuck
        for name, flags in (("goal", arrived), ("collision", collided), ("stuck", stuck)):
            self.outcomes[name] += int((flags & learner).sum())
        self.active &= ~done
        self.velocity[~self.active] = 0.0
        for e in np.flatnonzero(~(self.active & (self.kind == LEARNER)).any(axis=1)):
            self._reset(e)
        return reward * learner, done & learner, learner
