"""`gcs` command line: plan and fly scenarios against MAVLink vehicles.

  gcs demo                       the paper's IV.C experiment on embedded defaults
  gcs fly SCENARIO [--db URL] [--spawn-sitl] [--speedup X] [--out DIR] [--direct] [--time-limit S]
  gcs plan SCENARIO [--db URL] [--out DIR]
  gcs replay OUT_DIR [--map PORT] [--speed X]   a finished flight again, on the live map
  gcs keys init | issue NAME --role R  the fleet's MAVLink signing key and zenoh credentials

Exit statuses: `planner.exits` (0 every UAV reached its target, 1 a UAV did not, 2 bad input,
3 no feasible path, 4 database, 5 no vehicles answered, 6 the flight could not go on, 130 Ctrl-C).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from planner import exits
from planner.database import open_store
from planner.offline import build_database
from planner.outputs import say_created, writable_directory
from planner.scenario import Scenario, load_scenario
from planner.service import PlanningService, mission_key
from utm_protocol.avoiders import AVOIDER_NAMES, DEFAULT_AVOIDER
from utm_protocol.credentials import Credentials
from utm_protocol.liveness import FIRST_HEARTBEAT_S, SPAWNED_FIRST_HEARTBEAT_S

EPHEMERAL_PREFIX = "utm-flight-keys-"  # keys made for one flight of spawned vehicles
PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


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
    from utm_protocol.bus import default_endpoint
    from utm_protocol.ports import is_loopback, networks_for

    from gcs.mapview import StationFeed

    from utm_protocol.security import open_line

    fleet = None
    secrets = flight_secrets(args)
    if not is_loopback(args.gcs_listen) and secrets.signing_key is None:
        secrets.discard()
        raise exits.CliError(f"--gcs-listen {args.gcs_listen} is beyond loopback: that needs MAVLink signing "
                             "(--signing-key, or `gcs keys init`; not --no-signing)")
    if (line := open_line("gcs", secrets.signing_key is not None, secrets.zenoh is not None)) is not None and not args.insecure:
        print(line, file=sys.stderr, flush=True)
    options = StationOptions(db=args.db, out=Path(args.out), speedup=args.speedup, live=not args.quiet,
                             heartbeat_timeout=args.connect_timeout or (SPAWNED_FIRST_HEARTBEAT_S if args.spawn_sitl else FIRST_HEARTBEAT_S),
                             replan=not args.no_replan,
                             signing_key=secrets.signing_key, zenoh_credentials=secrets.zenoh)
    try:
        if args.spawn_sitl:
            fleet = SpawnedFleet(scenario.path, args.speedup, count=len(scenario.uavs), avoider=args.avoider,
                                 networks=networks_for(u.id for u in scenario.uavs),
                                 signing_key=secrets.signing_key, zenoh_tls=secrets.zenoh_directory, log_dir=Path(args.out)).start()
            options.gcs_port, options.zenoh_connect, options.spawned_failures = fleet.gcs_port, [fleet.zenoh], fleet.failures
            say(f"spawned sim-vehicles ({len(scenario.uavs)} UAVs, speed-up {args.speedup:g}x) on UDP {fleet.base}+ and {fleet.zenoh}"
                + (" (mutual TLS, access control)" if secrets.zenoh else "") + f"; its output: {fleet.logs[0]}")
        else:
            options.gcs_port, options.gcs_listen = args.gcs_port, args.gcs_listen
            options.zenoh_connect = args.zenoh_connect or [default_endpoint(secrets.zenoh)]
        station = GroundStation(scenario, options, say)
        live_map = None
        try:
            if args.map is not None:
                live_map = serve_map(StationFeed(station), args.map, say)
            station.connect()
            data = station.run(direct=args.direct, time_limit=args.time_limit)
            if live_map is not None:
                keep_map_open(live_map, data["files"]["report"], say)
        finally:
            if live_map is not None:
                live_map.stop()
            station.close()
    finally:
        secrets.discard()  # this flight's own keys go with it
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


def serve_map(source, port: int, say):
    """The live map of `source` on 127.0.0.1:`port` (``gcs.livemap``), started."""
    from gcs.livemap import MapServer

    live_map = MapServer(source, port).start()
    say(f"live map: {live_map.url} (open it in a browser; it needs no internet)")
    return live_map


def keep_map_open(live_map, report: str, say) -> None:
    """At a terminal, the map shows the end of the flight until Enter or Ctrl-C; in a script it closes at once."""
    if not (sys.stdin.isatty() and sys.stdout.isatty()):  # a script, or output read by another program
        return
    say(f"the flight is over; {live_map.url} shows its end: press Enter to close it "
        f"(`gcs replay {Path(report).parent}` plays it again)")
    try:
        input()
    except (EOFError, KeyboardInterrupt):
        pass


@dataclass
class FlightSecrets:
    signing_key: Path | None  # the MAVLink fleet key file (None: unsigned)
    zenoh: Credentials | None  # the station's zenoh credentials (None: plain loopback TCP)
    zenoh_directory: Path | None  # where they are, for spawned vehicles
    ephemeral: Path | None  # a directory made for this flight alone, removed after it

    def discard(self) -> None:
        """Remove the keys made for this flight alone (none else)."""
        if self.ephemeral is not None:
            shutil.rmtree(self.ephemeral, ignore_errors=True)


def flight_secrets(args: argparse.Namespace) -> FlightSecrets:
    """What a flight authenticates with. MAVLink: --signing-key, else the user's key (gcs keys init), else,
    for vehicles this station spawns, a key of their own for this flight; none with --no-signing.
    Zenoh: --zenoh-tls DIR, else the user's credentials, else for spawned vehicles ones made for this
    flight; none with --no-zenoh-tls. What is left open is said in one line (not with --insecure)."""
    from utm_protocol import credentials
    from utm_protocol.security import chosen_credentials, chosen_key
    from utm_protocol.signing import new_key, read_key

    made: list[Path] = []

    def ephemeral() -> Path:
        if not made:
            made.append(Path(tempfile.mkdtemp(prefix=EPHEMERAL_PREFIX)))
        return made[0]

    key = chosen_key(args.signing_key, args.no_signing)
    if key is not None:
        try:
            read_key(key)
        except ValueError as exc:
            raise exits.CliError(f"--signing-key {exc}") from None
    elif not args.no_signing and args.spawn_sitl:
        key = ephemeral() / "fleet.key"
        new_key(key)
    directory = chosen_credentials(args.zenoh_tls, args.no_zenoh_tls)
    if directory is None and not args.no_zenoh_tls and args.spawn_sitl:
        directory = ephemeral() / "zenoh"
        credentials.init(directory)
    try:
        creds = credentials.for_tool(directory, args.zenoh_member, "station") if directory else None
    except ValueError as exc:
        if made:
            shutil.rmtree(made[0], ignore_errors=True)
        raise exits.CliError(f"--zenoh-tls: {exc}") from None
    return FlightSecrets(key, creds, directory, made[0] if made else None)


def cmd_keys(args: argparse.Namespace) -> int:
    from utm_protocol import credentials
    from utm_protocol.signing import default_key_path, new_key

    path = Path(args.key) if args.key else default_key_path()
    directory = Path(args.zenoh_dir) if args.zenoh_dir else credentials.default_directory()
    for existing in (p for p in (path, directory / "ca.pem") if p.exists() and not args.force):
        raise exits.CliError(f"{existing}: exists already (use --force to replace the fleet key and the zenoh credentials)")
    try:
        new_key(path, force=args.force)
        members = credentials.init(directory, force=args.force)
    except OSError as exc:
        raise exits.CliError(f"{exc.filename or path}: cannot write ({exc.strerror or exc})") from None
    print(f"fleet key written to {path} (mode 0600): `gcs fly` and `sim-vehicles fly --signing-key {path}` sign with it; "
          f"MAVProxy signs with it after `signing key $(cat {path})` at its prompt")
    print(f"zenoh credentials written to {directory}: a CA and members {', '.join(m.name for m in members)}; "
          f"`--zenoh-tls {directory}` on gcs fly, sim-vehicles fly and sim-vehicles router runs zenoh over mutual TLS "
          f"with access control (`gcs keys issue` adds members)")
    return 0


def cmd_keys_issue(args: argparse.Namespace) -> int:
    from utm_protocol import credentials

    directory = Path(args.zenoh_dir) if args.zenoh_dir else credentials.default_directory()
    try:
        member = credentials.issue(directory, args.name, args.role, args.vehicles, force=args.force)
    except (ValueError, FileExistsError) as exc:
        raise exits.CliError(str(exc)) from None
    except OSError as exc:
        raise exits.CliError(f"{exc.filename or directory}: cannot write ({exc.strerror or exc})") from None
    speaks = "" if member.vehicles is None else f" for UAV(s) {', '.join(map(str, member.vehicles))}"
    print(f"member {member.name!r} ({member.role}{speaks}) issued in {directory}: give its host ca.pem, members.toml, "
          f"{member.name}.pem and {member.name}.key, and run it with `--zenoh-tls DIR --zenoh-member {member.name}`; "
          f"copy members.toml to every other member too (each enforces the roster)")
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


def cmd_replay(args: argparse.Namespace) -> int:
    import time

    from gcs.replay import ReplaySource, load_flight

    flight = load_flight(Path(args.out_dir))
    source = ReplaySource(flight, args.speed, loop=args.loop)
    live_map = serve_map(source, args.map if args.map is not None else 5006, print)
    print(f"replaying {flight.scenario.name}: {flight.duration:.1f} s of flight at {args.speed:g}x "
          f"({flight.duration / args.speed:.1f} s){', looped' if args.loop else ''}, from when the map is first opened; "
          f"Ctrl-C stops")
    said = started = False
    try:
        while True:
            if source.started() and not started:
                started = True
                print("replay started: the map was opened")
            if source.finished() and not said:
                said = True
                print("replay finished: the map shows the end of the flight until Ctrl-C")
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        live_map.stop()
    return 0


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
        p.add_argument("--speedup", type=exits.positive_float, default=speedup, help=f"simulated seconds per wall second (default {speedup:g})")
        p.add_argument("--out", default="gcs-output", help="directory for the report, picture, logs and plans (default gcs-output)")
        p.add_argument("--quiet", action="store_true", help="no live view")
        p.add_argument("--avoider", default=DEFAULT_AVOIDER, choices=AVOIDER_NAMES,
                       help="the spawned vehicles' avoider: drl (default), safe, drl-raw or straight")
        p.add_argument("--connect-timeout", type=exits.positive_float, default=None,
                       help=f"seconds to wait for the vehicles (default {FIRST_HEARTBEAT_S:g}; {SPAWNED_FIRST_HEARTBEAT_S:g} for --spawn-sitl, "
                            "whose first start compiles the vehicles' kernels)")
        p.add_argument("--time-limit", type=exits.positive_float, default=None, metavar="S",
                       help="simulated seconds the flight may take (default 3x the longest mission at top speed, plus 10)")
        p.add_argument("--signing-key", default=None, metavar="FILE",
                       help="MAVLink 2 signing with this fleet key (default: the one `gcs keys init` wrote, else a new one for spawned vehicles)")
        p.add_argument("--no-signing", action="store_true", help="talk to the vehicles unsigned")
        p.add_argument("--insecure", action="store_true", help="say nothing of running open (unsigned MAVLink, plain zenoh) on loopback")
        p.add_argument("--zenoh-tls", default=None, metavar="DIR",
                       help="zenoh over mutual TLS with access control: the credentials `gcs keys init` made (default for spawned "
                            "vehicles: the user's, else ones made for this flight; against running vehicles: plain TCP)")
        p.add_argument("--zenoh-member", default=None, metavar="NAME", help="which member of DIR the station is (default station)")
        p.add_argument("--no-zenoh-tls", action="store_true", help="plain TCP zenoh on loopback, even for spawned vehicles")
        p.add_argument("--no-replan", action="store_true",
                       help="fly the first plan whatever the wind forecasts say (the baseline of the dynamic-wind experiment)")
        p.add_argument("--direct", action="store_true",
                       help="no path planning: each mission is the goal alone, the avoider steers straight at it (paper IV.D)")
        map_option(p)

    def map_option(p: argparse.ArgumentParser) -> None:
        p.add_argument("--map", nargs="?", type=exits.port_number, const=5006, default=None, metavar="PORT",
                       help="serve the live traffic map on http://127.0.0.1:PORT/ (default port 5006)")

    demo = sub.add_parser("demo", help="the paper's IV.C experiment on embedded defaults")
    flight_options(demo, 50.0)
    demo.set_defaults(func=cmd_demo, gcs_port=14550, gcs_listen="127.0.0.1", zenoh_connect=None)

    fly_p = sub.add_parser("fly", help="fly a scenario against running vehicles, or spawn them")
    fly_p.add_argument("scenario")
    flight_options(fly_p, 1.0)
    fly_p.add_argument("--spawn-sitl", action="store_true", help="start the scenario's vehicles (sim-vehicles) on free local ports")
    fly_p.add_argument("--gcs-port", type=int, default=14550, help="UDP port the vehicles send to (default 14550; over 250 UAVs, MAVLink network n on this port + n)")
    fly_p.add_argument("--gcs-listen", default="127.0.0.1", metavar="ADDR",
                       help="address to bind that port on (default 127.0.0.1; beyond loopback only with MAVLink signing)")
    fly_p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT", help="the vehicles' zenoh (default tcp/127.0.0.1:7447)")
    fly_p.add_argument("--build-db", type=int, default=0, metavar="N", help="first build the database with N wind scenarios if it has none for this mission")
    fly_p.set_defaults(func=cmd_fly)

    keys = sub.add_parser("keys", help="the fleet's MAVLink signing key and zenoh credentials")
    keys_sub = keys.add_subparsers(dest="keys_command", required=True)
    init = keys_sub.add_parser("init", help="write a new fleet key and zenoh credentials (default: the user config directory)")
    init.add_argument("--key", default=None, metavar="FILE", help="where to write the MAVLink fleet key")
    init.add_argument("--zenoh-dir", default=None, metavar="DIR", help="where to write the zenoh CA and member certificates")
    init.add_argument("--force", action="store_true", help="replace an existing key and credentials")
    init.set_defaults(func=cmd_keys)
    issue = keys_sub.add_parser("issue", help="a zenoh member certificate signed by the fleet's CA (another fleet host, say)")
    issue.add_argument("name", help="the member's name, its certificate's common name (lower-case letters, digits, '-')")
    issue.add_argument("--role", required=True, choices=("station", "fleet", "router"))
    issue.add_argument("--vehicles", type=int, nargs="+", default=None, metavar="ID",
                       help="a fleet: the only UAV ids it may publish for (default any)")
    issue.add_argument("--zenoh-dir", default=None, metavar="DIR", help="the credentials directory (default: the user config directory)")
    issue.add_argument("--force", action="store_true", help="issue an existing member again (a new key; renews it)")
    issue.set_defaults(func=cmd_keys_issue)

    plan = sub.add_parser("plan", help="plan a scenario and write its missions as QGroundControl .plan files")
    plan.add_argument("scenario")
    plan.add_argument("--db", default=None, help=db_help)
    plan.add_argument("--wind-seed", type=int, default=None)
    plan.add_argument("--out", default="gcs-output")
    plan.set_defaults(func=cmd_plan)

    replay = sub.add_parser("replay", help="replay a finished flight from its output directory on the live map")
    replay.add_argument("out_dir", help="the flight's output directory (report.json, scenario.toml, uav*.tlog)")
    map_option(replay)
    replay.add_argument("--speed", type=exits.positive_float, default=10.0, help="flight seconds per wall second (default 10)")
    replay.add_argument("--loop", action="store_true", help="start over at the end (default: the last instant stays on the map)")
    replay.set_defaults(func=cmd_replay)
    return parser


def main(argv: list[str] | None = None) -> int:
    return exits.dispatch(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
