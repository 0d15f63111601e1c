"""`gcs` command line: plan and fly scenarios against MAVLink vehicles.

  gcs demo                       the paper's IV.C experiment on embedded defaults
  gcs fly SCENARIO [--db URL] [--spawn-sitl] [--speedup X] [--out DIR] [--direct] [--time-limit S]
  gcs plan SCENARIO [--db URL] [--out DIR]

Exit statuses: `planner.exits` (0 every UAV reached its target, 1 a UAV did not, 2 bad input,
3 no feasible path, 4 database, 5 no vehicles answered, 6 the flight could not go on, 130 Ctrl-C).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from planner import exits
from planner.database import open_store
from planner.offline import build_database
from planner.outputs import say_created, writable_directory
from planner.scenario import Scenario, load_scenario
from planner.service import PlanningService, mission_key
from utm_protocol.avoiders import AVOIDER_NAMES, DEFAULT_AVOIDER

EPHEMERAL_KEY_PREFIX = "utm-fleet-key-"  # a key made for one flight of spawned vehicles
PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def ensure_database(scenario: Scenario, db: str | None, count: int, say) -> None:
    """Build the offline database (IV.A) for this mission if the store holds none of its plans."""
    import os

    with open_store(db) as store:
        say_created(store, say)
        mission = store.find_mission(mission_key(scenario)[0])
        if mission is not None and next(store.plans_after(mission), None) is not None:
            return
        say(f"building the historical database for {scenario.name} in {store.url} ({count} wind scenarios)...")
        done = build_database(scenario, store, count, workers=os.cpu_count() or 1)
    say(f"stored {done.stored} of {done.generated} wind scenarios with A* paths in {done.seconds:.1f} s"
        + (f"; {len(done.infeasible)} had no feasible path for some UAV" if done.infeasible else ""))


def fly(scenario: Scenario, args: argparse.Namespace, say=print) -> int:
    from gcs.sitl import SpawnedFleet
    from gcs.station import GroundStation, StationOptions, summary_table

    fleet = None
    key = signing_key_for(args)
    options = StationOptions(db=args.db, out=Path(args.out), speedup=args.speedup, live=not args.quiet,
                             heartbeat_timeout=args.connect_timeout, replan=not args.no_replan, signing_key=key)
    if args.spawn_sitl:
        fleet = SpawnedFleet(scenario.path, args.speedup, count=len(scenario.uavs), avoider=args.avoider, signing_key=key).start()
        options.gcs_port, options.zenoh_connect = fleet.gcs_port, [fleet.zenoh]
        say(f"spawned sim-vehicles ({len(scenario.uavs)} UAVs, speed-up {args.speedup:g}x) on UDP {fleet.base}+ and {fleet.zenoh}")
    else:
        options.gcs_port = args.gcs_port
        options.zenoh_connect = args.zenoh_connect or options.zenoh_connect
    station = GroundStation(scenario, options, say)
    try:
        station.connect()
        data = station.run(direct=args.direct, time_limit=args.time_limit)
    finally:
        station.close()
        if key is not None and key.parent.name.startswith(EPHEMERAL_KEY_PREFIX) and str(key.parent.parent) == tempfile.gettempdir():
            shutil.rmtree(key.parent, ignore_errors=True)  # this flight's own key goes with it
        if fleet is not None:
            for failure in fleet.failures():
                print(f"error: {failure}", file=sys.stderr)
            fleet.stop()
    say(summary_table(data))
    say(f"report {data['files']['report']}; picture {data['files']['figure']}; "
        f"telemetry logs {', '.join(data['files']['tlogs'])}; QGroundControl plans {', '.join(data['files']['plans'])}")
    if data["interrupted"]:
        return exits.INTERRUPTED
    return exits.OK if data["all_reached"] and not any(u["separation_violations"] for u in data["uavs"]) else exits.MISSION_FAILED


def signing_key_for(args: argparse.Namespace) -> Path | None:
    """The fleet key a flight signs with: --signing-key, else the user's (gcs keys init), else, for vehicles
    this station spawns, a key of their own for this flight; none with --no-signing."""
    import tempfile

    from utm_protocol.signing import default_key_path, new_key, read_key

    if args.no_signing:
        return None
    if args.signing_key:
        try:
            read_key(args.signing_key)
        except ValueError as exc:
            raise exits.CliError(f"--signing-key {exc}") from None
        return Path(args.signing_key)
    if default_key_path().is_file():
        return default_key_path()
    if args.spawn_sitl:
        key = Path(tempfile.mkdtemp(prefix=EPHEMERAL_KEY_PREFIX)) / "fleet.key"
        new_key(key)
        return key
    return None


def cmd_keys(args: argparse.Namespace) -> int:
    from utm_protocol.signing import default_key_path, new_key

    path = Path(args.key) if args.key else default_key_path()
    try:
        new_key(path, force=args.force)
    except FileExistsError as exc:
        raise exits.CliError(str(exc)) from None
    except OSError as exc:
        raise exits.CliError(f"{path}: cannot write the key ({exc.strerror or exc})") from None
    print(f"fleet key written to {path} (mode 0600): `gcs fly` and `sim-vehicles fly --signing-key {path}` sign with it; "
          f"MAVProxy signs with it after `signing key $(cat {path})` at its prompt")
    return 0


def cmd_fly(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    writable_directory(args.out)  # before anything is built, spawned or flown
    if args.build_db:
        ensure_database(scenario, args.db, args.build_db, print)
    return fly(scenario, args)


def cmd_demo(args: argparse.Namespace) -> int:
    scenario = load_scenario(PAPER)
    writable_directory(args.out)
    print(f"demo: the paper's IV.C experiment ({scenario.description})")
    ensure_database(scenario, args.db, 100, print)
    args.spawn_sitl = True
    return fly(scenario, args)


def cmd_plan(args: argparse.Namespace) -> int:
    from gcs.mission import write_plans

    scenario = load_scenario(args.scenario)
    out = writable_directory(args.out)
    with open_store(args.db) as store:
        say_created(store)
        result = PlanningService(store).plan(scenario, scenario.current_wind(args.wind_seed))
    for u in result.uavs:
        print(f"UAV {u.uav_id}: {len(u.waypoints)} waypoints, {u.length:.1f} m ({u.method})")
    files = write_plans(out, scenario, {u.uav_id: u.waypoints for u in result.uavs})
    print(f"QGroundControl plans: {', '.join(str(f) for f in files)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs", description="UTM ground station: plan, upload, fly, monitor and report over MAVLink.")
    sub = parser.add_subparsers(dest="command", required=True)
    db_help = "database: a SQLite path or postgresql://... (default: a SQLite file in the user data directory)"

    def flight_options(p: argparse.ArgumentParser, speedup: float) -> None:
        p.add_argument("--db", default=None, help=db_help)
        p.add_argument("--speedup", type=_positive_float, default=speedup, help=f"simulated seconds per wall second (default {speedup:g})")
        p.add_argument("--out", default="gcs-output", help="directory for the report, picture, logs and plans (default gcs-output)")
        p.add_argument("--quiet", action="store_true", help="no live view")
        p.add_argument("--avoider", default=DEFAULT_AVOIDER, choices=AVOIDER_NAMES,
                       help="the spawned vehicles' avoider: drl (default), safe, drl-raw or straight")
        p.add_argument("--connect-timeout", type=_positive_float, default=20.0, help="seconds to wait for the vehicles (default 20)")
        p.add_argument("--time-limit", type=_positive_float, default=None, metavar="S",
                       help="simulated seconds the flight may take (default 3x the longest mission at top speed, plus 10)")
        p.add_argument("--signing-key", default=None, metavar="FILE",
                       help="MAVLink 2 signing with this fleet key (default: the one `gcs keys init` wrote, else a new one for spawned vehicles)")
        p.add_argument("--no-signing", action="store_true", help="talk to the vehicles unsigned")
        p.add_argument("--no-replan", action="store_true",
                       help="fly the first plan whatever the wind forecasts say (the baseline of the dynamic-wind experiment)")
        p.add_argument("--direct", action="store_true",
                       help="no path planning: each mission is the goal alone, the avoider steers straight at it (paper IV.D)")

    demo = sub.add_parser("demo", help="the paper's IV.C experiment on embedded defaults")
    flight_options(demo, 50.0)
    demo.set_defaults(func=cmd_demo, gcs_port=14550, zenoh_connect=None)

    fly_p = sub.add_parser("fly", help="fly a scenario against running vehicles, or spawn them")
    fly_p.add_argument("scenario")
    flight_options(fly_p, 1.0)
    fly_p.add_argument("--spawn-sitl", action="store_true", help="start the scenario's vehicles (sim-vehicles) on free local ports")
    fly_p.add_argument("--gcs-port", type=int, default=14550, help="UDP port the vehicles send to (default 14550)")
    fly_p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT", help="the vehicles' zenoh (default tcp/127.0.0.1:7447)")
    fly_p.add_argument("--build-db", type=int, default=0, metavar="N", help="first build the database with N wind scenarios if it has none for this mission")
    fly_p.set_defaults(func=cmd_fly)

    keys = sub.add_parser("keys", help="the fleet's MAVLink signing key")
    keys_sub = keys.add_subparsers(dest="keys_command", required=True)
    init = keys_sub.add_parser("init", help="write a new fleet key (default: the user config directory)")
    init.add_argument("--key", default=None, metavar="FILE", help="where to write it")
    init.add_argument("--force", action="store_true", help="replace an existing key")
    init.set_defaults(func=cmd_keys)

    plan = sub.add_parser("plan", help="plan a scenario and write its missions as QGroundControl .plan files")
    plan.add_argument("scenario")
    plan.add_argument("--db", default=None, help=db_help)
    plan.add_argument("--wind-seed", type=int, default=None)
    plan.add_argument("--out", default="gcs-output")
    plan.set_defaults(func=cmd_plan)
    return parser


def main(argv: list[str] | None = None) -> int:
    return exits.dispatch(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
