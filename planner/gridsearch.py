"""Pieces shared by the grid searches (A* and jump point search): the open list and the arrays.

The open list is a binary min-heap on (f, h) with lazy deletion: ties in f go to the smaller h,
that is the larger g, which keeps the search close to the straight line. The search arrays live
in a reusable ``Workspace`` padded with a blocked border, so the kernels need no bounds checks.
"""

from __future__ import annotations

import math
import threading

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def heap_less(fa, ha, fb, hb):
    return fa < fb or (fa == fb and ha < hb)


@numba.njit(cache=True)
def heap_push(keys, tie, nodes, size, f, h, node):
    """Binary min-heap on (f, h), sifting a hole up instead of swapping."""
    i = size
    while i > 0:
        parent = (i - 1) >> 1
        if not heap_less(f, h, keys[parent], tie[parent]):
            break
        keys[i] = keys[parent]
        tie[i] = tie[parent]
        nodes[i] = nodes[parent]
        i = parent
    keys[i] = f
    tie[i] = h
    nodes[i] = node


@numba.njit(cache=True)
def heap_pop(keys, tie, nodes, size):
    top = nodes[0]
    last = size - 1
    f, h, node = keys[last], tie[last], nodes[last]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= last:
            break
        right = child + 1
        if right < last and heap_less(keys[right], tie[right], keys[child], tie[child]):
            child = right
        if not heap_less(keys[child], tie[child], f, h):
            break
        keys[i] = keys[child]
        tie[i] = tie[child]
        nodes[i] = nodes[child]
        i = child
    keys[i] = f
    tie[i] = h
    nodes[i] = node
    return top


@numba.njit(cache=True)
def heuristic(kind, r, c, gr, gc, eps):
    dr = abs(r - gr)
    dc = abs(c - gc)
    if kind == 0:
        lo = min(dr, dc)
        hi = max(dr, dc)
        return eps * (hi - lo + 1.4142135623730951 * lo)
    return eps * math.sqrt(dr * dr + dc * dc)


class Workspace:
    """Per-grid-size search arrays reused across calls (allocating 10^6 cells costs ~6 ms).

    A cell's g and parent are valid only when its stamp equals the current search's, so no
    array is cleared between searches. Not shared between threads.
    """

    def __init__(self) -> None:
        self.capacity = 0
        self.search = 0
        self.g = np.empty(0)
        self.parent = np.empty(0, dtype=np.int32)
        self.stamp = np.empty(0, dtype=np.int32)
        self.cells = np.empty(0, dtype=np.bool_)

    def prepare(self, blocked: np.ndarray) -> np.ndarray:
        """Copy `blocked` into a grid with a blocked border (so no bounds checks); return it.

        The arrays only grow: a smaller grid (a tuning window) reuses them, and stale stamps
        from earlier searches are all below the current one.
        """
        ny, nx = blocked.shape
        n = (ny + 2) * (nx + 2)
        if n > self.capacity or self.search >= 2**31 - 4:
            self.capacity, self.search = max(n, self.capacity), 0
            self.g = np.empty(self.capacity)
            self.parent = np.empty(self.capacity, dtype=np.int32)
            self.stamp = np.zeros(self.capacity, dtype=np.int32)
            self.cells = np.empty(self.capacity, dtype=np.bool_)
        padded = self.cells[:n].reshape(ny + 2, nx + 2)
        padded[0, :] = padded[-1, :] = True
        padded[:, 0] = padded[:, -1] = True
        padded[1:-1, 1:-1] = blocked
        self.search += 2  # stamp == search: open or seen; stamp == search + 1: closed
        return padded


_LOCAL = threading.local()


def thread_workspace() -> Workspace:
    """This thread's workspace: searches run in parallel threads (the kernels release the GIL)."""
    ws = getattr(_LOCAL, "workspace", None)
    if ws is None:
        ws = _LOCAL.workspace = Workspace()
    return ws


@numba.njit(cache=True)
def heap_reserve(keys, tie, nodes, size):
    """The heap arrays, doubled when full."""
    if size < keys.shape[0]:
        return keys, tie, nodes
    extra = keys.shape[0]
    return (
        np.concatenate((keys, np.empty(extra))),
        np.concatenate((tie, np.empty(extra))),
        np.concatenate((nodes, np.empty(extra, dtype=nodes.dtype))),
    )


@numba.njit(cache=True)
def trace_cells(parent, start, goal, width):
    """Cells goal..start (flat indices of the unpadded grid) through parent pointers.

    Consecutive entries of `parent` may be several cells apart along a straight or diagonal
    line (jump points); the cells between them are filled in.
    """
    count = 1
    node = goal
    while node != start:
        prev = parent[node]
        count += max(abs(node // width - prev // width), abs(node % width - prev % width))
        node = prev
    cells = np.empty(count, dtype=np.int64)
    inner = width - 2
    i = 0
    node = goal
    cells[0] = (node // width - 1) * inner + (node % width - 1)
    while node != start:
        prev = parent[node]
        dr = np.sign(prev // width - node // width)
        dc = np.sign(prev % width - node % width)
        r, c = node // width, node % width
        while r * width + c != prev:
            r += dr
            c += dc
            i += 1
            cells[i] = (r - 1) * inner + (c - 1)
        node = prev
    return cells


@numba.njit(cache=True)
def open_start(g, parent, stamp, seen, start, goal, width, eps, kind):
    """A fresh open list holding the start (g = 0, its own parent): (keys, tie, nodes, size, goal row, goal col)."""
    keys = np.empty(4096)
    tie = np.empty(4096)
    nodes = np.empty(4096, dtype=np.int32)
    gr, gc = goal // width, goal % width
    g[start] = 0.0
    parent[start] = start
    stamp[start] = seen
    h0 = heuristic(kind, start // width, start % width, gr, gc, eps)
    heap_push(keys, tie, nodes, 0, h0, h0, start)
    return keys, tie, nodes, 1, gr, gc


@numba.njit(cache=True)
def relax(g, parent, stamp, seen, keys, tie, nodes, size, node, nb, cand, kind, gr, gc, width, eps):
    """Algorithm 1 lines 11-17: if `cand` improves g of `nb`, record it and (re)open `nb`. Returns the heap."""
    if stamp[nb] == seen and cand >= g[nb]:
        return keys, tie, nodes, size
    g[nb] = cand
    parent[nb] = node
    stamp[nb] = seen
    h = heuristic(kind, nb // width, nb % width, gr, gc, eps)
    keys, tie, nodes = heap_reserve(keys, tie, nodes, size)
    heap_push(keys, tie, nodes, size, cand + h, h, nb)
    return keys, tie, nodes, size + 1
