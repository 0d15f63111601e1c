"""The offline build on a Dask cluster (`planner db build --dask`): the same plans as local workers,
written to SQLite or PostgreSQL by the process that asked."""

from __future__ import annotations

import subprocess
import sys

import pytest

from planner.database import open_store
from planner.offline import build_database
from planner.scenario import load_scenario
from tests.helpers.paths import ROOT, SCENARIOS

distributed = pytest.importorskip("distributed")


def lengths(store) -> list[tuple[bytes, tuple[float, ...]]]:
    mission = store.stats()["missions"][0]["id"]
    out = []
    for plan_id, _, _, speeds in store.plans_after(mission):
        plan = store.load_plan(plan_id)
        out.append((speeds.tobytes(), tuple(round(p.length, 6) for _, p in sorted(plan.paths.items()))))
    return sorted(out)


def test_a_dask_build_stores_what_local_workers_do(store_url, tmp_path):
    scenario = load_scenario(SCENARIOS / "paper.toml")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with open_store(store_url) as store:
            done = build_database(scenario, store, count=4, dask=cluster.scheduler_address)
            assert done.stored == 4 and done.workers == 0
            on_dask = lengths(store)
    with open_store(tmp_path / "local.sqlite") as store:
        build_database(scenario, store, count=4, workers=1)
        assert lengths(store) == on_dask  # the same snapshots, the same A* paths


def test_no_scheduler_is_one_clear_line(tmp_path):
    result = subprocess.run([sys.executable, "-m", "planner", "db", "build", str(SCENARIOS / "paper.toml"), "--count", "2",
                             "--db", str(tmp_path / "h.sqlite"), "--dask", "tcp://127.0.0.1:9", "--quiet"],
                            capture_output=True, text=True, cwd=ROOT, timeout=120, env={"DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s",
                                                                                       **__import__("os").environ})
    assert result.returncode == 2 and "no Dask scheduler answered" in result.stderr and "Traceback" not in result.stderr, result.stderr
