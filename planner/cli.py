"""`planner` command line: plan with A*, generate wind scenarios, build and query the database.

Exit statuses: `planner.exits` (0 done, 2 bad input, 3 no feasible path, 4 database problem).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from planner import exits
from planner.astar import UavPath
from planner.database import open_store
from planner.exits import BAD_INPUT, CliError
from planner.offline import build_database, plan_scenario
from planner.outputs import plot_file, say_created, writable_directory
from planner.scenario import Scenario, load_scenario
from planner.service import PlanningService
from planner.similarity import SimilarityParams
from planner.wind import scenarios as wind_scenarios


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
    if args.plot:
        plot_file(args.plot)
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
    out = writable_directory(args.out)
    speeds = wind_scenarios(scenario.wind, scenario.regions, args.count, args.wind_seed)
    try:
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


def cmd_db_build(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    scenario = load_scenario(args.scenario)
    with open_store(args.db) as store:
        say_created(store)
        try:
            done = build_database(scenario, store, args.count, args.wind_seed, args.workers, args.force,
                                  progress=lambda results: tqdm(results, desc="offline A*", unit="scenario", disable=args.quiet),
                                  dask=args.dask)
        except OSError as exc:  # distributed raises OSError (TimeoutError) when no scheduler answers
            raise CliError(f"--dask {args.dask}: no Dask scheduler answered ({exc.__class__.__name__}: {str(exc)[:200]})") from None
        except ImportError:
            raise CliError("--dask needs Dask's distributed scheduler: pip install 'dask[distributed]'") from None
        where = store.url
    workers = f"on the Dask cluster at {args.dask}" if args.dask else f"{done.workers} worker{'s' if done.workers > 1 else ''}"
    print(f"stored {done.stored} of {done.generated} wind scenarios with A* paths for {len(scenario.uavs)} UAVs in {done.seconds:.1f} s "
          f"({workers}); {where} now holds {done.plans_in_store} plans")
    if done.already_stored:
        print(f"skipped {done.already_stored} scenarios already stored for this mission (--force stores them again)")
    if done.infeasible:
        print(f"skipped {len(done.infeasible)} scenarios in which a UAV has no feasible path, e.g.:")
        for line in done.infeasible[:3]:
            print(f"  {line}")
    return 0


def _snapshots_of(data: np.ndarray, rows: int, cols: int, path: str) -> np.ndarray:
    """(N, rows * cols) snapshots from an array shaped (L,), (rows, cols), (N, L) or (N, rows, cols);
    any other shape is a grid that does not match the scenario's, refused rather than reshaped."""
    regions = rows * cols
    shape = data.shape
    if shape in ((regions,), (rows, cols)):
        return data.reshape(1, regions)
    if len(shape) == 2 and shape[1] == regions or len(shape) == 3 and shape[1:] == (rows, cols):
        return data.reshape(len(data), regions)
    raise CliError(f"{path}: a wind grid shaped {'x'.join(map(str, shape)) or 'scalar'} does not match the scenario's "
                   f"{rows} x {cols} regions (give {regions} speeds per snapshot, or rows x cols)", BAD_INPUT)


def load_wind_file(path: str, scenario: Scenario, index: int) -> np.ndarray:
    """Wind speeds from .npy or .json (a list, rows x cols, or `planner wind` output) on the scenario's grid."""
    file = Path(path)
    rows, cols = scenario.wind.rows, scenario.wind.cols
    try:
        if file.suffix.lower() == ".npy":
            data = np.load(file, allow_pickle=False)
        else:
            raw = json.loads(file.read_text())
            if isinstance(raw, dict) and (raw.get("rows"), raw.get("cols")) not in ((None, None), (rows, cols)):
                raise CliError(f"{path}: wind for a {raw.get('rows')} x {raw.get('cols')} grid, but the scenario has "
                               f"{rows} x {cols} regions", BAD_INPUT)
            data = np.asarray(raw["speeds"] if isinstance(raw, dict) else raw, dtype=float)
    except FileNotFoundError:
        raise CliError(f"{path}: no such wind file", BAD_INPUT) from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CliError(f"{path}: cannot read wind speeds ({exc})", BAD_INPUT) from None
    snapshots = _snapshots_of(np.asarray(data, dtype=float), rows, cols, path)
    if not 0 <= index < len(snapshots):
        raise CliError(f"{path}: --wind-index {index} out of range (the file holds {len(snapshots)} scenarios)", BAD_INPUT)
    wind = snapshots[index]
    if not np.all(np.isfinite(wind)) or wind.min() < 0:
        raise CliError(f"{path}: wind speeds must be finite and non-negative", BAD_INPUT)
    return wind


