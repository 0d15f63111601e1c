"""Wind influence model (eq. 1) and initial field (eq. 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.wind import InfluenceModel, RegionGrid, WindParams, eq7_speeds, initial_status, lazy_walk_matrix, scenarios


@pytest.fixture
def grid() -> RegionGrid:
    return RegionGrid(10, 10, 0.0, 1000.0, 0.0, 1000.0)


@pytest.fixture
def params() -> WindParams:
    return WindParams(seed=7)


def test_status_count_follows_the_ceiling_rule():
    assert WindParams(w_min=0, w_max=10, resolution=1).statuses == 10
    assert WindParams(w_min=0, w_max=10, resolution=3).statuses == 4
    assert WindParams(w_min=2, w_max=3.5, resolution=0.5).statuses == 3


def test_transition_matrices_are_row_stochastic_and_weights_sum_to_one(params, grid):
    model = InfluenceModel.default(params, grid, np.arange(100) % params.statuses)
    assert np.all(model.transitions >= 0)
    np.testing.assert_allclose(model.transitions.sum(axis=-1), 1.0)
    np.testing.assert_allclose(model.weights.sum(axis=1), 1.0)
    assert np.all(model.weights[model.neighbours < 0] == 0)


@pytest.mark.parametrize("k", [1, 2, 3, 10])
def test_lazy_walk_is_stochastic(k):
    np.testing.assert_allclose(lazy_walk_matrix(k, 0.7).sum(axis=1), 1.0)


def test_corner_region_has_three_neighbours_and_interior_eight(grid):
    table = grid.neighbour_table()
    assert (table[0] >= 0).sum() == 4  # itself + 3
    assert (table[55] >= 0).sum() == 9
    assert table[0, 0] == 0 and table[55, 0] == 55


def test_eq7_matches_a_direct_evaluation(grid):
    rng = np.random.default_rng(3)
    delta = rng.standard_normal(100)
    centres = grid.centres()
    got = eq7_speeds(centres, delta)
    for (x, y), d, value in zip(centres, delta, got):
        a = 2 * math.sin(x / 100) + 4 * math.cos(y / 100) + d
        b = 2 * math.cos(x / 100) + 4 * math.sin(y / 100) + d
        assert value == pytest.approx(math.sqrt(a * a + b * b))


def test_initial_statuses_are_eq7_rounded_to_the_nearest_status(params, grid):
    status = initial_status(params, grid, np.random.default_rng(11))
    delta = np.random.default_rng(11).standard_normal(100)
    expected = np.clip(np.rint(eq7_speeds(grid.centres(), delta)), 0, 9)
    np.testing.assert_array_equal(status, expected)


def test_pmf_is_eq1_evaluated_region_by_region(params, grid):
    model = InfluenceModel.default(params, grid, np.full(100, 3))
    status = np.random.default_rng(0).integers(0, params.statuses, 100)
    pmf = model.pmf(status)
    k = params.statuses
    for region in (0, 9, 45, 99):
        expected = np.zeros(k)
        for slot, other in enumerate(model.neighbours[region]):
            if other < 0:
                continue
            one_hot = np.eye(k)[status[other]]
            expected += model.weights[region, slot] * one_hot @ model.transitions[region, slot]
        np.testing.assert_allclose(pmf[region], expected)
    np.testing.assert_allclose(pmf.sum(axis=1), 1.0)


def test_one_step_frequencies_match_eq1_within_sampling_error(params, grid):
    model = InfluenceModel.default(params, grid, np.random.default_rng(1).integers(0, 10, 100))
    rng = np.random.default_rng(5)
    status = rng.integers(0, params.statuses, 100)
    draws = 20000
    counts = np.zeros((100, params.statuses))
    for _ in range(draws):
        counts[np.arange(100), model.step(status, rng)] += 1
    frequency = counts / draws
    pmf = model.pmf(status)
    sigma = np.sqrt(pmf * (1 - pmf) / draws)
    assert np.all(np.abs(frequency - pmf) <= 5 * sigma + 1e-12)


def test_snapshots_are_seeded_and_reproducible(params, grid):
    a = scenarios(params, grid, 20)
    b = scenarios(params, grid, 20)
    c = scenarios(params, grid, 20, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert set(np.unique(a)) <= set(params.status_values())


def test_lazy_walk_with_anchor_moves_towards_it():
    matrix = lazy_walk_matrix(10, 0.5, anchor=6, pull=0.9)
    assert matrix[2, 3] > matrix[2, 1]
    assert matrix[8, 7] > matrix[8, 9]
    assert matrix[6, 5] == pytest.approx(matrix[6, 7])


def test_successive_snapshots_drift_slowly_stay_correlated_and_keep_their_climate(params, grid):
    series = scenarios(params, grid, 100)
    changed = (np.diff(series, axis=0) != 0).mean()
    assert 0.05 < changed < 0.6
    correlation = np.mean(
        [np.corrcoef(f.reshape(10, 10)[:, :-1].ravel(), f.reshape(10, 10)[:, 1:].ravel())[0, 1] for f in series[20:]]
    )
    assert correlation > 0.1
    assert np.abs(series[20:] - series[0]).mean() < 2.5
