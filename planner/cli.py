"""`planner` command line: plan a scenario with A*, generate wind scenarios.

Exit status: 0 done, 2 bad input (scenario file, arguments), 3 no feasible path, 1 other errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from planner.astar import NoPathError, UavPath, plan_all
from planner.scenario import Scenario, ScenarioError, load_scenario
from planner.wind import scenarios as wind_scenarios

EXIT_BAD_INPUT = 2
EXIT_NO_PATH = 3


class CliError(Exception):
    """A user-facing error: printed without a traceback, with its exit status."""

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def plan_scenario(scenario: Scenario, wind: np.ndarray) -> list[UavPath]:
    world = scenario.world
    planning = scenario.planning
    return plan_all(
        lambda radius: world.free_space(wind, radius), scenario.uavs, planning.epsilon, planning.heuristic, planning.shortcut, planning.search
    )


def _plan_json(plans: list[UavPath], seconds: float) -> dict:
    return {
        "uavs": [
            {
                "id": p.uav_id,
                "waypoints": np.round(p.path.waypoints, 3).tolist(),
                "length_m": round(p.path.length, 3),
                "grid_length_m": round(p.raw.length, 3),
                "expanded_cells": p.raw.expanded,
                "seconds": round(p.seconds, 6),
            }
            for p in plans
        ],
        "seconds": round(seconds, 6),
    }


def cmd_plan(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    wind = scenario.current_wind(args.wind_seed)
    began = time.perf_counter()
    plans = plan_scenario(scenario, wind)
    seconds = time.perf_counter() - began
    if args.json:
        print(json.dumps(_plan_json(plans, seconds)))
    else:
        strong = len(scenario.world.strong_regions(wind))
        print(f"{scenario.name}: {len(plans)} UAVs, {strong} of {len(wind)} wind regions above zeta = {scenario.wind.zeta:g} m/s")
        print(f"{'UAV':>4} {'waypoints':>10} {'length m':>10} {'grid m':>10} {'expanded':>10} {'ms':>8}")
        for p in plans:
            print(f"{p.uav_id:>4} {len(p.path.waypoints):>10} {p.path.length:>10.1f} {p.raw.length:>10.1f} {p.raw.expanded:>10} {p.seconds * 1e3:>8.1f}")
        print(f"planned in {seconds:.3f} s")
    if args.plot:
        from planner.plots import save_panels

        out = save_panels(args.plot, scenario, [(f"{scenario.name}: A* paths", wind, {p.uav_id: p.path.waypoints for p in plans})])
        print(f"plot written to {out}", file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_wind(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    speeds = wind_scenarios(scenario.wind, scenario.regions, args.count, args.wind_seed)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        np.save(out / "wind.npy", speeds)
        meta = {
            "scenario": str(scenario.path),
            "rows": scenario.wind.rows,
            "cols": scenario.wind.cols,
            "bounds": list(scenario.bounds),
            "seed": scenario.wind.seed if args.wind_seed is None else args.wind_seed,
            "count": args.count,
            "speeds": speeds.tolist(),
        }
        (out / "wind.json").write_text(json.dumps(meta))
    except OSError as exc:
        raise CliError(f"cannot write to {out}: {exc}") from None
    from planner.plots import save_panels

    picture = save_panels(out / "wind_0.png", scenario, [(f"{scenario.name}: wind scenario 0", speeds[0], {})])
    print(f"{args.count} wind scenarios ({scenario.wind.rows} x {scenario.wind.cols} regions) written to {out / 'wind.npy'} and {out / 'wind.json'}; picture {picture}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planner", description="Data-driven multi-UAV path planning (A*, wind scenarios).")
    sub = parser.add_subparsers(dest="command", required=True)

    plan = sub.add_parser("plan", help="plan every UAV of a scenario with A* (Algorithm 1)")
    plan.add_argument("scenario", help="scenario TOML file")
    plan.add_argument("--wind-seed", type=_non_negative_int, default=None, help="seed of the wind scenario (default: the file's)")
    plan.add_argument("--json", action="store_true", help="print the plan as JSON")
    plan.add_argument("--plot", metavar="FILE.png", help="draw wind, obstacles and paths (like the paper's Figure 3)")
    plan.set_defaults(func=cmd_plan)

    wind = sub.add_parser("wind", help="generate successive wind scenarios with the influence model")
    wind.add_argument("scenario", help="scenario TOML file")
    wind.add_argument("--count", type=_positive_int, default=100, help="number of snapshots (default 100)")
    wind.add_argument("--out", required=True, help="output directory")
    wind.add_argument("--wind-seed", type=_non_negative_int, default=None)
    wind.set_defaults(func=cmd_wind)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except NoPathError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_NO_PATH
    except CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.status
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
