"""Online tuning of retrieved paths (paper III.B, Algorithm 2).

For each UAV, walk the retrieved path P* against the *current* scenario's C_free. A waypoint
that is free and reachable from the last kept waypoint along a free segment is kept (line 15).
Otherwise (line 6) find the next waypoint j that is free (lines 8-9), run A* from the last safe
waypoint to P*(j) (line 10) and splice the result in without its end points (lines 11-12),
continuing from j (line 13). Checking the segment as well as the waypoint matters because a
mission path has few waypoints, far apart. If the goal itself is not free, or A* finds no
connection, the UAV has no safe continuation: Algorithm 2's "no feasible path" (line 20),
raised as ``NoPathError`` naming the UAV.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.astar import GridPath, NoPathError, astar, shortcut
from planner.world import FreeSpace


@dataclass(frozen=True)
class TunedPath:
    path: GridPath
    repaired: int  # segments replaced by A*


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
            raise NoPathError(uav_id, f"its {label} {tuple(point)} is not in the current free space")
    kept = [points[0]]
    repaired = 0
    k = 1
    n = len(points)
    while k < n:
        here = tuple(kept[-1])
        if space.point_is_free(*points[k]) and space.segment_is_free(here, tuple(points[k])):
            kept.append(points[k])
            k += 1
            continue
        j = k
        while j < n and not space.point_is_free(*points[j]):
            j += 1
        bridge = astar(space, here, tuple(points[j]), epsilon, heuristic, uav_id=uav_id, search=search)
        if use_shortcut:
            bridge = shortcut(space, bridge)
        kept.extend(bridge.waypoints[1:])
        repaired += 1
        k = j + 1
    waypoints = np.asarray(kept)
    return TunedPath(GridPath(waypoints, GridPath.polyline_length(waypoints)), repaired)
