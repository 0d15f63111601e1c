"""The avoider interface: what a vehicle knows at a control step and the command it gets back.

An avoider turns one vehicle's view (its own state, its current waypoint, the tracked
neighbours and obstacles within sensing range) into a control u = (speed, heading) of eq. 2.
Vehicles call it once per control step; it must not block.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Neighbour:
    """Another object as the vehicle sees it: position, velocity and radius (static ones have zero velocity)."""

    position: np.ndarray
    velocity: np.ndarray
    radius: float
    kind: str = "vehicle"  # "vehicle", "obstacle" (dynamic), "static"


@dataclass(frozen=True)
class Observation:
    position: np.ndarray
    velocity: np.ndarray
    radius: float
    max_speed: float
    heading: float
    waypoint: np.ndarray
    final_waypoint: bool
    dt: float
    neighbours: tuple[Neighbour, ...] = field(default_factory=tuple)
    # nearby static rectangles (obstacles and regions above zeta) as rows (x_min, y_min, x_max, y_max),
    # for exact checks; the policy sees their closest points among the neighbours
    blocked_rects: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    leg_start: np.ndarray | None = None  # where the leg to `waypoint` begins (the previous waypoint), when known

    @cached_property
    def arrays(self) -> "NeighbourArrays":
        """The neighbours as arrays, built once per observation for whoever needs them."""
        n = self.neighbours
        position = np.array([x.position for x in n], dtype=float).reshape(-1, 2)
        velocity = np.array([x.velocity for x in n], dtype=float).reshape(-1, 2)
        offset = position - self.position
        return NeighbourArrays(position, velocity, np.array([x.radius for x in n], dtype=float),
                               np.array([x.kind == "static" for x in n], dtype=bool),
                               offset, (offset * offset).sum(axis=1), (velocity * velocity).sum(axis=1), (offset * velocity).sum(axis=1))


@dataclass(frozen=True)
class NeighbourArrays:
    position: np.ndarray  # (M, 2), absolute
    velocity: np.ndarray  # (M, 2)
    radius: np.ndarray  # (M,)
    static: np.ndarray  # (M,) bool
    # relative to the host, for the policy's observation and the conflict checks alike
    offset: np.ndarray  # (M, 2) position minus the host's
    distance_sq: np.ndarray  # (M,) |offset|^2
    speed_sq: np.ndarray  # (M,) |velocity|^2
    closing: np.ndarray  # (M,) offset . velocity (negative while the neighbour comes nearer a host at rest)


@dataclass(frozen=True)
class Command:
    speed: float
    heading: float


class Avoider(Protocol):
    name: str

    def decide(self, observation: Observation) -> Command: ...
