"""Plane geometry shared by the planner, the vehicles and the station: one home for each measure.

Rectangles are rows (x_min, y_min, x_max, y_max); polylines are (N, 2) arrays of points.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def polyline_length(points: np.ndarray) -> float:
    """Sum of the segment lengths of a polyline (0 for fewer than two points)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


def nearest_on_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For segments a[k] -> b[k] (K, 2) and points (..., 2): the point of each segment nearest to each
    point, (..., K, 2), and its distance, (..., K)."""
    points = np.asarray(points, dtype=float)[..., None, :]
    ab = b - a
    t = np.clip(((points - a) * ab).sum(axis=-1) / np.maximum((ab * ab).sum(axis=-1), 1e-12), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    gap = points - nearest
    return nearest, np.hypot(gap[..., 0], gap[..., 1])


def distance_to_polyline(point: np.ndarray, polyline: np.ndarray) -> float:
    """Distance from a point to the nearest segment of a polyline (to its point, when it has one)."""
    polyline = np.ascontiguousarray(polyline, dtype=float).reshape(-1, 2)
    return float(_polyline_distance(float(point[0]), float(point[1]), polyline))


@numba.njit(cache=True)
def _polyline_distance(x, y, polyline):
    """``nearest_on_segments``' measure for one point, segment by segment (a point per call: the station's
    cross-track check of every state heard, where numpy's per-call cost was most of the work)."""
    if polyline.shape[0] == 1:
        return np.hypot(x - polyline[0, 0], y - polyline[0, 1])
    best = np.inf
    for k in range(polyline.shape[0] - 1):
        ax, ay = polyline[k, 0], polyline[k, 1]
        abx, aby = polyline[k + 1, 0] - ax, polyline[k + 1, 1] - ay
        t = min(max(((x - ax) * abx + (y - ay) * aby) / max(abx * abx + aby * aby, 1e-12), 0.0), 1.0)
        best = min(best, np.hypot(x - (ax + t * abx), y - (ay + t * aby)))
    return best


def distance_to_rectangles(x: float, y: float, rects: np.ndarray) -> float:
    """From (x, y) to the nearest rectangle (M, 4), 0 inside one, inf with none: ``rectangle_distance``'s
    minimum for one point."""
    return float(_rectangles_distance(float(x), float(y), np.ascontiguousarray(rects, dtype=float).reshape(-1, 4)))


@numba.njit(cache=True)
def _rectangles_distance(x, y, rects):
    best = np.inf
    for k in range(rects.shape[0]):
        dx = max(max(rects[k, 0] - x, 0.0), x - rects[k, 2])
        dy = max(max(rects[k, 1] - y, 0.0), y - rects[k, 3])
        best = min(best, np.hypot(dx, dy))
    return best


