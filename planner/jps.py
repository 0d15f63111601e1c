"""Jump point search: Algorithm 1's A* with symmetric-path pruning.

On a uniform-cost 8-connected grid, many optimal paths differ only in the order of their
moves. Jump point search (Harabor and Grastien, AAAI 2011; the no-corner-cutting rules of their
ICAPS 2014 follow-up) expands only the cells where an optimal path must turn ("jump points"),
scanning straight and diagonal runs in between without touching the open list. It finds a path
of the same optimal cost as plain A* on the same graph, with f = g + epsilon * h as in
Algorithm 1, and is the default search (``search = "jps"``); ``search = "astar"`` runs the plain
expansion of every cell.

Both move rules are supported: diagonals that may not cut past a blocked corner (the default,
``corner_cutting=False``) and diagonals between any two free cells (``corner_cutting=True``,
scikit-image's rule). Flat indices are into the padded grid of ``gridsearch.Workspace``.
"""

from __future__ import annotations

import numba
import numpy as np

from planner.gridsearch import heap_pop, open_start, relax

SQRT2 = 1.4142135623730951


@numba.njit(cache=True)
def _jump_straight(flat, node, step, side, goal, cut):
    """Run from `node` along `step` (side = the perpendicular offset); the jump point or -1."""
    while True:
        node += step
        if flat[node]:
            return -1
        if node == goal:
            return node
        if cut:
            if (not flat[node + step + side] and flat[node + side]) or (not flat[node + step - side] and flat[node - side]):
                return node
        elif (not flat[node + side] and flat[node - step + side]) or (not flat[node - side] and flat[node - step - side]):
            return node


@numba.njit(cache=True)
def _jump_diagonal(flat, node, hx, vy, goal, cut, width):
    """Run diagonally (hx = +-1, vy = +-width); stop where a straight run finds a jump point."""
    while True:
        if not cut and (flat[node + hx] or flat[node + vy]):
            return -1
        node += hx + vy
        if flat[node]:
            return -1
        if node == goal:
            return node
        if cut and ((not flat[node - hx + vy] and flat[node - hx]) or (not flat[node + hx - vy] and flat[node - vy])):
            return node
        if _jump_straight(flat, node, hx, width, goal, cut) >= 0 or _jump_straight(flat, node, vy, 1, goal, cut) >= 0:
            return node


@numba.njit(cache=True)
def _sign(v):
    return (v > 0) - (v < 0)


@numba.njit(cache=True)
def _directions(flat, node, parent, width, cut, out):
    """Pruned successor directions of `node` reached from `parent`, as (dx, dy) pairs in `out`."""
    count = 0
    if parent == node:
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                if dx != 0 and dy != 0 and not cut and (flat[node + dx] or flat[node + dy * width]):
                    continue
                out[count, 0], out[count, 1] = dx, dy
                count += 1
        return count
    dx = _sign(node % width - parent % width)
    dy = _sign(node // width - parent // width)
    hx, vy = dx, dy * width
    if dx != 0 and dy != 0:
        free_x, free_y = not flat[node + hx], not flat[node + vy]
        if free_y:
            out[count, 0], out[count, 1] = 0, dy
            count += 1
        if free_x:
            out[count, 0], out[count, 1] = dx, 0
            count += 1
        if (cut or (free_x and free_y)) and not flat[node + hx + vy]:
            out[count, 0], out[count, 1] = dx, dy
            count += 1
        if cut:
            if flat[node - hx]:
                out[count, 0], out[count, 1] = -dx, dy
                count += 1
            if flat[node - vy]:
                out[count, 0], out[count, 1] = dx, -dy
                count += 1
        return count
    # straight move: (dx, dy) has one zero; `side` is the perpendicular unit
    step = hx + vy
    sx, sy = (0, 1) if dy == 0 else (1, 0)
    side = sx + sy * width
    ahead = not flat[node + step]
    if ahead:
        out[count, 0], out[count, 1] = dx, dy
        count += 1
    for sgn in (1, -1):
        beside = not flat[node + sgn * side]
        if cut:
            if not beside:
                out[count, 0], out[count, 1] = dx + sgn * sx, dy + sgn * sy
                count += 1
        elif beside:
            out[count, 0], out[count, 1] = sgn * sx, sgn * sy
            count += 1
            if ahead:
                out[count, 0], out[count, 1] = dx + sgn * sx, dy + sgn * sy
                count += 1
    return count


@numba.njit(cache=True, nogil=True)
def jps_search(padded, g, parent, stamp, seen, start, goal, eps, kind, cut):
    """Jump point search over the padded grid. Returns (goal reached, jump points expanded)."""
    width = padded.shape[1]
    flat = padded.ravel()
    closed = seen + 1
    keys, tie, nodes, size, gr, gc = open_start(g, parent, stamp, seen, start, goal, width, eps, kind)
    dirs = np.empty((8, 2), dtype=np.int64)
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
        count = _directions(flat, node, parent[node], width, cut, dirs)
        for k in range(count):
            dx, dy = dirs[k, 0], dirs[k, 1]
            if dx != 0 and dy != 0:
                jump = _jump_diagonal(flat, node, dx, dy * width, goal, cut, width)
            elif dx != 0:
                jump = _jump_straight(flat, node, dx, width, goal, cut)
            else:
                jump = _jump_straight(flat, node, dy * width, 1, goal, cut)
            if jump < 0 or stamp[jump] == closed:
                continue
            run = max(abs(jump // width - node // width), abs(jump % width - node % width))
            cand = g[node] + run * (SQRT2 if dx != 0 and dy != 0 else 1.0)
            keys, tie, nodes, size = relax(g, parent, stamp, seen, keys, tie, nodes, size, node, jump, cand, kind, gr, gc, width, eps)
    return False, expanded
