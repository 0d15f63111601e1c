"""Weighted A* on the 8-connected beta-grid (paper III.A, Algorithm 1).

Vertices are the centroids of free cells; cells sharing an edge or a vertex are adjacent, an
edge costs its Euclidean length, and a diagonal move may not cut past a blocked corner (unless
``corner_cutting`` is asked for, which the benchmark uses to match scikit-image's move rule). A
start or goal that is not a centroid is joined to the centroid of its cell (Algorithm 1, line 4).
The open set is ordered by f = g + epsilon * h (line 8); epsilon = 1 gives optimal paths and
epsilon > 1 paths at most epsilon times longer. ``heuristic="euclidean"`` is the paper's
||p_k - p_m||; the default ``"octile"`` is the exact obstacle-free distance on this graph, also
admissible and consistent, and expands far fewer cells. Ties in f go to the larger g.

The search itself is one compiled numba kernel (no Python loop over cells). An optional
line-of-sight pass (``shortcut``) then drops waypoints while every segment stays in C_free.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from planner.geometry import polyline_length
from planner.gridsearch import Workspace, thread_workspace, heap_pop, heap_push, heap_reserve, heuristic, open_start, trace_cells
from planner.jps import jps_search
from planner.world import FreeSpace

HEURISTICS = {"octile": 0, "euclidean": 1}
SQRT2 = math.sqrt(2.0)


class UavLike(Protocol):
    id: int
    start: tuple[float, float]
    goal: tuple[float, float]
    radius: float


class NoPathError(Exception):
    """No feasible path for a UAV; the message says which and why."""

    def __init__(self, uav_id: int | str, reason: str) -> None:
        super().__init__(f"no feasible path for UAV {uav_id}: {reason}")
        self.uav_id = uav_id
        self.reason = reason


@dataclass(frozen=True)
class GridPath:
    """A planned path: waypoints in local metres (start first, goal last) and its length."""

    waypoints: np.ndarray
    length: float
    expanded: int = 0


@numba.njit(cache=True, nogil=True)
def _search(padded, g, parent, stamp, seen, start, goal, eps, kind, corner_cutting):
    """A* over the padded grid (flat indices). Returns (goal reached, expansions)."""
    width = padded.shape[1]
    flat = padded.ravel()
    closed = seen + 1
    keys, tie, nodes, size, gr, gc = open_start(g, parent, stamp, seen, start, goal, width, eps, kind)
    steps = np.array([-width - 1, -width, -width + 1, -1, 1, width - 1, width, width + 1])
    side_a = np.array([-width, 0, -width, 0, 0, width, 0, width])  # the two cells a diagonal passes
    side_b = np.array([-1, 0, 1, 0, 0, -1, 0, 1])
    expanded = 0
    while size > 0:
        node = heap_pop(keys, tie, nodes, size)
        size -= 1
        if stamp[node] == closed:
            continue
        stamp[node] = closed
        expanded += 1
        if node == goal:
            return True, expanded
        g_node = g[node]
        for k in range(8):
            nb = node + steps[k]
            if flat[nb] or stamp[nb] == closed:
                continue
            diagonal = k != 1 and k != 3 and k != 4 and k != 6
            if diagonal:
                if not corner_cutting and (flat[node + side_a[k]] or flat[node + side_b[k]]):
                    continue
                cand = g_node + 1.4142135623730951
            else:
                cand = g_node + 1.0
            if stamp[nb] != seen or cand < g[nb]:  # gridsearch.relax, written out: the call costs 40% in this loop
                g[nb] = cand
                parent[nb] = node
                stamp[nb] = seen
                h = heuristic(kind, nb // width, nb % width, gr, gc, eps)
                keys, tie, nodes = heap_reserve(keys, tie, nodes, size)
                heap_push(keys, tie, nodes, size, cand + h, h, nb)
                size += 1
    return False, expanded


def astar_kernel(
    blocked: np.ndarray,
    start: int,
    goal: int,
    eps: float,
    kind: int,
    corner_cutting: bool,
    search: str = "jps",
    workspace: Workspace | None = None,
) -> tuple[np.ndarray, int]:
    """Grid search in cell units on flat cell indices: plain A* or jump point search.

    Returns (cells goal..start, expansions); no cells if the goal is unreachable.
    """
    kernel = SEARCHES[search]
    ws = workspace or thread_workspace()
    padded = ws.prepare(blocked)
    nx = blocked.shape[1]
    width = nx + 2
    to_padded = lambda cell: (cell // nx + 1) * width + cell % nx + 1  # noqa: E731
    s, g = to_padded(start), to_padded(goal)
    found, expanded = kernel(padded, ws.g, ws.parent, ws.stamp, ws.search, s, g, eps, kind, corner_cutting)
    if not found:
        return np.empty(0, dtype=np.int64), int(expanded)
    return trace_cells(ws.parent, s, g, width), int(expanded)


SEARCHES = {"jps": jps_search, "astar": _search}


def _describe(point: tuple[float, float]) -> str:
    return f"({point[0]:g}, {point[1]:g})"


def astar(
    space: FreeSpace,
    start: tuple[float, float],
    goal: tuple[float, float],
    epsilon: float = 1.0,
    heuristic: str = "octile",
    corner_cutting: bool = False,
    uav_id: int | str = "?",
    search: str = "jps",
) -> GridPath:
    """Algorithm 1 for one UAV: start -> centroid ... centroid -> goal, in local metres."""
    grid = space.grid
    for label, point in (("start", start), ("goal", goal)):
        if not space.point_is_free(*point):
            raise NoPathError(
                uav_id,
                f"its {label} {_describe(point)} is inside an obstacle or a strong-wind region "
                f"(with the clearance of its {space.radius:g} m radius)",
            )
    s_row, s_col = grid.cell_of(*start)
    g_row, g_col = grid.cell_of(*goal)
    cells, expanded = astar_kernel(
        space.blocked, s_row * grid.nx + s_col, g_row * grid.nx + g_col, float(epsilon), HEURISTICS[heuristic], corner_cutting, search
    )
    if len(cells) == 0:
        raise NoPathError(uav_id, f"its goal {_describe(goal)} cannot be reached from its start {_describe(start)}")
    cells = cells[::-1]
    centroids = np.column_stack(
        [grid.x_min + (cells % grid.nx + 0.5) * grid.beta, grid.y_min + (cells // grid.nx + 0.5) * grid.beta]
    )
    waypoints = _dedupe(np.vstack([np.asarray(start, float), centroids, np.asarray(goal, float)]))
    return GridPath(waypoints, polyline_length(waypoints), int(expanded))


def _dedupe(points: np.ndarray) -> np.ndarray:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(points, axis=0)) > 1e-9, axis=1)
    return points[keep]


def shortcut(space: FreeSpace, path: GridPath) -> GridPath:
    """Line of sight: from each kept waypoint jump to one still visible whose successor is not."""
    waypoints = path.waypoints[space.line_of_sight(path.waypoints)]
    return GridPath(waypoints, polyline_length(waypoints), path.expanded)


@dataclass(frozen=True)
class UavPath:
    """One UAV's plan: the raw grid path and the path its mission flies (shortcut or raw)."""

    uav_id: int
    raw: GridPath
    path: GridPath
    seconds: float


def plan_all(
    free_space_for: Callable[[float], FreeSpace],
    uavs: Sequence[UavLike],
    epsilon: float = 1.0,
    heuristic: str = "octile",
    use_shortcut: bool = True,
    search: str = "jps",
) -> list[UavPath]:
    """Algorithm 1's loop over the N UAVs; `free_space_for(radius)` gives C_free for a radius."""
    plans = []
    for uav in uavs:
        began = time.perf_counter()
        space = free_space_for(uav.radius)
        raw = astar(space, uav.start, uav.goal, epsilon, heuristic, uav_id=uav.id, search=search)
        flown = shortcut(space, raw) if use_shortcut else raw
        plans.append(UavPath(uav.id, raw, flown, time.perf_counter() - began))
    return plans
