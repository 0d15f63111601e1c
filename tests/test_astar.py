"""A* (Algorithm 1) against an independent shortest-path computation, and path safety."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planner.astar import NoPathError, astar, shortcut
from planner.world import FreeSpace, Grid


def reference_length(blocked: np.ndarray, beta: float, start, goal, corner_cutting: bool = False) -> float:
    """Dijkstra (scipy) on the graph of Algorithm 1: free centroids, 8 moves, start/goal joined."""
    ny, nx = blocked.shape
    n = ny * nx
    rows, cols, costs = [], [], []
    for r in range(ny):
        for c in range(nx):
            if blocked[r, c]:
                continue
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= rr < ny and 0 <= cc < nx) or blocked[rr, cc]:
                        continue
                    if dr and dc and not corner_cutting and (blocked[r, cc] or blocked[rr, c]):
                        continue
                    rows.append(r * nx + c)
                    cols.append(rr * nx + cc)
                    costs.append(beta * math.hypot(dr, dc))
    s_cell = (int(start[1] // beta), int(start[0] // beta))
    g_cell = (int(goal[1] // beta), int(goal[0] // beta))
    s_idx, g_idx = n, n + 1
    for vertex, point, (r, c) in ((s_idx, start, s_cell), (g_idx, goal, g_cell)):
        centre = ((c + 0.5) * beta, (r + 0.5) * beta)
        rows += [vertex, r * nx + c]
        cols += [r * nx + c, vertex]
        costs += [math.dist(point, centre) + 1e-15] * 2
    graph = coo_matrix((costs, (rows, cols)), shape=(n + 2, n + 2)).tocsr()
    return float(dijkstra(graph, indices=s_idx)[g_idx])


def random_map(rng: np.random.Generator, ny: int, nx: int, density: float) -> np.ndarray:
    return rng.random((ny, nx)) < density


def space_of(blocked: np.ndarray, beta: float = 1.0) -> FreeSpace:
    return FreeSpace(Grid(0.0, 0.0, beta, blocked.shape[1], blocked.shape[0]), blocked, 0.5)


def free_point(rng, blocked, beta):
    free = np.argwhere(~blocked)
    r, c = free[rng.integers(len(free))]
    return ((c + rng.random()) * beta, (r + rng.random()) * beta)


@pytest.mark.parametrize("search", ["jps", "astar"])
@pytest.mark.parametrize("heuristic", ["octile", "euclidean"])
@pytest.mark.parametrize("corner_cutting", [False, True])
def test_optimal_cost_equals_dijkstra_on_many_random_maps(search, heuristic, corner_cutting):
    rng = np.random.default_rng(42)
    checked = unreachable = 0
    for trial in range(150):
        ny, nx = rng.integers(5, 30, size=2)
        beta = float(rng.choice([0.5, 1.0, 2.0]))
        blocked = random_map(rng, ny, nx, rng.uniform(0.0, 0.4))
        if blocked.all():
            continue
        start, goal = free_point(rng, blocked, beta), free_point(rng, blocked, beta)
        expected = reference_length(blocked, beta, start, goal, corner_cutting)
        space = space_of(blocked, beta)
        if math.isinf(expected):
            with pytest.raises(NoPathError, match="cannot be reached"):
                astar(space, start, goal, heuristic=heuristic, corner_cutting=corner_cutting, search=search)
            unreachable += 1
            continue
        path = astar(space, start, goal, heuristic=heuristic, corner_cutting=corner_cutting, search=search)
        assert path.length == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert_grid_path_follows_the_move_rule(space, path, corner_cutting)
        checked += 1
    assert checked > 80 and unreachable > 0


def assert_grid_path_follows_the_move_rule(space: FreeSpace, path, corner_cutting: bool) -> None:
    """Inner waypoints are centroids of free cells, each a single (diagonal) move from the last."""
    beta = space.grid.beta
    cells = np.floor(path.waypoints[1:-1] / beta).astype(int)
    assert not space.blocked[cells[:, 1], cells[:, 0]].any()
    for (c0, r0), (c1, r1) in zip(cells, cells[1:]):
        assert max(abs(c1 - c0), abs(r1 - r0)) == 1
        if c1 != c0 and r1 != r0 and not corner_cutting:
            assert not space.blocked[r0, c1] and not space.blocked[r1, c0]


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    density=st.floats(0.0, 0.45),
    epsilon=st.floats(1.0, 4.0),
    search=st.sampled_from(["jps", "astar"]),
)
def test_weighted_astar_is_within_epsilon_of_optimal_and_stays_free(seed, density, epsilon, search):
    rng = np.random.default_rng(seed)
    blocked = random_map(rng, 25, 25, density)
    if blocked.all():
        return
    start, goal = free_point(rng, blocked, 1.0), free_point(rng, blocked, 1.0)
    space = space_of(blocked)
    optimal = reference_length(blocked, 1.0, start, goal)
    if math.isinf(optimal):
        return
    path = astar(space, start, goal, epsilon=epsilon, search=search)
    assert path.length <= epsilon * optimal + 1e-9
    assert path.length >= optimal - 1e-9
    assert space.path_is_free(path.waypoints)
    assert tuple(path.waypoints[0]) == pytest.approx(start) and tuple(path.waypoints[-1]) == pytest.approx(goal)
    short = shortcut(space, path)
    assert space.path_is_free(short.waypoints)
    assert short.length <= path.length + 1e-9
    assert len(short.waypoints) <= len(path.waypoints)


def test_no_corner_cutting_past_a_blocked_cell():
    blocked = np.zeros((2, 2), dtype=bool)
    blocked[0, 1] = blocked[1, 0] = True
    with pytest.raises(NoPathError):
        astar(space_of(blocked), (0.5, 0.5), (1.5, 1.5))
    path = astar(space_of(blocked), (0.5, 0.5), (1.5, 1.5), corner_cutting=True)
    assert path.length == pytest.approx(math.sqrt(2))


def test_start_inside_blocked_cell_is_a_clear_error():
    blocked = np.zeros((5, 5), dtype=bool)
    blocked[0, 0] = True
    with pytest.raises(NoPathError, match=r"UAV 7: its start \(0.2, 0.2\) is inside"):
        astar(space_of(blocked), (0.2, 0.2), (4.5, 4.5), uav_id=7)


def test_walled_off_goal_is_reported_not_hung():
    blocked = np.zeros((20, 20), dtype=bool)
    blocked[:, 10] = True
    with pytest.raises(NoPathError, match="UAV 2: its goal .* cannot be reached"):
        astar(space_of(blocked), (1.0, 1.0), (18.0, 18.0), uav_id=2)


def test_segment_check_sees_a_diagonal_through_a_blocked_corner():
    blocked = np.zeros((4, 4), dtype=bool)
    blocked[1, 2] = True
    space = space_of(blocked)
    assert not space.segment_is_free((0.5, 0.5), (3.5, 2.5))  # crosses cell (1, 2)
    assert space.segment_is_free((0.5, 0.5), (3.5, 0.5))
    assert not space.segment_is_free((0.5, 0.5), (3.5, 3.5))  # through grid vertex (2, 2): side cell (1, 2) counts
    assert space.segment_is_free((0.5, 3.5), (3.5, 3.5))
    assert not space.segment_is_free((2.0, 1.0), (3.0, 2.0))


@pytest.mark.parametrize("corner_cutting", [False, True])
def test_jump_point_search_matches_plain_astar_on_large_blob_maps(corner_cutting):
    from scipy import ndimage

    rng = np.random.default_rng(9)
    compared = 0
    for trial in range(12):
        noise = ndimage.gaussian_filter(rng.standard_normal((150, 200)), sigma=rng.uniform(1.5, 6))
        blocked = noise > np.quantile(noise, 1 - rng.uniform(0.1, 0.4))
        space = space_of(blocked)
        start, goal = free_point(rng, blocked, 1.0), free_point(rng, blocked, 1.0)
        try:
            plain = astar(space, start, goal, corner_cutting=corner_cutting, search="astar")
        except NoPathError:
            with pytest.raises(NoPathError):
                astar(space, start, goal, corner_cutting=corner_cutting, search="jps")
            continue
        jumped = astar(space, start, goal, corner_cutting=corner_cutting, search="jps")
        assert jumped.length == pytest.approx(plain.length, rel=1e-12)
        assert jumped.expanded < plain.expanded
        assert_grid_path_follows_the_move_rule(space, jumped, corner_cutting)
        compared += 1
    assert compared >= 6
