"""Online tuning of retrieved paths (paper III.B, Algorithm 2).

For each UAV, walk the retrieved path P* against the *current* scenario's C_free. A waypoint
that is free and reachable from the last kept waypoint along a free segment is kept (line 15).
Otherwise the path is read as Algorithm 2 reads it, point by point: sampled at beta / 2, its
first stretch outside C_free runs from the last free point P*(k-1) (line 6) to the next free
point P*(j) (lines 8-9); A* joins the two (line 10) and the bridge is spliced in without its
end points (lines 11-12), and the walk goes on from P*(j) (line 13). A mission path has few
waypoints, far apart, so reading it point by point is what keeps a repair local: the bridge
only goes round the new obstacle. It is searched in a window around the stretch first and on
the whole grid if the window has no way round.

If the goal is not free, or A* finds no bridge, the UAV has no safe continuation: Algorithm
2's "no feasible path" (line 20), raised as ``NoPathError`` naming the UAV. A repaired path is
shortcut again (line of sight); an unrepaired one is returned exactly as retrieved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.geometry import polyline_length
from planner.astar import GridPath, NoPathError, astar, shortcut
from planner.world import FreeSpace


@dataclass(frozen=True)
class TunedPath:
    path: GridPath
    repaired: int  # stretches bridged by A*


def _window_pad(space: FreeSpace) -> float:
    """Room around a stretch for its bridge: the largest obstacle rectangle and its margin."""
    if len(space.rects):
        extent = float(np.max(np.maximum(space.rects[:, 2] - space.rects[:, 0], space.rects[:, 3] - space.rects[:, 1])))
    else:
        extent = 0.0
    return max(0.6 * extent + 2 * space.margin, 20 * space.grid.beta)


def _bridge(space: FreeSpace, a: tuple[float, float], b: tuple[float, float], uav_id, epsilon, heuristic, search) -> GridPath:
    """A* from a to b in a window around them, widened threefold and then to the whole grid
    while it has no way round; shortcut in the space it was searched in (whose raster then
    exists and checks fastest)."""
    pad = _window_pad(space)
    candidates = []
    for grow in (1.0, 3.0):
        p = pad * grow
        local = space.window(min(a[0], b[0]) - p, max(a[0], b[0]) + p, min(a[1], b[1]) - p, max(a[1], b[1]) + p)
        if (local.grid.nx, local.grid.ny) == (space.grid.nx, space.grid.ny):
            break
        candidates.append(local)
    candidates.append(space)
    for candidate in candidates:
        try:
            return shortcut(candidate, astar(candidate, a, b, epsilon, heuristic, uav_id=uav_id, search=search))
        except NoPathError:
            if candidate is space:
                raise
    raise AssertionError("unreachable: the last candidate is the whole grid")


def tune_path(
    space: FreeSpace,
    retrieved: np.ndarray,
    start: tuple[float, float],
    goal: tuple[float, float],
    uav_id: int | str = "?",
    epsilon: float = 1.0,
    heuristic: str = "octile",
    use_shortcut: bool = True,
    search: str = "jps",
) -> TunedPath:
    """Algorithm 2 for one UAV. The retrieved path's ends are replaced by this mission's start and goal."""
    points = np.array(retrieved, dtype=float)
    points[0], points[-1] = start, goal
    for label, point in (("start", start), ("goal", goal)):
        if not space.point_is_free(*point):
            raise NoPathError(uav_id, f"its {label} ({point[0]:g}, {point[1]:g}) is not in the current free space")
    k = space.first_unsafe(points)  # the loop below from the first waypoint it would not keep
    if k == len(points):
        return TunedPath(GridPath(points, polyline_length(points)), 0)
    kept = list(points[:k])
    repaired = 0
    while k < len(points):
        here = tuple(kept[-1])
        if space.point_is_free(*points[k]) and space.segment_is_free(here, tuple(points[k])):
            kept.append(points[k])
            k += 1
            continue
        run = space.first_blocked_run(np.vstack([here, points[k:]]))
        if run is None:
            raise NoPathError(uav_id, "its retrieved path does not come back into the current free space")
        _, last_free, seg_out, next_free = run
        bridge = _bridge(space, last_free, next_free, uav_id, epsilon, heuristic, search)
        kept.extend([np.asarray(last_free), *bridge.waypoints[1:]])
        repaired += 1
        k = k + seg_out - 1  # the walk goes on from next_free towards the end of its segment
    waypoints = _dedupe(np.asarray(kept))
    path = GridPath(waypoints, polyline_length(waypoints))
    if repaired and use_shortcut:
        path = shortcut(space, path)
    return TunedPath(path, repaired)


def _dedupe(points: np.ndarray) -> np.ndarray:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(points, axis=0)) > 1e-9, axis=1)
    return points[keep]
