"""The offline phase (paper III.A, Algorithm 1; IV.A): wind scenarios and their A* paths, stored.

``plan_scenario`` is fresh A* (Algorithm 1) for every UAV of a scenario under one wind field.
``build_database`` generates successive wind snapshots with the influence model (eq. 1, eq. 7),
plans each with A* (in worker processes, or on a Dask cluster: ``dask=SCHEDULER_ADDRESS``) and
stores the scenario and its paths as one row of Table 1. A snapshot already stored for the mission (the same speeds) is skipped unless
``force``, so running the build twice does not store everything twice; a snapshot in which
some UAV has no feasible path is skipped and said why.
"""

from __future__ import annotations

import functools
import multiprocessing
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.astar import NoPathError, UavPath, plan_all
from planner.database import Store
from planner.scenario import Scenario, load_scenario, parse_scenario
from planner.service import PlanningService, UavPlan, mission_key
from planner.wind import scenarios as wind_scenarios


def plan_scenario(scenario: Scenario, wind: np.ndarray) -> list[UavPath]:
    """Fresh A* (Algorithm 1) for every UAV, C_free built once per radius."""
    planning = scenario.planning
    return plan_all(
        scenario.world.free_spaces(wind), scenario.uavs, planning.epsilon, planning.heuristic, planning.shortcut, planning.search
    )


@dataclass
class BuildReport:
    """What one offline build did."""

    generated: int = 0
    stored: int = 0
    stored_indices: list[int] = field(default_factory=list)  # which snapshots of the sequence were stored
    already_stored: int = 0  # snapshots the store held for this mission already (skipped unless forced)
    infeasible: list[str] = field(default_factory=list)  # "scenario k: why", one per snapshot without a path for some UAV
    workers: int = 1  # local processes (0: the searches ran on a Dask cluster)
    seconds: float = 0.0
    plans_in_store: int = 0


_WORKER_SCENARIO: Scenario | None = None


def _init_worker(path: str) -> None:
    global _WORKER_SCENARIO
    _WORKER_SCENARIO = load_scenario(path)


def _plan_snapshot(job: tuple[int, np.ndarray]) -> tuple[int, list[UavPlan] | str, float]:
    index, wind = job
    began = time.perf_counter()
    try:
        plans = plan_scenario(_WORKER_SCENARIO, wind)
    except NoPathError as exc:
        return index, str(exc), time.perf_counter() - began
    return index, [UavPlan(p.uav_id, p.path.waypoints, p.path.length, "astar") for p in plans], time.perf_counter() - began


@functools.lru_cache(maxsize=4)
def _scenario_from_text(text: str, name: str) -> Scenario:
    """A scenario parsed on a Dask worker from the file's text (the worker need not see the file)."""
    return parse_scenario(tomllib.loads(text), Path(name))


def plan_snapshot_remote(text: str, name: str, job: tuple[int, np.ndarray]) -> tuple[int, list[UavPlan] | str, float]:
    """`_plan_snapshot` for a Dask task: the scenario comes as its text."""
    global _WORKER_SCENARIO
    _WORKER_SCENARIO = _scenario_from_text(text, name)
    return _plan_snapshot(job)


def _dask_results(address: str, scenario: Scenario, jobs: list) -> Iterator:
    """The jobs' results from the Dask cluster at `address`, as they complete."""
    from distributed import Client, as_completed

    text = scenario.path.read_text()
    with Client(address) as client:
        futures = client.map(plan_snapshot_remote, [text] * len(jobs), [scenario.path.name] * len(jobs), jobs, pure=False)
        for _, result in as_completed(futures, with_results=True):
            yield result


def stored_snapshots(store: Store, scenario: Scenario) -> set[bytes]:
    """The wind fields (as raw float64 bytes) the store already holds plans for, for this mission."""
    mission = store.find_mission(mission_key(scenario)[0])
    if mission is None:
        return set()
    return {np.asarray(speeds, dtype=float).tobytes() for _, _, _, speeds in store.plans_after(mission)}


def build_database(scenario: Scenario, store: Store, count: int = 100, wind_seed: int | None = None, workers: int = 1,
                   force: bool = False, progress: Callable[[Iterable], Iterable] = lambda it: it,
                   dask: str | None = None) -> BuildReport:
    """Offline phase: `count` wind snapshots, A* for every UAV in each, stored; `progress` wraps the results
    (e.g. with tqdm). The scenario must come from a file (workers reload it from ``scenario.path``; Dask
    workers get its text). With `dask` (a scheduler's address) the searches run on that cluster and this
    process only stores what comes back."""
    began = time.perf_counter()
    speeds = wind_scenarios(scenario.wind, scenario.regions, count, wind_seed)
    report = BuildReport(generated=len(speeds))
    known = set() if force else stored_snapshots(store, scenario)
    jobs = [(i, s) for i, s in enumerate(speeds) if s.tobytes() not in known]
    report.already_stored = len(speeds) - len(jobs)
    report.workers = max(1, min(workers, len(jobs))) if dask is None else 0
    pool = multiprocessing.get_context("fork").Pool(report.workers, _init_worker, (str(scenario.path),)) if report.workers > 1 else None
    if pool is None and dask is None:
        _init_worker(str(scenario.path))
    try:
        service = PlanningService(store)
        if dask is not None:
            results = _dask_results(dask, scenario, jobs)
        else:
            results = pool.imap(_plan_snapshot, jobs) if pool else map(_plan_snapshot, jobs)
        for index, outcome, seconds in progress(results):
            if isinstance(outcome, str):
                report.infeasible.append(f"scenario {index}: {outcome}")
                continue
            service.insert(scenario, speeds[index], outcome, seconds)
            report.stored += 1
            report.stored_indices.append(index)
    finally:
        if pool:
            pool.terminate()
    report.plans_in_store = store.stats()["plans"]
    report.seconds = time.perf_counter() - began
    return report