def nearest_on_rectangles(points: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """The point of each rectangle (M, 4) nearest to each point (..., 2) (the point itself when inside): (..., M, 2).
    Rectangles may also come per point, (..., M, 4), broadcast against the points' leading axes."""
    points = np.asarray(points, dtype=float)
    return np.stack([np.clip(points[..., 0, None], rects[..., 0], rects[..., 2]),
                     np.clip(points[..., 1, None], rects[..., 1], rects[..., 3])], axis=-1)


def boundary_points(point: np.ndarray, rects: np.ndarray, reach: float) -> np.ndarray:
    """The closest point of each rectangle (M, 4) within `reach` of `point`, outside it (K, 2): how a
    vehicle sees static rectangles (paper III.C's zero-velocity objects)."""
    if not len(rects):
        return np.zeros((0, 2))
    nearest = nearest_on_rectangles(point, rects)
    gap = np.hypot(nearest[:, 0] - point[0], nearest[:, 1] - point[1])
    return nearest[(gap > 0) & (gap <= reach)]


def along_boundary(nearest: np.ndarray, rects: np.ndarray, along: np.ndarray | float) -> np.ndarray:
    """The two points `along` metres either way round each rectangle's boundary from its point `nearest`
    (on that boundary, as ``nearest_on_rectangles`` gives it from outside): (..., 2, 2), the anticlockwise one
    first. `nearest` (..., 2) and `rects` (..., 4) broadcast together, and `along` against their leading axes."""
    nearest, rects = np.asarray(nearest, dtype=float), np.asarray(rects, dtype=float)
    lead = np.broadcast_shapes(nearest.shape[:-1], rects.shape[:-1], np.shape(along))
    flat = lambda a, width: np.ascontiguousarray(np.broadcast_to(a, lead + (width,)).reshape(-1, width))  # noqa: E731
    walked = _along_boundary(flat(nearest, 2), flat(rects, 4), flat(np.asarray(along, dtype=float)[..., None], 1)[:, 0])
    return walked.reshape(lead + (2, 2))


@numba.njit(cache=True)
def _along_boundary(nearest, rects, along):
    """``along_boundary`` over rows, compiled."""
    out = np.empty((nearest.shape[0], 2, 2))
    for m in range(nearest.shape[0]):
        out[m, 0, 0], out[m, 0, 1] = _walked(rects[m], nearest[m, 0], nearest[m, 1], along[m])
        out[m, 1, 0], out[m, 1, 1] = _walked(rects[m], nearest[m, 0], nearest[m, 1], -along[m])
    return out


@numba.njit(cache=True)
def _walked(rect, qx, qy, along):
    """The point `along` metres anticlockwise (clockwise where negative) round `rect`'s boundary from (qx, qy) on
    it: the boundary taken as one line from (x_min, y_min) anticlockwise, bottom, right, top, left."""
    x0, y0, x1, y1 = rect[0], rect[1], rect[2], rect[3]
    w, h = x1 - x0, y1 - y0
    if qy <= y0:
        t = qx - x0
    elif qx >= x1:
        t = w + qy - y0
    elif qy >= y1:
        t = w + h + x1 - qx
    else:
        t = 2 * w + h + y1 - qy
    u = (t + along) % (2 * (w + h))
    if u < w:
        return x0 + u, y0
    if u < w + h:
        return x1, y0 + u - w
    if u < 2 * w + h:
        return x1 - (u - w - h), y1
    return x0, y1 - (u - 2 * w - h)


def wall_points(point: np.ndarray, rects: np.ndarray, along: float, reach: float) -> np.ndarray:
    """Beyond the closest point of each rectangle (M, 4) that ``boundary_points`` gives, the points `along` metres
    either way round its boundary from it, those within `reach` of `point` (K, 2): what shows a vehicle which way a
    block's side runs, where its closest point alone looks the same beside a wall as beside a post."""
    if not len(rects):
        return np.zeros((0, 2))
    return _wall_points(float(point[0]), float(point[1]), np.ascontiguousarray(rects, dtype=float).reshape(-1, 4), float(along), float(reach))


@numba.njit(cache=True)
def _wall_points(x, y, rects, along, reach):
    """``wall_points``, compiled (a vehicle shown the blocks' sides looks at them every decision): each rectangle's
    closest point as ``nearest_on_rectangles`` and ``boundary_points`` take it, then ``_walked`` both ways."""
    out = np.empty((2 * rects.shape[0], 2))
    count = 0
    for m in range(rects.shape[0]):
        qx, qy = min(max(x, rects[m, 0]), rects[m, 2]), min(max(y, rects[m, 1]), rects[m, 3])
        gap = np.hypot(qx - x, qy - y)
        if not (gap > 0 and gap <= reach):
            continue
        for way in (along, -along):
            px, py = _walked(rects[m], qx, qy, way)
            if np.hypot(px - x, py - y) <= reach:
                out[count, 0], out[count, 1] = px, py
                count += 1
    return out[:count]


def rectangle_distance(points: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Distance from each point (..., 2) to each rectangle (M, 4), 0 inside: shape (..., M)."""
    points = np.asarray(points, dtype=float)
    dx = np.maximum(np.maximum(rects[:, 0] - points[..., 0, None], 0.0), points[..., 0, None] - rects[:, 2])
    dy = np.maximum(np.maximum(rects[:, 1] - points[..., 1, None], 0.0), points[..., 1, None] - rects[:, 3])
    return np.hypot(dx, dy)


@numba.njit(cache=True)
def near_rectangle(rects, margin, x, y):
    """Whether (x, y) is closer than `margin` to any rectangle row: ``rectangle_distance`` < margin, compiled
    for the free-space kernels."""
    for k in range(rects.shape[0]):
        dx = max(rects[k, 0] - x, 0.0, x - rects[k, 2])
        dy = max(rects[k, 1] - y, 0.0, y - rects[k, 3])
        if dx * dx + dy * dy < margin * margin:
            return True
    return False


class RectangleGrid:
    """Rectangles (M, 4) bucketed on a uniform grid of `cell` metres (a spatial hash), so that the few
    near a point are found without looking at all of them: a city has hundreds of buildings, and a
    vehicle senses a few metres round itself, 20 times a second."""

    FEW = 16  # up to this many, every one is looked at (quicker than the buckets)

    def __init__(self, rects: np.ndarray, cell: float = 32.0) -> None:
        self.rects = np.asarray(rects, dtype=float).reshape(-1, 4)
        self.cell = cell
        self._buckets: dict[tuple[int, int], np.ndarray] = {}
        self._answers: dict[tuple[int, int, int, int], np.ndarray] = {}  # cells spanned -> their rectangles
        if len(self.rects) <= self.FEW:
            return
        self._x0, self._y0 = float(self.rects[:, 0].min()), float(self.rects[:, 1].min())
        lo = np.floor((self.rects[:, :2] - (self._x0, self._y0)) / cell).astype(int)
        hi = np.floor((self.rects[:, 2:] - (self._x0, self._y0)) / cell).astype(int)
        buckets: dict[tuple[int, int], list[int]] = {}
        for k, ((i0, j0), (i1, j1)) in enumerate(zip(lo, hi)):
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    buckets.setdefault((i, j), []).append(k)
        self._buckets = {key: np.array(ks) for key, ks in buckets.items()}  # ascending: the rectangles keep their order

    def near(self, point, reach: float) -> np.ndarray:
        """The rectangles that may lie within `reach` of `point` (every one that does, in their order, and a few more)."""
        if not self._buckets:
            return self.rects
        c = self.cell
        i0, i1 = math.floor((point[0] - reach - self._x0) / c), math.floor((point[0] + reach - self._x0) / c)
        j0, j1 = math.floor((point[1] - reach - self._y0) / c), math.floor((point[1] + reach - self._y0) / c)
        key = (i0, i1, j0, j1)
        near = self._answers.get(key)
        if near is None:
            found = [b for i in range(i0, i1 + 1) for j in range(j0, j1 + 1) if (b := self._buckets.get((i, j))) is not None]
            if len(self._answers) > 65536:  # a vehicle asks about the same few cells step after step: kept, within bounds
                self._answers.clear()
            near = self._answers[key] = self.rects[np.unique(np.concatenate(found))] if found else self.rects[:0]
        return near
