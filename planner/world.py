"""Free space C_free on a beta-grid (paper II.C and Algorithm 1, line 2).

C_free = {p | p in W_l, p not in C_obs, w_l <= zeta}. The world is cut into beta x beta cells
whose centroids are the A* vertices. A cell is *free* for a UAV of radius r when its centroid
is at least ``r + beta / sqrt(2)`` from every static obstacle and every region whose wind
exceeds zeta. Every point of a cell lies within beta / sqrt(2) of its centroid, so any point of
a free cell, and any path that only crosses free cells, keeps the clearance r: this is the
"inflated by the UAV radius" rule, made exact instead of approximate.

Obstacles: axis-aligned rectangles, circles and polygons (exact point distances) and occupancy
rasters (.npy or .png; row 0 is the northern edge, as in an image), which are first reduced to
the cells they touch and then dilated by the clearance.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from scipy import ndimage

from planner.geometry import RectangleGrid, distance_to_rectangles, near_rectangle, nearest_on_segments, rectangle_distance
from planner.wind import RegionGrid


@dataclass(frozen=True)
class Rectangle:
    x_min: float
    y_min: float
    x_max: float
    y_max: float

    def contains(self, x: float, y: float) -> bool:
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max

    def distance(self, x: float, y: float) -> float:
        """From (x, y) to the rectangle, 0 inside."""
        return float(rectangle_distance(np.array([x, y]), np.array([[self.x_min, self.y_min, self.x_max, self.y_max]]))[0])


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    radius: float

    def contains(self, x: float, y: float) -> bool:
        return math.hypot(x - self.x, y - self.y) <= self.radius

    def distance(self, x: float, y: float) -> float:
        return max(math.hypot(x - self.x, y - self.y) - self.radius, 0.0)


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[tuple[float, float], ...]

    @functools.cached_property
    def _path(self):
        from matplotlib.path import Path as MplPath

        return MplPath(np.asarray(self.vertices, dtype=float))

    def contains(self, x: float, y: float) -> bool:
        return bool(self._path.contains_point((x, y)))

    def distance(self, x: float, y: float) -> float:
        if self.contains(x, y):
            return 0.0
        vertices = np.asarray(self.vertices, dtype=float)
        return float(nearest_on_segments(np.array([x, y]), vertices, np.roll(vertices, -1, axis=0))[1].min())


@dataclass(frozen=True, eq=False)
class Raster:
    """Occupancy raster stretched over `bounds` (x_min, x_max, y_min, y_max); True = occupied."""

    occupied: np.ndarray
    bounds: tuple[float, float, float, float]
    source: str = ""

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) lies on an occupied pixel (row 0 is the northern edge)."""
        x0, x1, y0, y1 = self.bounds
        h, w = self.occupied.shape
        col, row = math.floor((x - x0) / (x1 - x0) * w), h - 1 - math.floor((y - y0) / (y1 - y0) * h)
        return 0 <= col < w and 0 <= row < h and bool(self.occupied[row, col])

    @functools.cached_property
    def _free_distance(self) -> np.ndarray:
        """Per pixel, metres from its centre to the nearest occupied pixel's centre (0 on occupied ones)."""
        x0, x1, y0, y1 = self.bounds
        h, w = self.occupied.shape
        if not self.occupied.any():
            return np.full((h, w), np.inf)
        return ndimage.distance_transform_edt(~self.occupied, sampling=((y1 - y0) / h, (x1 - x0) / w))

    def distance(self, x: float, y: float) -> float:
        """From (x, y) to the occupied pixels, to within half a pixel (0 on one)."""
        x0, x1, y0, y1 = self.bounds
        h, w = self.occupied.shape
        cx, cy = np.clip(x, x0, x1), np.clip(y, y0, y1)
        col = min(max(math.floor((cx - x0) / (x1 - x0) * w), 0), w - 1)
        row = min(max(h - 1 - math.floor((cy - y0) / (y1 - y0) * h), 0), h - 1)
        half = 0.5 * min((x1 - x0) / w, (y1 - y0) / h)
        inside = float(self._free_distance[row, col])
        return math.hypot(x - cx, y - cy) + (max(inside - half, 0.0) if inside > 0 else 0.0)


