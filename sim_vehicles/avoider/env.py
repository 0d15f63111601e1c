"""A vectorised multi-agent training environment in the style of GA3C-CADRL's (numpy).

E environments of N agents each, with the vehicles' point-mass dynamics (eq. 2) at the
regime's decision period (``regime.Regime``: GA3C-CADRL's 0.1 s, or a scenario's control
period). Cases come from ``regime.sample_case``: swaps, circles and random layouts at the
regime's speeds, radii and scale; some agents are non-cooperative (they fly straight at their
goals) and some are static; in the UAV regime also mixed speeds and static rectangles, seen as
their closest points (zero radius, zero velocity). Sensing is limited to the regime's range.

Reward (after GA3C-CADRL): +1 on reaching the goal (within 0.2 m), -0.25 on a collision (or
``collision_reward``), and
-0.1 + gap / 2 while the gap to another object is below 0.2 m; plus a small progress term
(0.05 per metre towards the goal, per metre of the preferred speed in a speed-normalised
regime) to speed up learning on this CPU-only budget. An agent that
arrives or collides stops where it is and stays visible as a static object; an agent past 8x
its straight-line time is stuck. An environment starts a new case when its learners are done.

With a ``course`` (``course.ClearCourse``, as the ``drl`` avoider flies) the learners are
trained as they are deployed: where the course is clear, or only things standing still are in
the way, the course steers them (``course_commands``) and the policy decides only the rest,
the encounters with movers.
"""

from __future__ import annotations

import numpy as np

from planner.geometry import along_boundary, nearest_on_rectangles
from sim_vehicles.avoider.base import Neighbour, Observation
from sim_vehicles.avoider.course import ClearCourse
from sim_vehicles.avoider.inference import ACTION_SPEEDS, ACTION_TURNS
from sim_vehicles.avoider.observation import build_batch, in_seconds, max_rows
from sim_vehicles.avoider.regime import GA3C, GOAL_TOLERANCE, LEARNER, NONCOOPERATIVE, STATIC, Regime, sample_case

__all__ = ["LEARNER", "NONCOOPERATIVE", "STATIC", "MultiAgentEnv", "sample_case"]
MAX_RECTS = 3


