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

import math
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from scipy import ndimage

from planner.wind import RegionGrid


@dataclass(frozen=True)
class Rectangle:
    x_min: float
    y_min: float
    x_max: float
    y_max: float


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[tuple[float, float], ...]


@dataclass(frozen=True, eq=False)
class Raster:
    """Occupancy raster stretched over `bounds` (x_min, x_max, y_min, y_max); True = occupied."""

    occupied: np.ndarray
    bounds: tuple[float, float, float, float]
    source: str = ""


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

    def centroid(self, row: int, col: int) -> tuple[float, float]:
        return self.x_min + (col + 0.5) * self.beta, self.y_min + (row + 0.5) * self.beta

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
    rows, cols = grid.index_window(rect.x_min - margin, rect.x_max + margin, rect.y_min - margin, rect.y_max + margin)
    xs, ys = grid.centroid_axes()
    dx = np.maximum(np.maximum(rect.x_min - xs[cols], xs[cols] - rect.x_max), 0.0)
    dy = np.maximum(np.maximum(rect.y_min - ys[rows], ys[rows] - rect.y_max), 0.0)
    mask[rows, cols] |= np.hypot(dy[:, None], dx[None, :]) < margin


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
    nearest = np.full(len(points), np.inf)
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0)):
        edge = b - a
        t = np.clip(((points - a) @ edge) / max(edge @ edge, 1e-12), 0.0, 1.0)
        nearest = np.minimum(nearest, np.hypot(*(points - (a + t[:, None] * edge)).T))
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


@dataclass
class FreeSpace:
    """C_free for one UAV radius and one wind scenario: `blocked[row, col]` per cell."""

    grid: Grid
    blocked: np.ndarray
    radius: float

    def point_is_free(self, x: float, y: float) -> bool:
        row, col = self.grid.cell_of(x, y)
        return not self.blocked[row, col]

    def segment_is_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """True when every cell the segment a-b crosses (corners counted) is free."""
        g = self.grid
        return bool(
            _segment_clear(
                self.blocked,
                (a[0] - g.x_min) / g.beta,
                (a[1] - g.y_min) / g.beta,
                (b[0] - g.x_min) / g.beta,
                (b[1] - g.y_min) / g.beta,
            )
        )

    def path_is_free(self, waypoints: np.ndarray) -> bool:
        points = [tuple(p) for p in np.asarray(waypoints, dtype=float)]
        if not all(self.point_is_free(*p) for p in points):
            return False
        return all(self.segment_is_free(a, b) for a, b in zip(points, points[1:]))


@numba.njit(cache=True)
def _cell_blocked(blocked, gx, gy):
    ny, nx = blocked.shape
    col = min(max(int(math.floor(gx)), 0), nx - 1)
    row = min(max(int(math.floor(gy)), 0), ny - 1)
    return blocked[row, col]


@numba.njit(cache=True)
def _segment_clear(blocked, ax, ay, bx, by):
    """Amanatides-Woo traversal in grid units; at an exact grid vertex both side cells count."""
    ny, nx = blocked.shape
    col = min(max(int(math.floor(ax)), 0), nx - 1)
    row = min(max(int(math.floor(ay)), 0), ny - 1)
    end_col = min(max(int(math.floor(bx)), 0), nx - 1)
    end_row = min(max(int(math.floor(by)), 0), ny - 1)
    if blocked[row, col]:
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
            if 0 <= nc < nx and blocked[row, nc]:
                return False
            if 0 <= nr < ny and blocked[nr, col]:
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
        if blocked[row, col]:
            return False
    return not blocked[end_row, end_col]


@dataclass
class World:
    """Static map plus wind regions; builds C_free per (radius, wind scenario), caching the static part."""

    bounds: tuple[float, float, float, float]
    beta: float
    obstacles: tuple[Obstacle, ...]
    regions: RegionGrid
    zeta: float
    _static: dict[float, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def grid(self) -> Grid:
        return Grid.over(self.bounds, self.beta)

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

    def free_space(self, wind: np.ndarray, radius: float) -> FreeSpace:
        grid = self.grid
        mask = self.static_blocked(radius).copy()
        margin = clearance_margin(radius, self.beta)
        rects = region_rectangles(self.regions)
        for region in self.strong_regions(wind):
            _mark_rectangle(mask, grid, rects[region], margin)
        return FreeSpace(grid, mask, radius)

    def in_obstacle(self, x: float, y: float) -> bool:
        """Whether a point lies inside a static obstacle itself (no clearance)."""
        grid = Grid(x - 0.5, y - 0.5, 1.0, 1, 1)
        mask = np.zeros((1, 1), dtype=bool)
        for obstacle in self.obstacles:
            mark_obstacle(mask, grid, obstacle, 1e-9)
        return bool(mask[0, 0])
