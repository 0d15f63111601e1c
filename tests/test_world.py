"""C_free: obstacles and strong-wind regions inflated so every planned path keeps its clearance."""

from __future__ import annotations

import math

import matplotlib.image
import numpy as np
import pytest

from planner.astar import astar
from planner.wind import RegionGrid
from planner.world import Circle, Polygon, Raster, Rectangle, World, load_raster


def distance_to(shape, points: np.ndarray) -> np.ndarray:
    """Exact distance from points to a filled shape (0 inside), computed independently."""
    if isinstance(shape, Circle):
        return np.maximum(np.hypot(points[:, 0] - shape.x, points[:, 1] - shape.y) - shape.radius, 0.0)
    if isinstance(shape, Rectangle):
        dx = np.maximum(np.maximum(shape.x_min - points[:, 0], points[:, 0] - shape.x_max), 0)
        dy = np.maximum(np.maximum(shape.y_min - points[:, 1], points[:, 1] - shape.y_max), 0)
        return np.hypot(dx, dy)
    raise TypeError(shape)


def sample_path(waypoints: np.ndarray, step: float = 0.05) -> np.ndarray:
    pieces = []
    for a, b in zip(waypoints, waypoints[1:]):
        n = max(2, int(math.dist(a, b) / step) + 1)
        pieces.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    return np.vstack(pieces)


def world_with(obstacles, beta=1.0, rows=1, cols=1) -> World:
    return World((0.0, 100.0, 0.0, 100.0), beta, tuple(obstacles), RegionGrid(rows, cols, 0.0, 100.0, 0.0, 100.0), 7.0)


@pytest.mark.parametrize("beta", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("radius", [0.3, 0.6, 2.0])
def test_free_centroids_keep_radius_plus_half_diagonal(beta, radius):
    rng = np.random.default_rng(int(beta * 10 + radius * 100))
    shapes = [Circle(*rng.uniform(10, 90, 2), rng.uniform(1, 8)) for _ in range(4)]
    for _ in range(4):
        x, y = rng.uniform(5, 80, 2)
        shapes.append(Rectangle(x, y, x + rng.uniform(1, 15), y + rng.uniform(1, 15)))
    world = world_with(shapes, beta)
    space = world.free_space(np.zeros(1), radius)
    xs, ys = world.grid.centroid_axes()
    px, py = np.meshgrid(xs, ys)
    centroids = np.column_stack([px.ravel(), py.ravel()])
    nearest = np.min([distance_to(s, centroids) for s in shapes], axis=0).reshape(px.shape)
    margin = radius + beta / math.sqrt(2)
    assert np.all(nearest[~space.blocked] >= margin - 1e-9)
    assert np.all(nearest[space.blocked] < margin + 1e-9)


def test_planned_path_keeps_the_uav_radius_from_every_obstacle():
    shapes = [Rectangle(30, 0, 40, 80), Rectangle(60, 20, 70, 100), Circle(50, 50, 6)]
    world = world_with(shapes)
    radius = 0.6
    path = astar(world.free_space(np.zeros(1), radius), (5, 5), (95, 95))
    points = sample_path(path.waypoints)
    clearance = np.min([distance_to(s, points) for s in shapes])
    assert clearance >= radius


def test_strong_wind_regions_are_blocked_with_clearance():
    world = World((0.0, 100.0, 0.0, 100.0), 1.0, (), RegionGrid(2, 2, 0.0, 100.0, 0.0, 100.0), 7.0)
    wind = np.array([2.0, 8.0, 7.0, 3.0])  # region 1 (south-east) above zeta; 7.0 is not above
    space = world.free_space(wind, 0.6)
    assert world.strong_regions(wind).tolist() == [1]
    assert not space.point_is_free(75, 25)
    assert not space.point_is_free(49.5, 25)  # within the clearance of the region's edge
    assert space.point_is_free(47.0, 25)
    assert space.point_is_free(75, 75)


def test_polygon_blocks_its_inside_and_its_rim():
    world = world_with([Polygon(((20, 20), (80, 20), (50, 80)))])
    space = world.free_space(np.zeros(1), 0.5)
    assert not space.point_is_free(50, 40)
    assert not space.point_is_free(50, 80.5)
    assert space.point_is_free(50, 85)
    assert space.point_is_free(10, 10)


@pytest.mark.parametrize("suffix", [".npy", ".png"])
def test_occupancy_raster_from_file(tmp_path, suffix):
    occupied = np.zeros((10, 10), dtype=bool)
    occupied[0, 7:] = True  # top row of the image = northern edge
    path = tmp_path / f"map{suffix}"
    if suffix == ".npy":
        np.save(path, occupied.astype(np.uint8))
    else:
        matplotlib.image.imsave(path, np.where(occupied, 0.0, 1.0), cmap="gray", vmin=0, vmax=1)
    loaded = load_raster(path)
    np.testing.assert_array_equal(loaded, occupied)
    world = world_with([Raster(loaded, (0.0, 100.0, 0.0, 100.0))])
    space = world.free_space(np.zeros(1), 0.6)
    assert not space.point_is_free(85, 95)  # north-east pixel block
    assert not space.point_is_free(69.5, 95)  # within the clearance
    assert space.point_is_free(85, 5)
    assert space.point_is_free(50, 50)


def test_in_obstacle_is_the_shape_itself_without_clearance():
    occupied = np.zeros((10, 10), dtype=bool)
    occupied[0, 9] = True  # the north-east pixel: x 90-100, y 90-100
    world = world_with([Rectangle(10, 10, 20, 20), Circle(50, 50, 5), Polygon(((60, 10), (80, 10), (70, 30))),
                        Raster(occupied, (0.0, 100.0, 0.0, 100.0))])
    inside = [(15, 15), (20, 20), (53, 53), (70, 20), (95, 95)]
    outside = [(21, 15), (54, 54), (62, 25), (85, 95), (95, 85), (0.5, 0.5)]
    assert all(world.in_obstacle(x, y) for x, y in inside)
    assert not any(world.in_obstacle(x, y) for x, y in outside)
