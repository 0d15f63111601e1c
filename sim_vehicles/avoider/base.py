"""The avoider interface: what a vehicle knows at a control step and the command it gets back.

An avoider turns one vehicle's view (its own state, its current waypoint, the tracked
neighbours and obstacles within sensing range) into a control u = (speed, heading) of eq. 2.
Vehicles call it once per control step; it must not block.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol, overload

import numpy as np


def norm(v: np.ndarray) -> float:
    """The length of a 2-vector: math.hypot of its components (unpacked from the array, hypot(*v) cost three times
    as much, and the avoiders take several lengths every control step)."""
    return math.hypot(v[0], v[1])


@dataclass(frozen=True)
class Neighbour:
    """Another object as the vehicle sees it: position, velocity and radius (static ones have zero velocity)."""

    position: np.ndarray
    velocity: np.ndarray
    radius: float
    kind: str = "vehicle"  # "vehicle", "obstacle" (dynamic), "static"


class NeighbourList(Sequence[Neighbour]):
    """Neighbours held as arrays, as a vehicle's tracks and boundaries give them: a sequence of
    ``Neighbour`` made only when one is read (a vehicle in dense traffic has dozens every control
    step, and the avoiders read the arrays)."""

    def __init__(self, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, kinds: Sequence[str]) -> None:
        self.position, self.velocity = position.reshape(-1, 2), velocity.reshape(-1, 2)
        self.radius, self.kinds = np.asarray(radius, dtype=float), list(kinds)

    @classmethod
    def static(cls, points: np.ndarray) -> "NeighbourList":
        """Boundary points of static obstacles and strong wind: zero velocity, no radius."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return cls(points, np.zeros_like(points), np.zeros(len(points)), ["static"] * len(points))

    def __add__(self, other: "NeighbourList") -> "NeighbourList":
        if not other.kinds or not self.kinds:
            return other if not self.kinds else self
        return NeighbourList(np.concatenate([self.position, other.position]), np.concatenate([self.velocity, other.velocity]),
                             np.concatenate([self.radius, other.radius]), self.kinds + other.kinds)

    def __len__(self) -> int:
        return len(self.kinds)

    @overload
    def __getitem__(self, i: int) -> Neighbour: ...
    @overload
    def __getitem__(self, i: slice) -> list[Neighbour]: ...
    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        return Neighbour(self.position[i], self.velocity[i], float(self.radius[i]), self.kinds[i])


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
    neighbours: Sequence[Neighbour] = field(default_factory=tuple)
    # nearby static rectangles (obstacles and regions above zeta) as rows (x_min, y_min, x_max, y_max),
    # for exact checks; the policy sees their closest points among the neighbours
    blocked_rects: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    leg_start: np.ndarray | None = None  # where the leg to `waypoint` begins (the previous waypoint), when known

    @cached_property
    def arrays(self) -> "NeighbourArrays":
        """The neighbours as arrays, built once per observation for whoever needs them."""
        n = self.neighbours
        if isinstance(n, NeighbourList):
            position, velocity, radius, kinds = n.position, n.velocity, n.radius, n.kinds
        else:
            position = np.array([x.position for x in n], dtype=float).reshape(-1, 2)
            velocity = np.array([x.velocity for x in n], dtype=float).reshape(-1, 2)
            radius, kinds = np.array([x.radius for x in n], dtype=float), [x.kind for x in n]
        offset = position - self.position
        (x, y), (vx, vy) = offset.T, velocity.T  # column products: a row sum per term cost more than the arithmetic
        return NeighbourArrays(position, velocity, radius, np.array([k == "static" for k in kinds], dtype=bool),
                               offset, x * x + y * y, vx * vx + vy * vy, x * vx + y * vy)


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