Obstacle = Rectangle | Circle | Polygon | Raster


def load_raster(path: Path, threshold: float = 0.5) -> np.ndarray:
    """Read an occupancy raster: .npy values > threshold, or .png pixels darker than threshold."""
    if path.suffix.lower() == ".npy":
        return np.asarray(np.load(path, allow_pickle=False), dtype=float) > threshold
    import matplotlib.image

    image = np.asarray(matplotlib.image.imread(path), dtype=float)
    if image.ndim == 3:
        image = image[..., :3].mean(axis=2)
    if image.max() > 1.0:
        image = image / 255.0
    return image < threshold


@dataclass(frozen=True)
class Grid:
    """The beta-grid over the world's bounds; cell (row, col), row 0 at y_min."""

    x_min: float
    y_min: float
    beta: float
    nx: int
    ny: int

    @classmethod
    def over(cls, bounds: tuple[float, float, float, float], beta: float) -> "Grid":
        x_min, x_max, y_min, y_max = bounds
        nx = max(1, int(math.ceil((x_max - x_min) / beta - 1e-9)))
        ny = max(1, int(math.ceil((y_max - y_min) / beta - 1e-9)))
        return cls(x_min, y_min, beta, nx, ny)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        col = min(max(int((x - self.x_min) // self.beta), 0), self.nx - 1)
        row = min(max(int((y - self.y_min) // self.beta), 0), self.ny - 1)
        return row, col

    def centroid_axes(self) -> tuple[np.ndarray, np.ndarray]:
        xs = self.x_min + (np.arange(self.nx) + 0.5) * self.beta
        ys = self.y_min + (np.arange(self.ny) + 0.5) * self.beta
        return xs, ys

    def index_window(self, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> tuple[slice, slice]:
        """Row and column slices of the cells whose centroids may lie in the box."""
        c0 = max(int(math.floor((x_lo - self.x_min) / self.beta - 0.5)), 0)
        c1 = min(int(math.ceil((x_hi - self.x_min) / self.beta + 0.5)), self.nx)
        r0 = max(int(math.floor((y_lo - self.y_min) / self.beta - 0.5)), 0)
        r1 = min(int(math.ceil((y_hi - self.y_min) / self.beta + 0.5)), self.ny)
        return slice(r0, max(r0, r1)), slice(c0, max(c0, c1))


def clearance_margin(radius: float, beta: float) -> float:
    """Distance a free centroid keeps from C_obs so every point of its cell keeps `radius`."""
    return radius + beta / math.sqrt(2.0)


def _mark_rectangle(mask: np.ndarray, grid: Grid, rect: Rectangle, margin: float) -> None:
    corners = np.array([[rect.x_min, rect.y_min, rect.x_max, rect.y_max]])
    mask[:] = _rasterize(mask, corners, margin, grid.x_min, grid.y_min, grid.beta)


def _mark_circle(mask: np.ndarray, grid: Grid, circle: Circle, margin: float) -> None:
    reach = circle.radius + margin
    rows, cols = grid.index_window(circle.x - reach, circle.x + reach, circle.y - reach, circle.y + reach)
    xs, ys = grid.centroid_axes()
    distance = np.hypot(ys[rows][:, None] - circle.y, xs[cols][None, :] - circle.x) - circle.radius
    mask[rows, cols] |= distance < margin


def _mark_polygon(mask: np.ndarray, grid: Grid, polygon: Polygon, margin: float) -> None:
    from matplotlib.path import Path as MplPath

    vertices = np.asarray(polygon.vertices, dtype=float)
    lo, hi = vertices.min(axis=0) - margin, vertices.max(axis=0) + margin
    rows, cols = grid.index_window(lo[0], hi[0], lo[1], hi[1])
    xs, ys = grid.centroid_axes()
    px, py = np.meshgrid(xs[cols], ys[rows])
    points = np.column_stack([px.ravel(), py.ravel()])
    inside = MplPath(vertices).contains_points(points)
    nearest = nearest_on_segments(points, vertices, np.roll(vertices, -1, axis=0))[1].min(axis=-1)
    blocked = inside | (nearest < margin)
    mask[rows, cols] |= blocked.reshape(px.shape)


def _raster_touched_cells(grid: Grid, raster: Raster) -> np.ndarray:
    """Cells whose square shares a corner or centre with an occupied pixel, either way round."""
    x0, x1, y0, y1 = raster.bounds
    h, w = raster.occupied.shape
    px, py = (x1 - x0) / w, (y1 - y0) / h
    touched = np.zeros((grid.ny, grid.nx), dtype=bool)
    xs, ys = grid.centroid_axes()
    half = grid.beta / 2.0
    for ox in (-half, 0.0, half):
        for oy in (-half, 0.0, half):
            col = np.floor((xs + ox - x0) / px).astype(np.int64)
            row = h - 1 - np.floor((ys + oy - y0) / py).astype(np.int64)
            ok_c, ok_r = (col >= 0) & (col < w), (row >= 0) & (row < h)
            hit = raster.occupied[np.clip(row, 0, h - 1)][:, np.clip(col, 0, w - 1)]
            touched |= hit & ok_r[:, None] & ok_c[None, :]
    occ_rows, occ_cols = np.nonzero(raster.occupied)
    for fx in (0.0, 0.5, 1.0):
        for fy in (0.0, 0.5, 1.0):
            x = x0 + (occ_cols + fx) * px
            y = y0 + (h - 1 - occ_rows + fy) * py
            col = np.floor((x - grid.x_min) / grid.beta).astype(np.int64)
            row = np.floor((y - grid.y_min) / grid.beta).astype(np.int64)
            ok = (col >= 0) & (col < grid.nx) & (row >= 0) & (row < grid.ny)
            touched[row[ok], col[ok]] = True
    return touched


def _dilation_kernel(margin: float, beta: float) -> np.ndarray:
    """Offsets whose centroid lies within `margin` of the square of the centre cell."""
    reach = int(math.ceil(margin / beta + 0.5))
    offsets = np.arange(-reach, reach + 1)
    gap = np.maximum(np.abs(offsets) - 0.5, 0.0) * beta
    return np.hypot(gap[:, None], gap[None, :]) < margin


def _mark_raster(mask: np.ndarray, grid: Grid, raster: Raster, margin: float) -> None:
    touched = _raster_touched_cells(grid, raster)
    mask |= ndimage.binary_dilation(touched, structure=_dilation_kernel(margin, grid.beta))


def mark_obstacle(mask: np.ndarray, grid: Grid, obstacle: Obstacle, margin: float) -> None:
    """Set the cells of `mask` whose centroid is closer than `margin` to the obstacle."""
    if isinstance(obstacle, Rectangle):
        _mark_rectangle(mask, grid, obstacle, margin)
    elif isinstance(obstacle, Circle):
        _mark_circle(mask, grid, obstacle, margin)
    elif isinstance(obstacle, Polygon):
        _mark_polygon(mask, grid, obstacle, margin)
    else:
        _mark_raster(mask, grid, obstacle, margin)


def region_rectangles(regions: RegionGrid) -> list[Rectangle]:
    """Region l as a rectangle, in region order."""
    out = []
    for row in range(regions.rows):
        for col in range(regions.cols):
            x0 = regions.x_min + col * regions.width
            y0 = regions.y_min + row * regions.height
            out.append(Rectangle(x0, y0, x0 + regions.width, y0 + regions.height))
    return out


@numba.njit(cache=True)
def _cell_blocked(static, rects, margin, x0, y0, beta, row, col):
    if static[row, col]:
        return True
    return rects.shape[0] > 0 and near_rectangle(rects, margin, x0 + (col + 0.5) * beta, y0 + (row + 0.5) * beta)


@numba.njit(cache=True)
def _rasterize(static, rects, margin, x0, y0, beta):
    out = static.copy()
    ny, nx = static.shape
    for k in range(rects.shape[0]):
        c0 = max(int(math.floor((rects[k, 0] - margin - x0) / beta - 0.5)), 0)
        c1 = min(int(math.ceil((rects[k, 2] + margin - x0) / beta + 0.5)), nx)
        r0 = max(int(math.floor((rects[k, 1] - margin - y0) / beta - 0.5)), 0)
        r1 = min(int(math.ceil((rects[k, 3] + margin - y0) / beta + 0.5)), ny)
        one = rects[k : k + 1]
        for row in range(r0, r1):
            for col in range(c0, c1):
                if not out[row, col] and near_rectangle(one, margin, x0 + (col + 0.5) * beta, y0 + (row + 0.5) * beta):
                    out[row, col] = True
    return out


@numba.njit(cache=True)
def _segment_clear(static, rects, margin, x0, y0, beta, ax, ay, bx, by):
    """Amanatides-Woo traversal of the cells a-b crosses; at an exact grid vertex both side cells count."""
    ny, nx = static.shape
    ax, ay, bx, by = (ax - x0) / beta, (ay - y0) / beta, (bx - x0) / beta, (by - y0) / beta
    col = min(max(int(math.floor(ax)), 0), nx - 1)
    row = min(max(int(math.floor(ay)), 0), ny - 1)
    end_col = min(max(int(math.floor(bx)), 0), nx - 1)
    end_row = min(max(int(math.floor(by)), 0), ny - 1)
    if _cell_blocked(static, rects, margin, x0, y0, beta, row, col):
        return False
    dx, dy = bx - ax, by - ay
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    inf = 1e300
    t_dx = abs(1.0 / dx) if dx != 0 else inf
    t_dy = abs(1.0 / dy) if dy != 0 else inf
    if dx > 0:
        t_x = (col + 1 - ax) * t_dx
    elif dx < 0:
        t_x = (ax - col) * t_dx
    else:
        t_x = inf
    if dy > 0:
        t_y = (row + 1 - ay) * t_dy
    elif dy < 0:
        t_y = (ay - row) * t_dy
    else:
        t_y = inf
    guard = 4 * (nx + ny) + 8
    while (row != end_row or col != end_col) and guard > 0:
        guard -= 1
        if min(t_x, t_y) > 1.0:
            break
        if abs(t_x - t_y) < 1e-12:
            nc, nr = col + step_c, row + step_r
            if 0 <= nc < nx and _cell_blocked(static, rects, margin, x0, y0, beta, row, nc):
                return False
            if 0 <= nr < ny and _cell_blocked(static, rects, margin, x0, y0, beta, nr, col):
                return False
            col, row = nc, nr
            t_x += t_dx
            t_y += t_dy
        elif t_x < t_y:
            col += step_c
            t_x += t_dx
        else:
            row += step_r
            t_y += t_dy
        if col < 0 or col >= nx or row < 0 or row >= ny:
            break
        if _cell_blocked(static, rects, margin, x0, y0, beta, row, col):
            return False
    return not _cell_blocked(static, rects, margin, x0, y0, beta, end_row, end_col)


@numba.njit(cache=True)
def _first_blocked_run(static, rects, margin, x0, y0, beta, polyline, spacing):
    """Walk the polyline in steps of at most `spacing`; find its first stretch outside C_free.

    Returns (found, segment and point of the last free sample before the stretch, segment and
    point of the first free sample after it). Consecutive samples are joined by exact cell
    traversals, so "free" means free along the whole way, not only at the samples.
    """
    px, py = polyline[0, 0], polyline[0, 1]
    inside = False
    in_seg, in_x, in_y = 0, px, py
    for seg in range(1, polyline.shape[0]):
        ax, ay = polyline[seg - 1, 0], polyline[seg - 1, 1]
        bx, by = polyline[seg, 0], polyline[seg, 1]
        steps = max(1, int(math.ceil(math.hypot(bx - ax, by - ay) / spacing)))
        for i in range(1, steps + 1):
            t = i / steps
            qx, qy = ax + t * (bx - ax), ay + t * (by - ay)
            ok = _segment_clear(static, rects, margin, x0, y0, beta, px, py, qx, qy)
            if not inside and not ok:
                inside = True
                in_seg, in_x, in_y = seg, px, py
            elif inside:
                ny, nx = static.shape
                col = min(max(int(math.floor((qx - x0) / beta)), 0), nx - 1)
                row = min(max(int(math.floor((qy - y0) / beta)), 0), ny - 1)
                if not _cell_blocked(static, rects, margin, x0, y0, beta, row, col):
                    return True, in_seg, in_x, in_y, seg, qx, qy
            px, py = qx, qy
    return False, 0, 0.0, 0.0, 0, 0.0, 0.0


@numba.njit(cache=True)
def _line_of_sight(static, rects, margin, x0, y0, beta, points):
    """Indices kept by a line-of-sight pass: from each kept point i, a point j visible from it
    with j + 1 not visible (or j the last), found by galloping then bisection, so each step
    costs O(log n) segment checks instead of one per skipped point."""
    n = points.shape[0]
    kept = np.empty(n, dtype=np.int64)
    kept[0] = 0
    count = 1
    i = 0
    while i < n - 1:
        good, step = i + 1, 1  # points[good] is visible from points[i] (adjacent path points are)
        bad = n
        while good + step < n:
            j = good + step
            if _segment_clear(static, rects, margin, x0, y0, beta, points[i, 0], points[i, 1], points[j, 0], points[j, 1]):
                good = j
                step *= 2
            else:
                bad = j
                break
        while bad - good > 1:
            mid = (good + bad) // 2
            if _segment_clear(static, rects, margin, x0, y0, beta, points[i, 0], points[i, 1], points[mid, 0], points[mid, 1]):
                good = mid
            else:
                bad = mid
        kept[count] = good
        count += 1
        i = good
    return kept[:count]


@numba.njit(cache=True)
def _first_unsafe(static, rects, margin, x0, y0, beta, points):
    """Index of the first waypoint (from 1) that, or whose segment from the previous one, leaves C_free; n if none."""
    ny, nx = static.shape
    for k in range(1, points.shape[0]):
        col = min(max(int(math.floor((points[k, 0] - x0) / beta)), 0), nx - 1)
        row = min(max(int(math.floor((points[k, 1] - y0) / beta)), 0), ny - 1)
        if _cell_blocked(static, rects, margin, x0, y0, beta, row, col):
            return k
        if not _segment_clear(static, rects, margin, x0, y0, beta, points[k - 1, 0], points[k - 1, 1], points[k, 0], points[k, 1]):
            return k
    return points.shape[0]


NO_RECTS = np.zeros((0, 4))


class FreeSpace:
    """C_free for one UAV radius and one wind scenario.

    Held implicitly, as the static-obstacle cells plus the strong-wind rectangles and their
    clearance margin: point and segment checks (tuning, shortcuts) evaluate cells on demand, and
    the full cell raster ``blocked`` that A* needs is built only when first asked for.
    """

    def __init__(self, grid: Grid, static: np.ndarray, radius: float, rects: np.ndarray = NO_RECTS, margin: float = 0.0) -> None:
        self.grid, self.static, self.radius = grid, static, radius
        self.rects, self.margin = np.asarray(rects, dtype=float).reshape(-1, 4), margin
        self._blocked: np.ndarray | None = None if len(self.rects) else static

    @property
    def blocked(self) -> np.ndarray:
        """(ny, nx) cells not in C_free."""
        if self._blocked is None:
            g = self.grid
            self._blocked = _rasterize(self.static, self.rects, self.margin, g.x_min, g.y_min, g.beta)
        return self._blocked

    def _args(self) -> tuple:
        """Kernel arguments: the raster once it exists (cheaper per cell), else the implicit form."""
        g = self.grid
        if self._blocked is not None:
            return self._blocked, NO_RECTS, 0.0, g.x_min, g.y_min, g.beta
        return self.static, self.rects, self.margin, g.x_min, g.y_min, g.beta

    def point_is_free(self, x: float, y: float) -> bool:
        row, col = self.grid.cell_of(x, y)
        return not _cell_blocked(*self._args(), row, col)

    def segment_is_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """True when every cell the segment a-b crosses (corners counted) is free."""
        return bool(_segment_clear(*self._args(), float(a[0]), float(a[1]), float(b[0]), float(b[1])))

    def nearest_free(self, x: float, y: float) -> tuple[float, float] | None:
        """The centre of the free cell nearest to (x, y), or None when no cell is free."""
        free = ~self.blocked
        if not free.any():
            return None
        xs, ys = self.grid.centroid_axes()
        row, col = self.grid.cell_of(x, y)
        for reach in (8, 32, 128, max(free.shape)):  # look close first: the answer is usually a few cells away
            r0, c0 = max(row - reach, 0), max(col - reach, 0)
            window = free[r0:row + reach + 1, c0:col + reach + 1]
            if window.any():
                rows, cols = np.nonzero(window)
                gaps = np.hypot(xs[cols + c0] - x, ys[rows + r0] - y)
                k = int(np.argmin(gaps))
                if gaps[k] <= reach * self.grid.beta or reach >= max(free.shape):
                    return float(xs[cols[k] + c0]), float(ys[rows[k] + r0])
        return None

    def path_is_free(self, waypoints: np.ndarray) -> bool:
        points = [tuple(p) for p in np.asarray(waypoints, dtype=float)]
        if not all(self.point_is_free(*p) for p in points):
            return False
        return all(self.segment_is_free(a, b) for a, b in zip(points, points[1:]))

    def first_blocked_run(self, polyline: np.ndarray) -> tuple[int, tuple[float, float], int, tuple[float, float]] | None:
        """The polyline's first stretch outside C_free, sampled at beta / 2.

        Returns (segment, last free point before it, segment, first free point after it), with
        segment s joining polyline[s - 1] and polyline[s]; None if the polyline is free or never
        comes back into C_free.
        """
        found, s_in, x_in, y_in, s_out, x_out, y_out = _first_blocked_run(
            *self._args(), np.ascontiguousarray(polyline, dtype=float), self.grid.beta / 2.0
        )
        return (int(s_in), (x_in, y_in), int(s_out), (x_out, y_out)) if found else None

    def first_unsafe(self, points: np.ndarray) -> int:
        """The first waypoint k >= 1 that, or whose segment from waypoint k - 1, is not free; len(points) if none."""
        return int(_first_unsafe(*self._args(), np.ascontiguousarray(points, dtype=float)))

    def line_of_sight(self, points: np.ndarray) -> np.ndarray:
        """Indices of the points a line-of-sight pass keeps (first and last included)."""
        return _line_of_sight(*self._args(), np.ascontiguousarray(points, dtype=float))

    def window(self, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> "FreeSpace":
        """The same free space restricted to the cells of a box (for a local search)."""
        g = self.grid
        rows, cols = g.index_window(x_lo, x_hi, y_lo, y_hi)
        sub = Grid(g.x_min + cols.start * g.beta, g.y_min + rows.start * g.beta, g.beta, cols.stop - cols.start, rows.stop - rows.start)
        return FreeSpace(sub, np.ascontiguousarray(self.static[rows, cols]), self.radius, self.rects, self.margin)


@dataclass
class World:
    """Static map plus wind regions; builds C_free per (radius, wind scenario), caching the static part."""

    bounds: tuple[float, float, float, float]
    beta: float
    obstacles: tuple[Obstacle, ...]
    regions: RegionGrid
    zeta: float
    _static: dict[float, np.ndarray] = field(default_factory=dict, repr=False)
    _region_bounds: np.ndarray | None = field(default=None, repr=False)
    _obstacle_parts: tuple[RectangleGrid, tuple] | None = field(default=None, repr=False)  # (rectangles, other shapes)
    _strong_for: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)  # (a copy of the wind, its strong_bounds)

    @property
    def grid(self) -> Grid:
        return Grid.over(self.bounds, self.beta)  # frozen and cheap: recomputed rather than cached

    def static_blocked(self, radius: float) -> np.ndarray:
        if radius not in self._static:
            grid = self.grid
            mask = np.zeros((grid.ny, grid.nx), dtype=bool)
            margin = clearance_margin(radius, self.beta)
            for obstacle in self.obstacles:
                mark_obstacle(mask, grid, obstacle, margin)
            self._static[radius] = mask
        return self._static[radius]

    def strong_regions(self, wind: np.ndarray) -> np.ndarray:
        """Indices of the regions whose wind exceeds zeta."""
        return np.flatnonzero(np.asarray(wind) > self.zeta + 1e-9)

    def region_bounds(self) -> np.ndarray:
        """(L, 4) rows (x_min, y_min, x_max, y_max) of the wind regions, computed once."""
        if self._region_bounds is None:
            self._region_bounds = np.array([[r.x_min, r.y_min, r.x_max, r.y_max] for r in region_rectangles(self.regions)])
        return self._region_bounds

    def free_space(self, wind: np.ndarray, radius: float) -> FreeSpace:
        strong = self.strong_bounds(wind)
        return FreeSpace(self.grid, self.static_blocked(radius), radius, strong, clearance_margin(radius, self.beta))

    def free_spaces(self, wind: np.ndarray) -> Callable[[float], FreeSpace]:
        """C_free for one wind scenario, built once per UAV radius on first use."""
        spaces: dict[float, FreeSpace] = {}

        def space_for(radius: float) -> FreeSpace:
            if radius not in spaces:
                spaces[radius] = self.free_space(wind, radius)
            return spaces[radius]

        return space_for

    def _parts(self) -> tuple[RectangleGrid, tuple]:
        if self._obstacle_parts is None:
            rects = [o for o in self.obstacles if isinstance(o, Rectangle)]
            self._obstacle_parts = (RectangleGrid(np.array([[r.x_min, r.y_min, r.x_max, r.y_max] for r in rects])),
                                    tuple(o for o in self.obstacles if not isinstance(o, Rectangle)))
        return self._obstacle_parts

    def rectangle_grid(self) -> RectangleGrid:
        """The static rectangles (a city's buildings), bucketed for the ones near a point."""
        return self._parts()[0]

    def obstacle_distance(self, x: float, y: float) -> float:
        """From (x, y) to the nearest static obstacle (0 inside one, inf with none): the rectangles (a city's
        buildings) in one numpy call, the other shapes one by one."""
        grid, others = self._parts()
        return min([distance_to_rectangles(x, y, grid.rects)] + [o.distance(x, y) for o in others])

    def strong_wind_distance(self, x: float, y: float, wind: np.ndarray) -> float:
        """From (x, y) to the nearest region whose wind exceeds zeta (0 inside one, inf with none)."""
        return distance_to_rectangles(x, y, self.strong_bounds(wind))

    def strong_bounds(self, wind: np.ndarray) -> np.ndarray:
        """The rectangles of the regions whose wind exceeds zeta, kept for the latest wind asked (a
        flight asks for the same wind state after state)."""
        cached = self._strong_for  # one read: another thread may replace it meanwhile
        if cached is None or not np.array_equal(cached[0], wind):
            cached = self._strong_for = (np.array(wind, dtype=float), self.region_bounds()[self.strong_regions(wind)])
        return cached[1]

    def in_obstacle(self, x: float, y: float) -> bool:
        """Whether a point lies inside a static obstacle itself (no clearance)."""
        grid, others = self._parts()
        if any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in grid.near((x, y), 0.0).tolist()):
            return True
        return any(obstacle.contains(x, y) for obstacle in others)