class MultiAgentEnv:
    def __init__(self, envs: int, agents: int, rng: np.random.Generator, regime: Regime = GA3C,
                 course: ClearCourse | None = None, collision_reward: float = -0.25) -> None:
        self.E, self.N, self.rng, self.regime, self.collision_reward = envs, agents, rng, regime, collision_reward
        self.dt, self.sensing_range = regime.decision_period, regime.sensing_range
        self.course = course
        shape = (envs, agents)
        self.rects = np.full((envs, MAX_RECTS, 4), np.nan)  # NaN rows: no rectangle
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
        case = sample_case(self.rng, self.N, self.regime)
        start, goal, speed, kind = case.start, case.goal, case.speed, case.kind
        self.position[e], self.goal[e], self.speed[e], self.radius[e], self.kind[e] = start, goal, speed, case.radius, kind
        self.rects[e] = np.nan
        self.rects[e, :len(case.rects)] = case.rects[:MAX_RECTS]
        self.velocity[e] = 0.0
        to_goal = goal - start
        self.heading[e] = np.arctan2(to_goal[:, 1], to_goal[:, 0]) + self.rng.normal(0, 0.3, self.N)
        self.active[e] = kind != STATIC
        straight = np.hypot(to_goal[:, 0], to_goal[:, 1]) / np.maximum(speed, 1e-6)
        self.limit[e] = np.ceil(8 * np.maximum(straight, 1.0) / self.dt).astype(int)
        self.steps[e] = 0

    def rect_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(nearest points (E, N, R, 2), gaps (E, N, R)) of each agent to its environment's rectangles (NaN: none)."""
        points = nearest_on_rectangles(self.position, self.rects[:, None, :, :])
        offset = points - self.position[:, :, None, :]
        return points, np.hypot(offset[..., 0], offset[..., 1])

    def wall_points(self, points: np.ndarray, gaps: np.ndarray, seconds: float) -> np.ndarray:
        """(E, N, 2R, 2): the points `seconds` of each agent's flight either way round each rectangle's boundary from
        its closest point (`points`, `gaps` of ``rect_points``), as a vehicle sees them (``planner.geometry.wall_points``;
        NaN where that rectangle is not in sight)."""
        along = (seconds * self.speed)[..., None]
        sides = along_boundary(points, self.rects[:, None, :, :], along)  # (E, N, R, 2, 2)
        seen = (gaps > 0) & (gaps <= self.sensing_range)
        return np.where(seen[..., None, None], sides, np.nan).reshape(self.E, self.N, -1, 2)

    def observe(self, speed_normalised: bool = False, goals: np.ndarray | None = None, wall_points: float = 0.0):
        """The learners' observations (host, others, counts); `speed_normalised`: ``in_seconds``; `goals` (E, N, 2):
        the goals they are shown, if not their own (a detour's corner); `wall_points` > 0: the blocks' sides too
        (``wall_points``)."""
        visible = np.ones((self.E, self.N), dtype=bool)
        points, gaps = self.rect_points()
        static = np.concatenate([points, self.wall_points(points, gaps, wall_points)], axis=2) if wall_points > 0 else points
        host, others, counts = build_batch(self.position, self.heading, self.goal if goals is None else goals, np.where(self.active, self.speed, 0.0), self.radius,
                                           self.velocity, visible, self.sensing_range, static, max_rows(wall_points > 0))
        if speed_normalised:
            host, others = in_seconds(host, others, self.speed)
        return host, others, counts

    def course_commands(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(steered, speed, heading), each (E, N): the learners the course steers and its commands."""
        steered = np.zeros((self.E, self.N), dtype=bool)
        speed, heading = np.zeros((self.E, self.N)), np.zeros((self.E, self.N))
        if self.course is None:
            return steered, speed, heading
        rect_points = self.rect_points()  # once for every learner's view
        for e, i in zip(*np.nonzero(self.active & (self.kind == LEARNER))):
            command = self.course.command(self._observation(e, i, rect_points), self.goal[e, i])
            if command is not None:
                steered[e, i], speed[e, i], heading[e, i] = True, command.speed, command.heading
        return steered, speed, heading

    def _observation(self, e: int, i: int, rect_points: tuple[np.ndarray, np.ndarray]) -> Observation:
        """Agent i of environment e as a vehicle sees itself and the others within sensing range
        (`rect_points`: ``rect_points()`` of this step)."""
        gap = np.hypot(*(self.position[e] - self.position[e, i]).T) - self.radius[e]
        others = tuple(Neighbour(self.position[e, j], self.velocity[e, j], float(self.radius[e, j]))
                       for j in np.flatnonzero(gap <= self.sensing_range) if j != i)
        points, rect_gap = rect_points
        near = np.flatnonzero(rect_gap[e, i] <= self.sensing_range)  # NaN rows compare false
        others += tuple(Neighbour(points[e, i, k], np.zeros(2), 0.0, "static") for k in near if rect_gap[e, i, k] > 0)
        return Observation(self.position[e, i], self.velocity[e, i], float(self.radius[e, i]), float(self.speed[e, i]),
                           float(self.heading[e, i]), self.goal[e, i], True, self.dt, others, blocked_rects=self.rects[e, near])

    def step(self, actions: np.ndarray, steered: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply (E, N) action indices for the learners, except those `steered` (``course_commands``).
        Returns (reward, done, learner mask before the step)."""
        learner = self.active & (self.kind == LEARNER)
        to_goal = self.goal - self.position
        dist_before = np.hypot(to_goal[..., 0], to_goal[..., 1])
        heading = np.where(learner, self.heading + ACTION_TURNS[actions], np.arctan2(to_goal[..., 1], to_goal[..., 0]))
        speed = np.minimum(np.where(learner, ACTION_SPEEDS[actions] * self.speed, self.speed), dist_before / self.dt)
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
        if np.isfinite(self.rects).any():
            rect_gap = self.rect_points()[1] - self.radius[..., None]
            nearest = np.minimum(nearest, np.nan_to_num(rect_gap, nan=np.inf).min(axis=-1))
        progress = (dist_before - dist_after) / (np.maximum(self.speed, 1e-6) if self.regime.speed_normalised else 1.0)
        reward = 0.05 * progress
        close = (nearest > 0) & (nearest < 0.2)
        reward = np.where(close, reward - 0.1 + nearest / 2, reward)
        collided = self.active & (nearest <= 0)
        arrived = self.active & ~collided & (dist_after < GOAL_TOLERANCE) & (self.kind != STATIC)
        stuck = self.active & ~collided & ~arrived & (self.steps[:, None] >= self.limit)
        reward = np.where(arrived, reward + 1.0, reward)
        reward = np.where(collided, reward + self.collision_reward, reward)
        done = collided | arrived | stuck
        for name, flags in (("goal", arrived), ("collision", collided), ("stuck", stuck)):
            self.outcomes[name] += int((flags & learner).sum())
        self.active &= ~done
        self.velocity[~self.active] = 0.0
        for e in np.flatnonzero(~(self.active & (self.kind == LEARNER)).any(axis=1)):
            self._reset(e)
        return reward * learner, done & learner, learner
