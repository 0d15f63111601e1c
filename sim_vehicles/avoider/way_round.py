"""A way round the static things a vehicle senses, for a vehicle that has stalled (beyond the paper).

The learned policy and the conflict detection look a couple of seconds ahead: in front of a wall
of buildings or strong-wind regions between a vehicle and its goal (a pocket of two blocks that
touch, say) they keep it pressed against the wall, which is a local minimum. PX4's local planner
searches a small map of what its sensors see; ``way_round`` does the same with the planner's
own search (Algorithm 1's A*, ``planner.astar``) on a fine grid over the rectangles the vehicle
senses, inflated by its radius, and returns the first corner of the shortcut path: the point to
fly to before the goal can be seen. Only the rectangles within sensing range are known, so the
way is local: from the corner the vehicle looks again.
"""

from __future__ import annotations

import functools

import numpy as np

from planner.astar import NoPathError, astar, shortcut
from planner.world import FreeSpace, Grid, clearance_margin
from sim_vehicles.avoider.base import Observation
from sim_vehicles.avoider.safety import STOPPED_SPEED

BETA = 0.15  # m: the local grid's cells; each adds beta / sqrt 2 to the clearance (at 0.25 m a 1.52 m way out closed for a 1.2 m UAV)
PAD = 10.0  # m of room round the vehicle and its target
NEAR = 1.0  # m: a corner this close is passed over for the next one
REACHED = 0.3  # m: a vehicle this close to its corner has reached it


def way_round(position: np.ndarray, target: np.ndarray, rects: np.ndarray, radius: float,
              toward: np.ndarray | None = None) -> np.ndarray | None:
    """The first corner of a shortest way from `position` to `target` round `rects` (x0, y0, x1, y1),
    keeping `radius`; None when the target is in sight, unreachable, or there is nothing to go round.
    A target within a rectangle's clearance (a pursuit point on a leg through a building) is replaced by
    the first free point past it on the line to `toward` (the waypoint: where the leg comes out of the
    block), else by the free point nearest it."""
    rects = np.asarray(rects, dtype=float).reshape(-1, 4)
    if not len(rects):
        return None
    # the grid's cells lie on one lattice wherever the vehicle is, so the free cell nearest it does not
    # jump from side to side as it moves (a vehicle within the clearance was led back and forth)
    lo = np.floor((np.minimum(position, target) - PAD) / BETA) * BETA
    hi = np.ceil((np.maximum(position, target) + PAD) / BETA) * BETA
    grid = Grid.over((float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])), BETA)
    space = FreeSpace(grid, np.zeros((grid.ny, grid.nx), dtype=bool), radius, rects, clearance_margin(radius, BETA))
    ends = [_free_point(space, position), _free_target(space, target, toward)]
    if ends[0] is None or ends[1] is None:
        return None
    try:
        path = shortcut(space, astar(space, ends[0], ends[1], search="jps"))
    except NoPathError:
        return None
    if ends[0] != (float(position[0]), float(position[1])):
        if np.hypot(*(np.array(ends[0]) - position)) > REACHED:
            return np.array(ends[0])  # within the clearance of a wall: out to the free point first, and look again from there
        # as good as at the free point (reached as soon as shown): the way on from it. Shown the point itself,
        # a vehicle in a 1.54 m gap between two blocks (a 1.2 m UAV) flew to a cell 0.15 m off, was turned back by
        # its filter, which looks past the point, and was shown the cell again, until its time ran out
        position = np.array(ends[0])
    # the way's own ends are the vehicle and the target; but a target within the clearance (a pursuit point
    # inside a building) is flown to as a free point (where the target itself would press the vehicle into
    # the wall), and that point is the way's last corner
    target_moved = ends[1] != (float(target[0]), float(target[1]))
    if target_moved:
        return _first_corner(space, position, path.waypoints[1:], None)
    return _first_corner(space, position, path.waypoints[1:-1], path.waypoints[-1])


def _first_corner(space: FreeSpace, position: np.ndarray, corners: np.ndarray, end: np.ndarray | None) -> np.ndarray | None:
    """The first of `corners` to fly to before `end` (None: the last corner is the way's end): one within
    NEAR is passed over for what follows it, if that is in sight (a corner just missed is not skipped when
    the way on cuts the block's edge; nor is the last one when the end is not in sight from here: a vehicle
    that had reached its corner but not yet rounded it was shown nothing and slid back along the wall). One
    within REACHED, reached already, is passed over for the next corner even if that is not quite in sight
    from here: shown it, a vehicle 0.14 m from the cell that leads into a gap between two blocks was turned
    away by its filter, which looks past the cell into the block, and shown the cell again for the rest of
    its case (validation case 53 of 2 agents, seed 99001)."""
    here = (float(position[0]), float(position[1]))
    for k, corner in enumerate(corners):
        distance = float(np.hypot(*(corner - position)))
        if distance > NEAR:
            return corner.copy()
        after = corners[k + 1] if k + 1 < len(corners) else end
        if after is None:
            return None
        if distance <= REACHED and k + 1 < len(corners):
            continue  # as good as at it (the detour counts it reached at once, and would be shown it again): the way on
        if not space.segment_is_free(here, (float(after[0]), float(after[1]))):
            return corner.copy()  # near, but the way on is not in sight from here
    return None


def sensed_obstacles(obs: Observation, remembered: np.ndarray | None = None) -> np.ndarray:
    """What a way round must keep clear of, as rectangles: the static ones the vehicle senses (or
    `remembered`, those it has seen, these among them) and, when there are any, the vehicles stopped near
    it (squares of their radius: a UAV parked at its goal by a building can close the only gap). With no
    static rectangle known there is nothing to go round."""
    rects = obs.blocked_rects if remembered is None else remembered
    if not len(rects):
        return rects
    n = obs.arrays
    stopped = ~n.static & (n.speed_sq <= STOPPED_SPEED**2)
    p, r = n.position[stopped], n.radius[stopped, None]
    return np.vstack([rects, np.column_stack([p - r, p + r])])


def _free_target(space: FreeSpace, target: np.ndarray, toward: np.ndarray | None) -> tuple[float, float] | None:
    """`target`, or for one within the clearance the first free point past it on the line to `toward`, no more
    than PAD beyond it, else the free point nearest it. Not the nearest first: that may lie in a pocket by the
    block, and as the pursuit point moves on with the vehicle, the way round led it into the pocket and out
    again (a vehicle ping-ponged under a block for its whole case)."""
    if space.point_is_free(float(target[0]), float(target[1])):
        return float(target[0]), float(target[1])
    if toward is not None:
        gap = np.asarray(toward, dtype=float) - target
        length = float(np.hypot(*gap))
        for step in np.arange(BETA / 2, min(length, PAD) + 1e-9, BETA / 2):
            x, y = (target + gap * (step / length)).tolist()
            if space.point_is_free(x, y):
                return x, y
    return space.nearest_free(float(target[0]), float(target[1]))


def _free_point(space: FreeSpace, point: np.ndarray) -> tuple[float, float] | None:
    """`point`, or the nearest free cell's centre when it lies within the clearance (a vehicle pressed against a wall)."""
    if space.point_is_free(float(point[0]), float(point[1])):
        return float(point[0]), float(point[1])
    return space.nearest_free(float(point[0]), float(point[1]))


@functools.cache
def warm_up() -> None:
    """Load the planner's compiled search now, not at the first stall in flight."""
    way_round(np.zeros(2), np.array([6.0, 0.0]), np.array([[2.0, -2.0, 3.0, 2.0]]), 0.5)
