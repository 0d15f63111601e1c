"""Multiresolution distance (eq. 3-4) and the exact pruned nearest-scenario search (eq. 5)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from planner.similarity import (
    SCALE, Embedder, SimilarityIndex, SimilarityParams, _search, direct_distance, resolution_matrix, resolution_weights, window_members,
)
from planner.wind import RegionGrid, WindParams, scenarios


def test_windows_are_chebyshev_balls_clipped_at_the_border():
    members = window_members(10, 10, 1)
    assert sorted(members[0].tolist()) == [0, 1, 10, 11]
    assert len(members[55]) == 9
    assert len(window_members(10, 10, 8)[0]) == 81


@pytest.mark.parametrize(("rows", "cols", "alpha", "z_max"), [(10, 10, 1.0, 8), (4, 7, 0.5, 3), (3, 3, 2.0, 5)])
def test_embedding_distance_equals_the_equation_evaluated_directly(rows, cols, alpha, z_max):
    rng = np.random.default_rng(rows * cols)
    params = SimilarityParams(alpha, z_max)
    embedder = Embedder(rows, cols, params)
    for _ in range(10):
        a, b = rng.integers(0, 10, (2, rows * cols)).astype(float)
        rounding = embedder.dimension / SCALE  # each fixed-point entry is within 2^-21 of its value
        assert embedder.distance(a, b) == pytest.approx(direct_distance(a, b, rows, cols, params), rel=0, abs=rounding)


def test_distance_is_a_metric_on_samples():
    rng = np.random.default_rng(1)
    embedder = Embedder(10, 10)
    a, b, c = rng.integers(0, 10, (3, 100)).astype(float)
    assert embedder.distance(a, a) == 0
    assert embedder.distance(a, b) == embedder.distance(b, a) > 0
    assert embedder.distance(a, c) <= embedder.distance(a, b) + embedder.distance(b, c) + 1e-6


def test_pruned_search_equals_brute_force_on_thousands_of_queries():
    rng = np.random.default_rng(2)
    grid = RegionGrid(10, 10, 0, 1000, 0, 1000)
    stored = np.vstack([scenarios(WindParams(seed=s), grid, 100) for s in range(10)])
    stored = np.vstack([stored, stored[:50]])  # exact duplicates: ties must go to the lower id
    ids = np.arange(1, len(stored) + 1)
    index = SimilarityIndex(10, 10)
    index.add(ids, stored)
    queries = np.vstack(
        [scenarios(WindParams(seed=1000 + s), grid, 100) for s in range(10)]
        + [stored[rng.integers(0, len(stored), 500)]]
        + [rng.integers(0, 10, (500, 100)).astype(float)]
    )
    embedder = index.embedder
    reference = cdist(embedder.embed(queries).astype(float), embedder.embed(stored).astype(float), "cityblock")
    work = 0
    for q, row in zip(queries, reference):
        found = index.nearest(q)
        best = int(np.argmin(row))  # the first of equal distances: the lowest id
        assert (found.id, found.distance) == (ids[best], row[best] / SCALE)
        work += found.computed
    assert len(queries) >= 2000
    assert work < 0.5 * len(queries) * len(stored)  # most candidates never get an exact distance
    for q in queries[::97]:
        assert index.nearest(q).id == index.brute_force(q).id


def test_ties_go_to_the_lower_id_and_empty_index_answers_none():
    index = SimilarityIndex(2, 2)
    assert index.nearest(np.zeros(4)) is None
    index.add([5, 9, 12], np.array([[1.0, 2, 3, 4], [0, 0, 0, 0], [0, 0, 0, 0]]))
    assert index.nearest(np.zeros(4)).id == 9
    assert index.nearest(np.array([1.0, 2, 3, 4])).distance == 0


def test_index_grows_one_insert_at_a_time_and_stays_exact():
    rng = np.random.default_rng(3)
    index = SimilarityIndex(5, 5)
    stored = rng.integers(0, 10, (300, 25)).astype(float)
    for i, w in enumerate(stored):
        index.add([i + 1], w)
        q = rng.integers(0, 10, 25).astype(float)
        fast, slow = index.nearest(q), index.brute_force(q)
        assert (fast.id, fast.distance) == (slow.id, slow.distance)
    assert len(index) == 300


def test_the_answer_does_not_depend_on_how_many_threads_split_the_rows():
    rng = np.random.default_rng(11)
    stored = rng.integers(0, 4, size=(3000, 16)).astype(float)
    stored[1500:1600] = stored[:100]  # equal scenarios under two ids: the lower id must win
    index = SimilarityIndex(4, 4)
    index.add(np.arange(1, len(stored) + 1), stored)
    for q in np.vstack([stored[rng.integers(0, 3000, 40)], rng.integers(0, 4, size=(40, 16))]):
        query = index.embedder.embed(q)
        levels = tuple(level[0] for level in index._coarse(query[None, :]))
        answers = {_search(tuple(index._levels), index._exact, len(index), levels, query, threads)[:2] for threads in (1, 2, 3, 7)}
        reference = index.brute_force(q)
        assert answers == {(reference.id - 1, reference.distance * SCALE)}


def test_the_windowed_embedding_is_the_resolution_matrices_product_rounded():
    rows, cols, params = 5, 7, SimilarityParams(alpha=0.7, z_max=4)
    winds = np.random.default_rng(3).uniform(0, 12, size=(50, rows * cols))
    embedder = Embedder(rows, cols, params)
    matrix = np.vstack([w * resolution_matrix(rows, cols, z) for w, z in zip(resolution_weights(params), range(1, 5))])
    exact = winds @ matrix.T * SCALE
    assert np.abs(embedder.embed(winds) - exact).max() <= 0.5 + 1e-6
    np.testing.assert_array_equal(embedder.embed(winds[7]), embedder.embed(winds)[7])
