"""Dynamic obstacles: scripted movers (birds, other aircraft) from the scenario file.

A mover flies a polyline at a constant speed: its own waypoints, or the reverse of UAV k's
planned path (the paper's IV.C head-on case). That path is the mission UAV k actually accepted,
heard on the bus (``utm/vehicle/<k>/mission``); the mover waits at its start, UAV k's goal, and
sets off when UAV k starts flying, so the two meet head-on. Movers publish their state on
``utm/obstacle/<id>/state`` like vehicles do.
"""

from __future__ import annotations

import math

import numpy as np

from planner.scenario import DynamicObstacle, Scenario
from utm_protocol.messages import State


class Mover:
    def __init__(self, spec: DynamicObstacle, scenario: Scenario) -> None:
        self.spec = spec
        self.id = spec.id
        self.radius = spec.radius
        self.speed = spec.speed
        self.follows = spec.reverse_of_uav
        if self.follows is not None:
            uav = scenario.uav(self.follows)
            self.route = np.array([uav.goal, uav.start], dtype=float)  # until the mission is heard
        else:
            self.route = np.asarray(spec.waypoints, dtype=float)
        self.position = self.route[0].copy()
        self.velocity = np.zeros(2)
        self.leg = 1
        self.started = self.follows is None
        self.finished = False
        self.t = 0.0

    def hear_mission(self, uav_id: int, waypoints: np.ndarray) -> None:
        if uav_id == self.follows and not self.started and len(waypoints) >= 2:
            self.route = np.asarray(waypoints, dtype=float)[::-1].copy()
            self.position = self.route[0].copy()

    def hear_state(self, s: State) -> None:
        if s.kind == "vehicle" and s.id == self.follows and s.status == "flying":
            self.started = True

    def step(self, t: float, dt: float) -> None:
        self.t = t
        if not self.started or self.finished:
            self.velocity = np.zeros(2)
            return
        travel = self.speed * dt
        moved = np.zeros(2)
        while travel > 1e-12:
            if self.leg >= len(self.route):
                if self.spec.loop:
                    self.route = self.route[::-1].copy()
                    self.leg = 1
                else:
                    self.finished = True
                    break
            target = self.route[self.leg]
            gap = target - self.position
            distance = float(math.hypot(*gap))
            if distance <= travel:
                self.position = target.copy()
                moved += gap
                travel -= distance
                self.leg += 1
            else:
                step = gap / distance * travel
                self.position = self.position + step
                moved += step
                travel = 0.0
        self.velocity = moved / dt if dt > 0 else np.zeros(2)

    def state(self) -> State:
        status = "done" if self.finished else ("moving" if self.started else "waiting")
        return State("obstacle", self.id, self.t, self.position.copy(), self.velocity.copy(), self.radius, status)
