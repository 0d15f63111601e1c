"""The historical database (Table 1) on both backends, with real concurrent processes."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from planner.database import PathRecord, StoreError, open_store
from tests.helpers.paths import ROOT
from tests.helpers.processes import free_port


def writer(url: str, count: int, tag: str, paths: int = 3) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.helpers.store_writer", url, str(count), tag, str(paths)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def test_round_trip_of_a_plan(store_url):
    speeds = np.arange(100, dtype=float) % 10
    path = np.array([[0.0, 0.0], [10.5, 3.25], [20.0, 30.0]])
    with open_store(store_url) as store:
        mission = store.mission_id("m1", {"name": "x", "beta": 1.0, "uavs": []})
        assert store.mission_id("m1", {"name": "x", "beta": 1.0, "uavs": []}) == mission
        assert store.find_mission("m2") is None
        scenario_id, plan_id = store.insert_plan(mission, 10, 10, speeds, [PathRecord(1, path, 42.0, "astar")], 0.5)
        _, tuned_id = store.insert_plan(mission, 10, 10, speeds + 1, [PathRecord(1, path, 42.0, "tuned", 2)], 0.1, plan_id, 3.5)
    with open_store(store_url) as store:  # reopened: the schema is recognised, the data kept
        plan = store.load_plan(plan_id)
        np.testing.assert_array_equal(plan.speeds, speeds)
        np.testing.assert_array_equal(plan.paths[1].waypoints, path)
        assert (plan.method, plan.scenario_id, plan.tuned_from) == ("astar", scenario_id, None)
        tuned = store.load_plan(tuned_id)
        assert (tuned.method, tuned.tuned_from, tuned.distance, tuned.paths[1].repaired) == ("tuned", plan_id, 3.5, 2)
        assert [p for p, *_ in store.plans_after(mission)] == [plan_id, tuned_id]
        assert [p for p, *_ in store.plans_after(mission, plan_id)] == [tuned_id]
        stats = store.stats()
        assert (stats["plans"], stats["scenarios"], stats["paths"]) == (2, 2, 2)
        assert stats["plans_by_method"] == {"astar": 1, "tuned": 1}
        assert store.check_consistency() == []
        with pytest.raises(StoreError, match="no plan 999"):
            store.load_plan(999)


def test_scenarios_stream_in_batches_of_one_grid_in_id_order(store_url):
    path = PathRecord(1, np.zeros((2, 2)), 1.0, "astar")
    with open_store(store_url) as store:
        mission = store.mission_id("m", {"name": "x", "beta": 1.0, "uavs": []})
        other = store.mission_id("o", {"name": "y", "beta": 1.0, "uavs": []})
        ids, winds = [], []
        for k in range(11):
            wind = np.full(6, float(k)) + np.arange(6) / 8
            if k % 4 == 3:  # another grid shape and another mission in between: never handed out
                store.insert_plan(mission, 3, 3, np.zeros(9), [path], 0.1)
                store.insert_plan(other, 2, 3, wind, [path], 0.1)
            ids.append(store.insert_plan(mission, 2, 3, wind, [path], 0.1)[1])
            winds.append(wind)
        assert store.count_plans(mission, 2, 3) == 11 and store.count_plans(mission, 2, 3, ids[4]) == 6
        batches = list(store.scenario_batches(mission, 2, 3, size=4))
        assert [len(b_ids) for b_ids, _ in batches] == [4, 4, 3]
        np.testing.assert_array_equal(np.concatenate([b for b, _ in batches]), ids)
        np.testing.assert_array_equal(np.vstack([w for _, w in batches]), winds)
        later = list(store.scenario_batches(mission, 2, 3, ids[8]))
        assert len(later) == 1 and list(later[0][0]) == ids[9:]


def test_wrong_speed_count_is_refused_and_nothing_stored(store_url):
    with open_store(store_url) as store:
        mission = store.mission_id("m", {"name": "x", "beta": 1.0, "uavs": []})
        with pytest.raises(StoreError, match="needs 100 speeds"):
            store.insert_plan(mission, 10, 10, np.zeros(7), [], 0.0)
        assert store.stats()["plans"] == 0


def _set_version(store_url: str, version: str) -> None:
    if store_url.startswith("postgresql"):
        import psycopg

        with psycopg.connect(store_url, autocommit=True) as conn:
            conn.execute("UPDATE meta SET value = %s WHERE key = 'schema_version'", (version,))
    else:
        with sqlite3.connect(store_url) as conn:
            conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (version,))


def test_other_schema_version_is_refused_and_left_untouched(store_url):
    with open_store(store_url) as store:
        mission = store.mission_id("m", {"name": "x", "beta": 1.0, "uavs": []})
        store.insert_plan(mission, 1, 1, np.zeros(1), [PathRecord(1, np.zeros((2, 2)), 0.0, "astar")], 0.0)
    _set_version(store_url, "99")
    with pytest.raises(StoreError, match="schema version 99, but this planner reads version 1"):
        open_store(store_url)
    _set_version(store_url, "1")
    with open_store(store_url) as store:
        assert store.stats()["plans"] == 1


def test_foreign_database_is_refused(tmp_path, postgres_url):
    path = tmp_path / "other.sqlite"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE plans (x INTEGER)")
    with pytest.raises(StoreError, match="not a planner database"):
        open_store(path)
    import psycopg

    with psycopg.connect(postgres_url, autocommit=True) as conn:
        conn.execute("CREATE TABLE scenarios (x INTEGER)")
    with pytest.raises(StoreError, match="not a planner database"):
        open_store(postgres_url)


def test_unreachable_postgres_and_bad_urls_are_clear_errors(tmp_path):
    with pytest.raises(StoreError, match="cannot connect to the PostgreSQL server"):
        open_store(f"postgresql://postgres@127.0.0.1:{free_port()}/test")
    with pytest.raises(StoreError, match="unknown database URL scheme"):
        open_store("mysql://localhost/x")
    not_sqlite = tmp_path / "junk.sqlite"
    not_sqlite.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="cannot open as a SQLite planner database"):
        open_store(not_sqlite)


def test_two_processes_inserting_at_once_lose_nothing(store_url):
    open_store(store_url).close()  # create the schema first, as a ground station would
    procs = [writer(store_url, 40, tag) for tag in ("a", "b")]
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    with open_store(store_url) as store:
        stats = store.stats()
        assert (stats["plans"], stats["paths"]) == (80, 240)
        assert store.check_consistency() == []
        ids = [p for p, *_ in store.plans_after(stats["missions"][0]["id"])]
        assert ids == sorted(ids) and len(set(ids)) == 80


def test_a_writer_killed_mid_insert_leaves_the_store_consistent(store_url):
    open_store(store_url).close()
    proc = writer(store_url, -1, "killed", paths=200)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.5)
    proc.kill()
    proc.wait(timeout=30)
    with open_store(store_url) as store:
        stats = store.stats()
        assert stats["plans"] > 0
        assert stats["paths"] == 200 * stats["plans"]
        assert store.check_consistency() == []
    if not store_url.startswith("postgresql"):
        with sqlite3.connect(store_url) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
