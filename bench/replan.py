"""Replanning in flight: forecast arrival to every affected mission accepted (issue: wind that changes).

The real system: a `sim-vehicles` fleet (its own process, MAVLink on loopback UDP, zenoh), the
ground station connected to it with the missions uploaded and the UAVs flying, and the station's
replanner answering forecasts of new wind. Each forecast is answered twice from the same UAV
positions, the affected UAVs being the same: with the database (query eq. 5, Algorithm 2 on the
retrieved path from the UAV's position; the project) and with fresh A* from the position for
every affected UAV (the peer: what a station without the database runs). Each answer is timed
from the forecast reaching the replanner to the last affected UAV's new mission uploaded, read
back and its current item set. The forecasts are successive snapshots of the influence model
(eq. 1, the flight's own timeline) with one region on some UAV's remaining path raised above zeta,
so that every forecast affects at least one UAV. Each UAV's upload begins as soon as its plan is
ready, so the planning is also timed alone (the planning service only, the same positions), with
nothing uploaded beside it, before the answers (whose plans are stored for the forecast's wind).

The cases: 3 UAVs (scenarios/paper-dynamic.toml, its 100-snapshot database), and 100 UAVs with
random missions and a 30-snapshot database in a generated world of the paper's kind (1 km) and in
generated cities (`planner scenario generate`, 3 km and 5 km: the large-scale case, where fresh
A* is dear and a repair stays local). The paper reports 4-34 s to plan for new wind (IV.B).

Run: python bench/replan.py [--forecasts N] [--uavs 100] [--city 3000 5000] [--cases paper,world,city]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from gcs.monitor import Monitor  # noqa: E402
from gcs.replanning import Replanner  # noqa: E402
from gcs.sitl import SpawnedFleet  # noqa: E402
from gcs.station import GroundStation, StationOptions  # noqa: E402
from planner.database import open_store  # noqa: E402
from planner.offline import build_database  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from planner.service import PlanningService  # noqa: E402
from planner.wind import WindTimeline  # noqa: E402
from utm_protocol.messages import Forecast  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


class PositionsOnly(Monitor):
    """The monitor without separation and clearance bookkeeping (quadratic in the UAVs): the
    benchmark needs only where each UAV is and what it flies."""

    def _separations(self, s) -> None:
        pass

    def _clearances(self, record, s) -> None:
        pass


def generated_scenario(out: Path, count: int, size: float, seed: int) -> Path:
    """The paper's kind of world, `size` metres square with regions of 100 m and its wind model, with
    `count` random missions between free points (no dynamic obstacle)."""
    regions = int(size // 100)
    text = (ROOT / "scenarios" / "paper.toml").read_text().split("# max_speed:")[0]
    text = text.replace('name = "paper-iv"', f'name = "generated-{count}-uavs-{size:g}-m"')
    text = text.replace("bounds = [0.0, 1000.0, 0.0, 1000.0]", f"bounds = [0.0, {size:.1f}, 0.0, {size:.1f}]")
    text = text.replace("rows = 10 ", f"rows = {regions} ").replace("cols = 10\n", f"cols = {regions}\n")
    path = out / f"generated-{count}.toml"
    path.write_text(text + "\n[[uav]]\nid = 1\nstart = [1.0, 1.0]\ngoal = [2.0, 2.0]\n")  # a world to find free points in
    probe = load_scenario(path)
    space = probe.world.free_space(probe.current_wind(), 0.6)
    rng = np.random.default_rng(seed)
    points: list[np.ndarray] = []
    while len(points) < 2 * count:
        p = rng.uniform(30.0, size - 30.0, 2)
        if space.point_is_free(*p) and all(np.hypot(*(p - q)) > 30.0 for q in points):
            points.append(p)
    for i in range(count):
        (sx, sy), (gx, gy) = points[2 * i], points[2 * i + 1]
        text += f"\n[[uav]]\nid = {i + 1}\nstart = [{sx:.1f}, {sy:.1f}]\ngoal = [{gx:.1f}, {gy:.1f}]\nradius = 0.6\nmax_speed = 5.0\n"
    path.write_text(text)
    return path


def generated_city(out: Path, count: int, size: float, seed: int) -> Path:
    """The project's large-scale world (`planner scenario generate`): a city of `size` metres on a street
    grid, regions of 100 m, the paper's wind model, `count` random missions between free points."""
    from planner.generate import CitySpec, generate, to_toml

    path = out / f"city-{size:g}-{count}.toml"
    path.write_text(to_toml(generate(CitySpec(size=size, regions=int(size // 100), uavs=count, seed=seed))))
    return path


def static_copy(path: Path, out: Path) -> Path:
    """The scenario with its wind held still in the fleet: the benchmark sends the forecasts itself."""
    lines = [line for line in path.read_text().splitlines() if not line.startswith(("update_period_s", "forecast_lead_s"))]
    copy = out / path.name
    copy.write_text("\n".join(lines) + "\n")
    return copy


def blocking(scenario, replanner: Replanner, speeds: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """`speeds` with one region on a random UAV's remaining path raised above zeta (not where it is, not its goal)."""
    out = speeds.copy()
    regions = scenario.regions
    for uav_id in rng.permutation(sorted(replanner.monitor.uavs)):
        position = replanner.monitor.position(int(uav_id))
        if position is None:
            continue
        remaining = replanner.remaining(int(uav_id), position)
        samples = np.vstack([np.linspace(a, b, 20) for a, b in zip(remaining[:-1], remaining[1:])])
        banned = {regions.region_index(*position), regions.region_index(*scenario.uav(int(uav_id)).goal)}
        crossed = [r for r in dict.fromkeys(regions.region_index(*p) for p in samples) if r not in banned]
        if crossed:
            out[crossed[len(crossed) // 2]] = scenario.wind.zeta + 2.0
            return out
    return out


def run_case(scenario_path: Path, snapshots: int, forecasts: int, work: Path, seed: int = 7) -> dict:
    scenario = load_scenario(scenario_path)
    db = str(work / f"{scenario.name}.sqlite")
    with open_store(db) as store:
        build_database(scenario, store, snapshots, workers=os.cpu_count() or 1)
    fleet = SpawnedFleet(scenario.path, 1.0, count=len(scenario.uavs), avoider="straight", extra=["--no-obstacles", "--workers", "1"]).start()
    options = StationOptions(db=db, gcs_port=fleet.gcs_port, zenoh_connect=[fleet.zenoh], out=work / scenario.name, live=False,
                             heartbeat_timeout=60.0)
    station = GroundStation(scenario, options, say=lambda _: None)
    try:
        station.connect()
        wind, _ = station.current_wind()
        paths = {u.uav_id: u.waypoints for u in station.plan(wind).uavs}
        station.upload(paths)
        station.monitor = monitor = PositionsOnly(scenario, paths, station.client, wind)
        station.start()
        deadline = time.time() + 60
        while time.time() < deadline and not all(r.started is not None for r in monitor.uavs.values()):
            time.sleep(0.05)
        timeline = WindTimeline(dataclasses.replace(scenario.wind, update_period_s=30.0), scenario.regions)
        rng = np.random.default_rng(seed)
        rows = []
        with open_store(db) as store:
            replanner = Replanner(scenario, station.client, monitor, PlanningService(store), 0, say=lambda _: None)
            first = {u: tuple(monitor.position(u)) for u in list(monitor.uavs)[:1]}
            for retrieve in (True, False):  # compile the search kernels and load the index before timing
                replanner.service.replan(scenario, timeline.speeds, first, retrieve)
            seq = 0
            for _ in range(forecasts):
                speeds = blocking(scenario, replanner, timeline.advance(), rng)
                affected = replanner.affected_by(speeds)
                if not affected:
                    continue
                timings, lengths = {}, {}
                positions = {u: tuple(p) for u, p in affected.items()}
                for name, retrieve in (("database", True), ("fresh A*", False)):  # the planning alone, first: no upload beside it,
                    began = time.perf_counter()  # and nothing stored yet for this wind
                    replanner.service.replan(scenario, speeds, positions, retrieve)
                    timings[name + " planning alone"] = time.perf_counter() - began
                replanner.service._plans.clear()  # the answer loads its stored plan again
                for name, retrieve in (("database", True), ("fresh A*", False)):
                    seq += 1
                    replanner.retrieve = retrieve
                    before = len(replanner.records)
                    began = time.perf_counter()
                    replanner.answer(Forecast(scenario.name, scenario.bounds, scenario.wind.rows, scenario.wind.cols,
                                              scenario.wind.zeta, speeds, seq, monitor.sim_time + 30.0), began, affected)
                    timings[name] = replanner.last_accepted_at - began
                    timings[name + " planning"] = replanner.last_planning_s
                    lengths[name] = {r.uav: r.length_m for r in replanner.records[before:] if r.length_m}
                both = [u for u in lengths["database"] if u in lengths["fresh A*"]]
                rows.append({"affected": len(affected), **timings,
                             "length_ratio": [lengths["database"][u] / lengths["fresh A*"][u] for u in both]})
            sources = [r.source for r in replanner.records]
    finally:
        station.close()
        fleet.stop()
    return {"name": scenario.name, "uavs": len(scenario.uavs), "rows": rows, "sources": sources}


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def show(case: dict) -> None:
    rows = case["rows"]
    db = [r["database"] for r in rows]
    fresh = [r["fresh A*"] for r in rows]
    ratios = [x for r in rows for x in r["length_ratio"]]
    affected = [r["affected"] for r in rows]
    print(f"\n{case['name']}: {case['uavs']} UAVs, {len(rows)} forecasts, {statistics.mean(affected):.1f} UAVs affected on average "
          f"(max {max(affected)})")
    print(f"  {'':<28}{'p50 ms':>10}{'p99 ms':>10}")
    print(f"  {'database + tuning (project)':<28}{percentile(db, 50) * 1e3:>10.1f}{percentile(db, 99) * 1e3:>10.1f}")
    print(f"  {'fresh A* (peer)':<28}{percentile(fresh, 50) * 1e3:>10.1f}{percentile(fresh, 99) * 1e3:>10.1f}")
    print(f"  ratio fresh A* / database: p50 {percentile(fresh, 50) / percentile(db, 50):.1f}x, p99 {percentile(fresh, 99) / percentile(db, 99):.1f}x")
    for label, key in (("until every plan is ready, the first uploads beside it", "planning"), ("planning alone, no upload beside it", "planning alone")):
        plan_db, plan_fresh = [r[f"database {key}"] for r in rows], [r[f"fresh A* {key}"] for r in rows]
        print(f"  {label}: p50 {percentile(plan_db, 50) * 1e3:.1f} ms against "
              f"{percentile(plan_fresh, 50) * 1e3:.1f} ms ({percentile(plan_fresh, 50) / percentile(plan_db, 50):.1f}x)")
    if ratios:
        print(f"  replanned length over fresh A*'s: mean {statistics.mean(ratios):.3f}, max {max(ratios):.3f} ({len(ratios)} paths)")
    tuned = sum(s == "database + tuning" for s in case["sources"])
    print(f"  answers: {tuned} tuned from a stored plan, {case['sources'].count('A*')} by A* (the peer's and the database's "
          f"fallbacks), {case['sources'].count('hold')} holds")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--forecasts", type=int, default=20)
    parser.add_argument("--uavs", type=int, default=100)
    parser.add_argument("--world", type=float, default=1000.0, help="side of the generated world (m); regions are 100 m")
    parser.add_argument("--city", type=float, nargs="+", default=[3000.0, 5000.0],
                        help="sides of the generated cities (m), one case each")
    parser.add_argument("--cases", default="paper,world,city", help="which cases to run (comma-separated)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print("paper (IV.B): 4-34 s to plan for new wind")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        cases = args.cases.split(",")
        if "paper" in cases:
            show(run_case(static_copy(ROOT / "scenarios" / "paper-dynamic.toml", work), 100, args.forecasts, work))
        if "world" in cases:
            show(run_case(generated_scenario(work, args.uavs, args.world, seed=3), 30, args.forecasts, work))
        for side in args.city if "city" in cases else []:
            show(run_case(generated_city(work, args.uavs, side, seed=3), 30, args.forecasts, work))


if __name__ == "__main__":
    main()
