"""Online tuning (Algorithm 2) and the planning service (query -> tune -> insert, fresh fallback)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.astar import NoPathError, astar, shortcut
from planner.database import open_store
from planner.scenario import load_scenario
from planner.service import PlanningService, mission_key
from planner.tuning import tune_path
from planner.wind import RegionGrid
from planner.world import World
from tests.helpers.paths import SCENARIOS


@pytest.fixture
def paper():
    return load_scenario(SCENARIOS / "paper.toml")


def calm_world() -> World:
    return World((0.0, 1000.0, 0.0, 1000.0), 1.0, (), RegionGrid(10, 10, 0.0, 1000.0, 0.0, 1000.0), 7.0)


def test_tuning_keeps_a_path_that_is_still_free():
    world = calm_world()
    space = world.free_space(np.full(100, 3.0), 0.6)
    path = shortcut(space, astar(space, (10, 10), (990, 990)))
    tuned = tune_path(space, path.waypoints, (10, 10), (990, 990))
    assert tuned.repaired == 0
    np.testing.assert_array_equal(tuned.path.waypoints, path.waypoints)


def test_tuning_repairs_a_segment_through_a_new_strong_wind_region():
    world = calm_world()
    retrieved = np.array([[10.0, 10.0], [990.0, 990.0]])  # straight diagonal, planned in calm air
    wind = np.full(100, 3.0)
    wind[5 * 10 + 5] = 9.0  # region (row 5, col 5) now above zeta: the diagonal crosses it
    space = world.free_space(wind, 0.6)
    assert not space.segment_is_free((10, 10), (990, 990))
    tuned = tune_path(space, retrieved, (10, 10), (990, 990), uav_id=1)
    assert tuned.repaired == 1
    assert space.path_is_free(tuned.path.waypoints)
    assert tuple(tuned.path.waypoints[0]) == (10, 10) and tuple(tuned.path.waypoints[-1]) == (990, 990)
    fresh = shortcut(space, astar(space, (10, 10), (990, 990)))
    assert tuned.path.length <= fresh.length * 1.05


def test_tuning_skips_waypoints_now_inside_strong_wind():
    world = calm_world()
    retrieved = np.array([[50.0, 50.0], [550.0, 550.0], [950.0, 950.0]])
    wind = np.full(100, 3.0)
    wind[55] = 9.0  # the middle waypoint (550, 550) lies in region (5, 5)
    space = world.free_space(wind, 0.6)
    tuned = tune_path(space, retrieved, (50, 50), (950, 950))
    assert tuned.repaired == 1
    assert space.path_is_free(tuned.path.waypoints)
    assert not any(np.allclose(p, (550, 550)) for p in tuned.path.waypoints)


def test_tuning_without_safe_continuation_is_algorithm_2s_infeasible_answer():
    world = calm_world()
    wind = np.full(100, 3.0)
    wind[99] = 9.0  # the goal's region
    space = world.free_space(wind, 0.6)
    with pytest.raises(NoPathError, match="UAV 4: its goal"):
        tune_path(space, np.array([[10.0, 10.0], [990.0, 990.0]]), (10, 10), (990, 990), uav_id=4)
    wind = np.full(100, 3.0)
    wind[[88, 89, 98]] = 9.0  # the goal's region walled in by its neighbours
    space = world.free_space(wind, 0.6)
    with pytest.raises(NoPathError, match="cannot be reached"):
        tune_path(space, np.array([[10.0, 10.0], [990.0, 990.0]]), (10, 10), (990, 990))


def test_mission_key_matches_same_cells_only(paper):
    key, _ = mission_key(paper)
    nudged = dataclasses.replace(paper, uavs=tuple(dataclasses.replace(u, start=(u.start[0] + 0.3, u.start[1])) for u in paper.uavs))
    moved = dataclasses.replace(paper, uavs=tuple(dataclasses.replace(u, start=(u.start[0] + 3.0, u.start[1])) for u in paper.uavs))
    assert mission_key(nudged)[0] == key
    assert mission_key(moved)[0] != key


def test_service_plans_fresh_then_retrieves_tunes_and_inserts(paper, store_url):
    with open_store(store_url) as store:
        service = PlanningService(store)
        winds = [paper.current_wind(seed) for seed in (229, 6, 66)]
        first = service.plan(paper, winds[0])
        assert first.match is None and all(u.method == "astar" for u in first.uavs)
        assert all(u.fresh_reason == "the store has no plan for this mission" for u in first.uavs)
        again = service.plan(paper, winds[0])
        assert again.match.id == first.plan_id and again.match.distance == 0
        assert all(u.method == "tuned" and u.repaired == 0 for u in again.uavs)
        for a, b in zip(first.uavs, again.uavs):
            np.testing.assert_allclose(a.waypoints, b.waypoints)
        other = service.plan(paper, winds[1])
        assert other.match is not None and other.match.distance > 0
        for uav, planned in zip(paper.uavs, other.uavs):
            assert paper.world.free_space(winds[1], uav.radius).path_is_free(planned.waypoints)
        stats = store.stats()
        assert stats["plans"] == 3 and stats["plans_by_method"]["tuned"] == 2
        plan = store.load_plan(other.plan_id)
        assert plan.tuned_from == other.match.id
        np.testing.assert_array_equal(plan.speeds, winds[1])
        for key in ("query_s", "tuning_s", "fresh_s", "uavs_s", "insert_s", "total_s"):
            assert other.timings[key] >= 0
        assert other.timings["total_s"] >= other.timings["query_s"] + other.timings["uavs_s"] + other.timings["insert_s"]
        assert other.timings["tuning_s"] > 0  # the UAVs' own times: with threads their sum may exceed the phase's wall time


def test_index_sees_plans_stored_by_another_ground_station(paper, store_url):
    with open_store(store_url) as mine, open_store(store_url) as theirs:
        service, other_station = PlanningService(mine), PlanningService(theirs)
        wind = paper.current_wind(229)
        service.plan(paper, paper.current_wind(6))  # builds this station's index
        stored_elsewhere = other_station.plan(paper, wind)
        result = service.plan(paper, wind, insert=False)
        assert result.match.id == stored_elsewhere.plan_id and result.match.distance == 0
        assert result.plan_id is None


def test_unroutable_uav_after_tuning_and_fresh_is_named(paper, tmp_path):
    with open_store(tmp_path / "h.sqlite") as store:
        service = PlanningService(store)
        service.plan(paper, paper.current_wind())
        wind = paper.current_wind().copy()
        wind[paper.regions.region_of(*paper.uav(3).goal)] = 9.5
        with pytest.raises(NoPathError, match="UAV 3"):
            service.plan(paper, wind)
        assert store.stats()["plans"] == 1  # nothing half-stored
