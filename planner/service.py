"""The planning service: the online phase of paper III.B (Figure 1) over the historical database.

``plan(scenario, wind)`` = query (eq. 5: the stored plan of this mission whose wind scenario is
nearest under the multiresolution distance) -> tune (Algorithm 2) -> insert (the corrected
paths and the current scenario go back into the store), falling back to fresh A* (Algorithm 1)
for a mission the store has never seen or a UAV whose retrieved path cannot be repaired. Each
UAV's provenance and the phase timings come back with the paths.

A plan is reused only for the same mission: the same world (bounds, grid, regions, zeta,
obstacles) and, per UAV, the same start and goal cells at the mission's beta and the same radius.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, is_dataclass

import numpy as np

from planner.astar import NoPathError, astar, shortcut
from planner.database import PathRecord, PlanRecord, Store, StoreError
from planner.geometry import nearest_on_segments, polyline_length
from planner.scenario import Scenario
from planner.similarity import Match, SimilarityIndex, SimilarityParams
from planner.tuning import tune_path
from planner.world import Raster


DETOUR_LIMIT = 1.25  # a mid-flight tuned path longer than this many straight lines is checked against A*
_POOL: tuple[int, ThreadPoolExecutor] | None = None  # (the pid that made it: a forked child makes its own, pool)


def parallel_map(function, items) -> list:
    """`function` over `items` in threads, one per core, in order (the grid searches release the GIL)."""
    global _POOL
    items = list(items)
    if len(items) < 2 or (os.cpu_count() or 1) < 2:
        return [function(item) for item in items]
    if _POOL is None or _POOL[0] != os.getpid():
        _POOL = (os.getpid(), ThreadPoolExecutor(max_workers=os.cpu_count(), thread_name_prefix="planner"))
    return list(_POOL[1].map(function, items))


@dataclass(frozen=True)
class UavPlan:
    uav_id: int
    waypoints: np.ndarray
    length: float
    method: str  # "tuned" (from a stored plan) or "astar" (planned fresh)
    repaired: int = 0
    retrieved_plan: int | None = None
    distance: float | None = None
    fresh_reason: str = ""


@dataclass
class PlanResult:
    uavs: list[UavPlan]
    match: Match | None
    retrieved_speeds: np.ndarray | None
    retrieved_paths: dict[int, np.ndarray]
    plan_id: int | None
    timings: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "retrieved": None if self.match is None else {"plan_id": self.match.id, "distance": round(self.match.distance, 6)},
            "plan_id": self.plan_id,
            "uavs": [
                {
                    "id": u.uav_id,
                    "method": u.method,
                    "waypoints": np.round(u.waypoints, 3).tolist(),
                    "length_m": round(u.length, 3),
                    "repaired_segments": u.repaired,
                    "retrieved_plan": u.retrieved_plan,
                    "distance": None if u.distance is None else round(u.distance, 6),
                    "fresh_reason": u.fresh_reason,
                }
                for u in self.uavs
            ],
            "timings": {k: round(v, 6) for k, v in self.timings.items()},
        }


def _obstacle_signature(obstacle: object) -> str:
    if isinstance(obstacle, Raster):
        digest = hashlib.sha256(np.packbits(obstacle.occupied).tobytes() + str(obstacle.occupied.shape).encode()).hexdigest()
        return f"Raster({digest}, {obstacle.bounds})"
    return repr(asdict(obstacle)) if is_dataclass(obstacle) else repr(obstacle)


def mission_key(scenario: Scenario) -> tuple[str, dict]:
    """A key equal for missions whose stored paths can be reused, and a readable description."""
    grid = scenario.world.grid
    uavs = [[u.id, list(grid.cell_of(*u.start)), list(grid.cell_of(*u.goal)), u.radius] for u in scenario.uavs]
    identity = {
        "bounds": list(scenario.bounds),
        "beta": scenario.planning.beta,
        "regions": [scenario.wind.rows, scenario.wind.cols],
        "zeta": scenario.wind.zeta,
        "obstacles": sorted(_obstacle_signature(o) for o in scenario.obstacles),
        "uavs": uavs,
    }
    key = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()
    description = {
        "name": scenario.name,
        "beta": scenario.planning.beta,
        "uavs": [{"id": u.id, "start": list(u.start), "goal": list(u.goal), "radius": u.radius} for u in scenario.uavs],
    }
    return key, description


class PlanningService:
    """Query -> tune -> insert over a store; keeps one similarity index per mission, current on insert."""

    def __init__(self, store: Store, params: SimilarityParams = SimilarityParams()) -> None:
        self.store = store
        self.params = params
        self._indexes: dict[int, tuple[SimilarityIndex, int]] = {}  # mission id -> (index, last plan id)
        self._plans: OrderedDict[int, PlanRecord] = OrderedDict()  # stored plans never change: a small LRU of loaded ones
        self._keys: dict[int, tuple[weakref.ref, tuple[str, dict]]] = {}  # id(scenario) -> (its weak reference, mission key)
        SimilarityIndex.warm_up()

    def mission_key(self, scenario: Scenario) -> tuple[str, dict]:
        """mission_key(scenario), computed once per scenario object."""
        cached = self._keys.get(id(scenario))
        if cached is not None and cached[0]() is scenario:
            return cached[1]
        key = mission_key(scenario)
        self._keys[id(scenario)] = (weakref.ref(scenario), key)
        return key

    def load_plan(self, plan_id: int) -> PlanRecord:
        record = self._plans.get(plan_id)
        if record is None:
            record = self._plans[plan_id] = self.store.load_plan(plan_id)
            if len(self._plans) > 256:
                self._plans.popitem(last=False)
        else:
            self._plans.move_to_end(plan_id)
        return record

    def index(self, mission_id: int, rows: int, cols: int) -> SimilarityIndex:
        """The mission's index, brought up to date with plans stored since (by anyone)."""
        index, last = self._indexes.get(mission_id, (None, 0))
        if index is None:
            index = SimilarityIndex(rows, cols, self.params)
            index.reserve(self.store.count_plans(mission_id, rows, cols))
        for ids, speeds in self.store.scenario_batches(mission_id, rows, cols, last):
            index.add(ids, speeds)
            last = int(ids[-1])
        self._indexes[mission_id] = (index, last)
        return index

    def query(self, scenario: Scenario, wind: np.ndarray) -> tuple[int | None, Match | None]:
        key, _ = self.mission_key(scenario)
        mission_id = self.store.find_mission(key)
        if mission_id is None:
            return None, None
        return mission_id, self.index(mission_id, scenario.wind.rows, scenario.wind.cols).nearest(wind)

    def delete(self, plan_id: int) -> bool:
        """Take a plan out of the store (``Store.delete_plan``) and out of this service's indexes."""
        self._plans.pop(plan_id, None)
        self._indexes.clear()  # rebuilt on the next query
        return self.store.delete_plan(plan_id)

    def retrieve(self, scenario: Scenario, wind: np.ndarray) -> tuple[Match | None, PlanRecord | None]:
        """The nearest stored plan (eq. 5) and its record. A plan taken out of the store since the index
        was built (``Store.delete_plan``) rebuilds the mission's index, once."""
        for attempt in range(2):
            mission_id, match = self.query(scenario, wind)
            if match is None:
                return None, None
            try:
                return match, self.load_plan(match.id)
            except StoreError:
                if attempt:
                    raise
                self._indexes.pop(mission_id, None)
                self._plans.clear()
        return None, None

    def plan(self, scenario: Scenario, wind: np.ndarray, insert: bool = True) -> PlanResult:
        began = time.perf_counter()
        wind = np.asarray(wind, dtype=float)
        match, record = self.retrieve(scenario, wind)
        timings = {"query_s": time.perf_counter() - began}

        space_for = scenario.world.free_spaces(wind)
        for radius in {u.radius for u in scenario.uavs}:
            space_for(radius)  # built once, before the UAVs are planned side by side
        t0 = time.perf_counter()
        results = parallel_map(lambda uav: self._plan_uav(scenario, uav, record, match, space_for), scenario.uavs)
        uavs = [plan for plan, _, _ in results]
        # tuning_s and fresh_s add up the UAVs' own times (they run side by side); uavs_s is the phase's wall time
        timings.update(tuning_s=sum(t for _, t, _ in results), fresh_s=sum(f for _, _, f in results), uavs_s=time.perf_counter() - t0)

        plan_id = None
        if insert:
            t0 = time.perf_counter()
            plan_id = self.insert(scenario, wind, uavs, time.perf_counter() - began, record.id if record else None, match)
            timings["insert_s"] = time.perf_counter() - t0
        timings["total_s"] = time.perf_counter() - began
        retrieved_paths = {} if record is None else {u: p.waypoints for u, p in record.paths.items()}
        return PlanResult(uavs, match, None if record is None else record.speeds, retrieved_paths, plan_id, timings)

    @staticmethod
    def _plan_uav(scenario: Scenario, uav, record: PlanRecord | None, match: Match | None, space_for) -> tuple[UavPlan, float, float]:
        """One UAV of ``plan``: its retrieved path tuned, else fresh A*; (plan, tuning s, fresh s)."""
        planning = scenario.planning
        reason, tuning_s = "the store has no plan for this mission" if record is None else "", 0.0
        if record is not None and uav.id in record.paths:
            t0 = time.perf_counter()
            try:
                tuned = tune_path(space_for(uav.radius), record.paths[uav.id].waypoints, uav.start, uav.goal, uav.id,
                                  planning.epsilon, planning.heuristic, planning.shortcut, planning.search)
                plan = UavPlan(uav.id, tuned.path.waypoints, tuned.path.length, "tuned", tuned.repaired, record.id, match.distance)
                return plan, time.perf_counter() - t0, 0.0
            except NoPathError as exc:
                reason = f"tuning found no safe continuation ({exc.reason})"
            tuning_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        space = space_for(uav.radius)
        path = astar(space, uav.start, uav.goal, planning.epsilon, planning.heuristic, uav_id=uav.id, search=planning.search)
        if planning.shortcut:
            path = shortcut(space, path)
        return UavPlan(uav.id, path.waypoints, path.length, "astar", fresh_reason=reason), tuning_s, time.perf_counter() - t0

    def replan(self, scenario: Scenario, wind: np.ndarray, positions: dict[int, tuple[float, float]],
               retrieve: bool = True, on_plan: Callable[[int, UavPlan | NoPathError], None] | None = None,
               ) -> dict[int, UavPlan | NoPathError]:
        """Mid-flight plans from where UAVs are to their goals under new wind (the online phase in flight).

        One query (eq. 5) finds the stored plan of this mission whose wind is nearest; each UAV's
        stored path is taken from its point nearest the UAV and tuned (Algorithm 2) from the UAV's
        position, else planned fresh with A* from there. A UAV whose position has left C_free first
        flies to the nearest free point. A UAV with no way on gets its ``NoPathError`` back.
        ``retrieve=False`` plans every UAV fresh with A* (what the database saves, measured).
        ``on_plan(uav_id, plan)`` is called with each UAV's answer as soon as it is ready, from the
        planning thread (a station starts that UAV's upload while the others are still planned).
        """
        wind = np.asarray(wind, dtype=float)
        match, record, store_failed = None, None, ""
        if retrieve:
            try:
                match, record = self.retrieve(scenario, wind)
            except StoreError as exc:  # the store turned corrupt, read-only or unreachable: fresh A* for every UAV
                store_failed = f"the store failed ({str(exc)[:160]}): fresh A*"
        space_for = scenario.world.free_spaces(wind)
        for radius in {scenario.uav(uav_id).radius for uav_id in positions}:
            space_for(radius)  # built once, before the UAVs are planned side by side
        items = list(positions.items())

        def one(item: tuple[int, tuple[float, float]]) -> UavPlan | NoPathError:
            plan = self._replan_uav(scenario, item[0], item[1], record, match, space_for)
            if store_failed and isinstance(plan, UavPlan):
                plan = dataclasses.replace(plan, fresh_reason=store_failed)
            if on_plan is not None:
                on_plan(item[0], plan)
            return plan

        plans = parallel_map(one, items)
        return {uav_id: plan for (uav_id, _), plan in zip(items, plans)}

    @staticmethod
    def _replan_uav(scenario: Scenario, uav_id: int, position, record: PlanRecord | None, match: Match | None,
                    space_for) -> UavPlan | NoPathError:
        """One UAV of ``replan``."""
        planning = scenario.planning
        uav = scenario.uav(uav_id)
        space = space_for(uav.radius)
        here = np.asarray(position, dtype=float)
        start, prefix = here, np.zeros((0, 2))
        if not space.point_is_free(*here):
            escape = space.nearest_free(*here)
            if escape is None:
                return NoPathError(uav_id, "no cell of the world is free")
            start, prefix = np.array(escape), here[None, :]
        stored = record.paths[uav_id].waypoints if record is not None and uav_id in record.paths else None
        reason = "the store has no plan for this mission" if stored is None else ""
        plan = None
        if stored is not None:
            nearest = int(np.argmin(nearest_on_segments(start, stored[:-1], stored[1:])[1])) if len(stored) > 1 else 0
            try:
                tuned = tune_path(space, np.vstack([start, stored[nearest + 1:]]), tuple(start), uav.goal, uav_id,
                                  planning.epsilon, planning.heuristic, planning.shortcut, planning.search)
                plan = UavPlan(uav_id, np.vstack([prefix, tuned.path.waypoints]), 0.0, "tuned", tuned.repaired, record.id, match.distance)
            except NoPathError as exc:
                reason = f"tuning found no safe continuation ({exc.reason})"
        straight = float(np.hypot(*(np.asarray(uav.goal) - start)))
        if plan is not None and polyline_length(plan.waypoints[len(prefix):]) > DETOUR_LIMIT * straight:
            reason = f"the tuned path was over {DETOUR_LIMIT:g}x the straight line: A* as well, the shorter kept"
        if plan is None or reason:
            try:
                path = astar(space, tuple(start), uav.goal, planning.epsilon, planning.heuristic, uav_id=uav_id, search=planning.search)
            except NoPathError as exc:
                return plan if plan is not None else exc
            if planning.shortcut:
                path = shortcut(space, path)
            if plan is None or path.length < polyline_length(plan.waypoints[len(prefix):]):
                plan = UavPlan(uav_id, np.vstack([prefix, path.waypoints]), 0.0, "astar", fresh_reason=reason)
        return dataclasses.replace(plan, length=polyline_length(plan.waypoints))

    def insert(
        self, scenario: Scenario, wind: np.ndarray, uavs: list[UavPlan], seconds: float,
        tuned_from: int | None = None, match: Match | None = None,
    ) -> int:
        key, description = self.mission_key(scenario)
        mission_id = self.store.mission_id(key, description)
        paths = [PathRecord(u.uav_id, u.waypoints, u.length, u.method, u.repaired) for u in uavs]
        any_tuned = any(u.method == "tuned" for u in uavs)
        _, plan_id = self.store.insert_plan(
            mission_id, scenario.wind.rows, scenario.wind.cols, wind, paths, seconds,
            tuned_from if any_tuned else None, match.distance if (match and any_tuned) else None,
        )
        return plan_id
