"""The plain avoider: fly straight at the current waypoint at full speed, without overshooting it."""

from __future__ import annotations

import math

from sim_vehicles.avoider.base import Command, Observation


class StraightAvoider:
    name = "straight"

    def decide(self, observation: Observation) -> Command:
        dx, dy = observation.waypoint - observation.position
        distance = math.hypot(dx, dy)
        if distance < 1e-9:
            return Command(0.0, observation.heading)
        return Command(min(observation.max_speed, distance / observation.dt), math.atan2(dy, dx))