def cmd_db_query(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.plot:
        plot_file(args.plot)
    wind = load_wind_file(args.wind, scenario, args.wind_index) if args.wind else scenario.current_wind(args.wind_seed)
    with open_store(args.db, create=not args.no_insert) as store:
        say_created(store)
        service = PlanningService(store, SimilarityParams(args.alpha, args.z_max))
        result = service.plan(scenario, wind, insert=not args.no_insert)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        if result.match:
            print(f"retrieved plan {result.match.id} at distance {result.match.distance:.3f} "
                  f"({result.match.computed} candidate distances computed)")
        else:
            print("no stored plan for this mission: planned fresh")
        print(f"{'UAV':>4} {'method':>7} {'repaired':>9} {'waypoints':>10} {'length m':>10}  note")
        for u in result.uavs:
            print(f"{u.uav_id:>4} {u.method:>7} {u.repaired:>9} {len(u.waypoints):>10} {u.length:>10.1f}  {u.fresh_reason}")
        t = result.timings
        print(f"query {t['query_s'] * 1e3:.1f} ms, tuning {t['tuning_s'] * 1e3:.1f} ms, fresh A* {t['fresh_s'] * 1e3:.1f} ms, "
              f"insert {t.get('insert_s', 0) * 1e3:.1f} ms, total {t['total_s'] * 1e3:.1f} ms"
              + (f"; stored as plan {result.plan_id}" if result.plan_id else ""))
    if args.plot:
        from planner.plots import save_panels

        corrected = {u.uav_id: u.waypoints for u in result.uavs}
        panels = [("a) current wind scenario", wind, {})]
        if result.retrieved_speeds is not None:
            panels += [("b) retrieved wind scenario", result.retrieved_speeds, {}), ("c) corrected paths", wind, corrected),
                       ("d) retrieved paths", result.retrieved_speeds, result.retrieved_paths)]
        else:
            panels += [("paths planned fresh", wind, corrected)]
        out = save_panels(args.plot, scenario, panels)
        print(f"plot written to {out}", file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_db_stats(args: argparse.Namespace) -> int:
    with open_store(args.db, create=False) as store:
        stats = store.stats()
    if args.json:
        print(json.dumps(stats))
        return 0
    print(f"{stats['url']} (schema version {stats['schema_version']})")
    by = stats["plans_by_method"]
    print(f"  {stats['scenarios']} wind scenarios, {stats['plans']} plans ({by['astar']} fresh A*, {by['tuned']} tuned), {stats['paths']} paths")
    for m in stats["missions"]:
        uavs = ", ".join(f"UAV {u['id']} {u['start']} -> {u['goal']}" for u in m["uavs"])
        print(f"  mission {m['id']} ({m['name']}, beta {m['beta']:g} m): {m['plans']} plans; {uavs}")
    return 0


def cmd_scenario_generate(args: argparse.Namespace) -> int:
    from planner.generate import CitySpec, generate, to_toml

    out = Path(args.out)
    if out.suffix != ".toml":
        raise CliError(f"--out {out}: a scenario file ends in .toml")
    writable_directory(out.parent if str(out.parent) else ".")
    spec = CitySpec(size=args.size, regions=args.regions, uavs=args.uavs, block=args.block, street=args.street,
                    density=args.density, spacing=args.spacing, seed=args.seed, max_trip=args.max_trip)
    try:
        data = generate(spec)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    out.write_text(to_toml(data))
    load_scenario(out)  # what was written reads back as a valid scenario
    print(f"wrote {out}: {data['description']}, {len(data['obstacle'])} buildings")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planner", description="Data-driven multi-UAV path planning (A*, wind scenarios).")
    sub = parser.add_subparsers(dest="command", required=True)

    plan = sub.add_parser("plan", help="plan every UAV of a scenario with A* (Algorithm 1)")
    plan.add_argument("scenario", help="scenario TOML file")
    plan.add_argument("--wind-seed", type=exits.non_negative_int, default=None, help="seed of the wind scenario (default: the file's)")
    plan.add_argument("--json", action="store_true", help="print the plan as JSON")
    plan.add_argument("--plot", metavar="FILE.png", help="draw wind, obstacles and paths (like the paper's Figure 3)")
    plan.set_defaults(func=cmd_plan)

    wind = sub.add_parser("wind", help="generate successive wind scenarios with the influence model")
    wind.add_argument("scenario", help="scenario TOML file")
    wind.add_argument("--count", type=exits.positive_int, default=100, help="number of snapshots (default 100)")
    wind.add_argument("--out", required=True, help="output directory")
    wind.add_argument("--wind-seed", type=exits.non_negative_int, default=None)
    wind.set_defaults(func=cmd_wind)

    scenario = sub.add_parser("scenario", help="scenario files: generate large ones")
    scenario_sub = scenario.add_subparsers(dest="scenario_command", required=True)
    gen = scenario_sub.add_parser("generate", help="a city on a street grid with the paper's wind model and many missions")
    gen.add_argument("--out", required=True, metavar="FILE.toml")
    gen.add_argument("--size", type=float, default=3000.0, help="side of the square world in metres (default 3000)")
    gen.add_argument("--regions", type=exits.positive_int, default=30, help="wind regions per side (default 30)")
    gen.add_argument("--uavs", type=exits.positive_int, default=250, help="number of UAVs (default 250)")
    gen.add_argument("--block", type=float, default=100.0, help="street-grid block in metres (default 100)")
    gen.add_argument("--street", type=float, default=30.0, help="street width in metres (default 30)")
    gen.add_argument("--density", type=float, default=0.5, help="share of blocks with a building (default 0.5)")
    gen.add_argument("--spacing", type=float, default=20.0, help="least distance between two starts, or two goals (m, default 20)")
    gen.add_argument("--max-trip", type=exits.positive_float, default=None, metavar="M",
                     help="each goal between M/2 and M metres from its start (default: anywhere)")
    gen.add_argument("--seed", type=exits.non_negative_int, default=0)
    gen.set_defaults(func=cmd_scenario_generate)

    db = sub.add_parser("db", help="the historical database: build (offline), query (online), stats")
    dbsub = db.add_subparsers(dest="db_command", required=True)
    db_help = "database: a SQLite file path or postgresql://... (default: a SQLite file in the user data directory)"

    build = dbsub.add_parser("build", help="offline phase (IV.A): wind scenarios and A* paths for every UAV")
    build.add_argument("scenario")
    build.add_argument("--count", type=exits.positive_int, default=100, help="number of wind scenarios (default 100)")
    build.add_argument("--db", default=None, help=db_help)
    build.add_argument("--workers", type=exits.positive_int, default=max(1, os.cpu_count() or 1), help="planning processes (default: one per core)")
    build.add_argument("--wind-seed", type=exits.non_negative_int, default=None)
    build.add_argument("--force", action="store_true", help="store every snapshot, even those the database already holds for this mission")
    build.add_argument("--dask", default=None, metavar="SCHEDULER", help="run the searches on this Dask cluster (tcp://HOST:8786) instead of local workers")
    build.add_argument("--quiet", action="store_true", help="no progress bar")
    build.set_defaults(func=cmd_db_build)

    query = dbsub.add_parser("query", help="online phase (III.B): retrieve, tune, insert")
    query.add_argument("scenario")
    query.add_argument("--db", default=None, help=db_help)
    source = query.add_mutually_exclusive_group()
    source.add_argument("--wind", metavar="FILE", help="current wind: .npy or .json speeds (e.g. from `planner wind`)")
    source.add_argument("--wind-seed", type=exits.non_negative_int, default=None, help="current wind: the model's first snapshot for this seed")
    query.add_argument("--wind-index", type=exits.non_negative_int, default=0, help="which scenario of a --wind file holding several")
    query.add_argument("--alpha", type=float, default=1.0, help="similarity weight decay alpha (default 1)")
    query.add_argument("--z-max", type=exits.positive_int, default=8, help="largest similarity window z_max (default 8)")
    query.add_argument("--no-insert", action="store_true", help="do not store the corrected paths")
    query.add_argument("--json", action="store_true")
    query.add_argument("--plot", metavar="FILE.png", help="the four panels of the paper's Figures 4 and 5")
    query.set_defaults(func=cmd_db_query)

    stats = dbsub.add_parser("stats", help="what the database holds")
    stats.add_argument("--db", default=None, help=db_help)
    stats.add_argument("--json", action="store_true")
    stats.set_defaults(func=cmd_db_stats)
    return parser


def main(argv: list[str] | None = None) -> int:
    return exits.dispatch(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
