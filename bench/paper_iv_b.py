"""Paper IV.B reproduced: online query + tuning against fresh A* (issue: data-driven planning).

Builds the 100-scenario database of IV.A for scenarios/paper.toml (successive snapshots of the
wind model, A* paths for the three UAVs) in a temporary SQLite file, then runs the three
experiments of IV.B:
  1. a new scenario very similar to a stored one (a few regions changed by one status, none
     crossing zeta): the retrieved paths need no correction;
  2. a scenario quite different from the stored one it retrieves (regions that its paths cross
     raised above zeta): the paths need corrections;
  3. ten random new scenarios (new seeds of the wind model).
For each it prints fresh A* seconds (C_free + Algorithm 1 + shortcut for every UAV, the peer a
user would otherwise run), query + tuning seconds (index refresh, eq. 5 search, load, Algorithm
2), their ratio, and the tuned path length over the fresh optimal length.

Run: python bench/paper_iv_b.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, median_seconds  # noqa: E402

from planner.astar import NoPathError  # noqa: E402
from planner.offline import build_database, plan_scenario  # noqa: E402
from planner.database import open_store  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from planner.service import PlanningService  # noqa: E402
from planner.wind import scenarios  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def similar_to(wind: np.ndarray, zeta: float, rng: np.random.Generator) -> np.ndarray:
    """A few regions one status up or down, none crossing zeta."""
    out = wind.copy()
    for region in rng.choice(len(wind), 8, replace=False):
        step = rng.choice([-1.0, 1.0])
        if (out[region] + step > zeta) == (out[region] > zeta) and 0 <= out[region] + step < 10:
            out[region] += step
    return out


def different_from(wind: np.ndarray, scenario, paths: dict[int, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """Raise above zeta a few regions that the stored paths cross (never a start's or goal's)."""
    out = wind.copy()
    keep = {int(scenario.regions.region_of(*p)) for u in scenario.uavs for p in (u.start, u.goal)}
    crossed = set()
    for points in paths.values():
        for a, b in zip(points, points[1:]):
            for t in np.linspace(0, 1, 50):
                crossed.add(int(scenario.regions.region_of(*(a + t * (b - a)))))
    candidates = sorted(crossed - keep)
    for region in rng.choice(candidates, min(4, len(candidates)), replace=False):
        out[region] = 9.0
    return out


def random_new(scenario, rng: np.random.Generator) -> np.ndarray:
    seed = int(rng.integers(10_000, 10**9))
    steps = int(rng.integers(1, 100))
    return scenarios(scenario.wind, scenario.regions, steps, seed)[-1]


def measure(service: PlanningService, scenario, wind: np.ndarray, repeats: int) -> dict:
    fresh_s, fresh = median_seconds(lambda: plan_scenario(scenario, wind), repeats)
    tuned_s, result = median_seconds(lambda: service.plan(scenario, wind, insert=False), repeats)
    fresh_length = sum(p.path.length for p in fresh)
    tuned_length = sum(u.length for u in result.uavs)
    return {
        "fresh_s": fresh_s,
        "tuned_s": tuned_s,
        "ratio": fresh_s / tuned_s,
        "length_ratio": tuned_length / fresh_length,
        "repaired": sum(u.repaired for u in result.uavs),
        "fallback": sum(u.method == "astar" for u in result.uavs),
        "distance": result.match.distance if result.match else float("nan"),
    }


def row(label: str, m: dict) -> str:
    return (f"{label:<28} {m['fresh_s'] * 1e3:>9.2f} {m['tuned_s'] * 1e3:>10.2f} {m['ratio']:>7.1f}x "
            f"{m['length_ratio']:>9.4f} {m['repaired']:>9} {m['fallback']:>9} {m['distance']:>9.3f}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--count", type=int, default=100)
    args = parser.parse_args()
    scenario = load_scenario(ROOT / "scenarios" / "paper.toml")
    rng = np.random.default_rng(2024)
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp, open_store(Path(tmp) / "history.sqlite") as store:
        service = PlanningService(store)
        built = build_database(scenario, store, args.count)
        stored = scenarios(scenario.wind, scenario.regions, args.count)[sorted(built.stored_indices)]
        print(f"database: {len(stored)} of {args.count} snapshots of {scenario.path.name} with A* paths for {len(scenario.uavs)} UAVs "
              f"(beta = {scenario.planning.beta:g} m, {scenario.world.grid.nx * scenario.world.grid.ny} cells)")
        plan_scenario(scenario, stored[0])  # load every compiled kernel before timing
        service.plan(scenario, stored[0], insert=False)
        print(f"{'experiment':<28} {'fresh ms':>9} {'query+tune':>10} {'ratio':>8} {'len/fresh':>9} {'repaired':>9} {'fallback':>9} {'distance':>9}")

        base = stored[len(stored) // 2]
        print(row("1 very similar", measure(service, scenario, similar_to(base, scenario.wind.zeta, rng), args.repeats)))
        retrieved = service.plan(scenario, base, insert=False).retrieved_paths
        print(row("2 quite different", measure(service, scenario, different_from(base, scenario, retrieved, rng), args.repeats)))
        results = []
        while len(results) < 10:
            wind = random_new(scenario, rng)
            try:
                plan_scenario(scenario, wind)
            except NoPathError:
                continue  # IV.B's scenarios are feasible ones
            results.append(measure(service, scenario, wind, args.repeats))
            print(row(f"3 random new #{len(results)}", results[-1]))
        mean = {k: statistics.fmean(r[k] for r in results) for k in results[0]}
        mean["ratio"] = mean["fresh_s"] / mean["tuned_s"]
        print(row("3 mean of 10 random", mean))
    print("targets: query + tuning on average >= 10x faster than fresh A* over the 10 random scenarios, "
          "tuned length within 5% of fresh; the paper reports 183 s fresh A*, 4 s / 30 s / 34 s query + tuning")


if __name__ == "__main__":
    main()
