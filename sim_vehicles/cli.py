"""`sim-vehicles` command line: a scenario's SITL fleet, a zenoh router, the learned avoider.

  sim-vehicles fly SCENARIO [--speedup X] [--base-port P] [--avoider NAME] [--zenoh-connect E] ...
  sim-vehicles SCENARIO ...              (the same: `fly` is the default command)
  sim-vehicles router [--listen E]
  sim-vehicles avoider train|eval|cases|select ...

Exit statuses: `planner.exits` (0 done, or stopped by Ctrl-C / SIGTERM; 2 bad input).
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh

from planner import exits
from planner.exits import CliError
from planner.scenario import ScenarioError, load_scenario
from sim_vehicles import workers
from sim_vehicles.avoider.evaluate import POLICIES
from utm_protocol.avoiders import AVOIDER_NAMES, DEFAULT_AVOIDER, help_text
from utm_protocol.bus import zenoh_error

COMMANDS = ("fly", "router", "avoider")
CLOSE_TIMEOUT = 5.0  # s for the fleet's links to close at the end


def add_fleet_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--speedup", type=exits.positive_float, default=1.0, help="simulated seconds per wall second (default 1)")
    p.add_argument("--base-port", type=int, default=None,
                   help="UDP layout base: API clients on P + i, ground stations on P + 10 (default PX4's 14540 / 14550)")
    p.add_argument("--avoider", default=DEFAULT_AVOIDER, choices=AVOIDER_NAMES, help=f"onboard avoider: {help_text()}")
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (default tcp/127.0.0.1:7447; repeatable)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help="zenoh peer or router to join (repeatable)")
    p.add_argument("--wind-seed", type=int, default=None, help="the true wind: the model's first snapshot for this seed")
    p.add_argument("--only", type=int, nargs="+", metavar="ID", help="run only these UAV ids")
    p.add_argument("--no-obstacles", action="store_true", help="do not run the scenario's dynamic obstacles")
    p.add_argument("--epoch", type=float, default=None, help="wall time (Unix s) of simulated t = 0, shared by cooperating processes")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--until-done", action="store_true", help="stop once every vehicle has finished its mission or crashed")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing with this fleet key: only signed commands, missions and parameter writes "
                        "(default: the key `gcs keys init` wrote, if there is one)")
    p.add_argument("--no-signing", action="store_true", help="unsigned MAVLink even when the user has a fleet key (loopback only)")
    p.add_argument("--insecure", action="store_true", help="say nothing of running open (unsigned MAVLink, plain zenoh) on loopback")
    p.add_argument("--mavlink-host", default="127.0.0.1", metavar="ADDR",
                   help="where the ground station and API clients are (default 127.0.0.1); beyond loopback the vehicles "
                        "bind every interface and need --signing-key")
    p.add_argument("--stats", action="store_true", help="print the fleet's counters at the end (MAVLink traffic, rejected bus messages, separation losses)")
    p.add_argument("--workers", type=exits.positive_int, default=None, metavar="N",
                   help="split the vehicles over N processes that share only zenoh (default: one per core, "
                        f"at most one per {workers.VEHICLES_PER_WORKER} vehicles)")
    add_zenoh_tls_arguments(p, "fleet")
    p.set_defaults(func=run_fleet)


def add_zenoh_tls_arguments(p: argparse.ArgumentParser, role: str) -> None:
    p.add_argument("--zenoh-tls", default=None, metavar="DIR",
                   help="zenoh over TLS with mutual authentication and access control: the credentials `gcs keys init` made "
                        "(every endpoint tls/HOST:PORT; default tls/127.0.0.1:7447)")
    p.add_argument("--zenoh-member", default=None, metavar="NAME", help=f"which member of DIR this is (default {role})")
    p.add_argument("--no-zenoh-tls", action="store_true", help="plain TCP zenoh even when the user has credentials (loopback only)")


def _credentials(args: argparse.Namespace, role: str):
    from utm_protocol import credentials

    try:
        return credentials.for_tool(args.zenoh_tls, args.zenoh_member, role)
    except ValueError as exc:
        raise CliError(f"--zenoh-tls: {exc}") from None


def run_fleet(args: argparse.Namespace) -> int:
    from sim_vehicles.fleet import Fleet, FleetOptions, counters_line, status_line
    from utm_protocol.bus import default_endpoint
    from utm_protocol.ports import Ports, is_loopback

    scenario = load_scenario(args.scenario)
    open_warning = secured_by_default(args)
    creds = _credentials(args, "fleet")
    known = {u.id for u in scenario.uavs}
    if args.only and not set(args.only) <= known:
        raise ScenarioError(scenario.path, "uav", f"--only names UAV ids {sorted(set(args.only) - known)} that the scenario does not have")
    ports = Ports() if args.base_port is None else Ports.from_base(args.base_port, len(scenario.uavs))
    ports = ports.towards(args.mavlink_host)
    if not is_loopback(args.mavlink_host) and args.signing_key is None:
        raise CliError(f"--mavlink-host {args.mavlink_host} is beyond loopback: that needs --signing-key (gcs keys init makes one)")
    ids = [u.id for u in scenario.uavs if args.only is None or u.id in args.only]
    parts = workers.blocks(ids, args.workers if args.workers is not None else workers.default_workers(len(ids)))
    if len(parts) > 1:
        args.epoch = args.epoch if args.epoch is not None else time.time() + workers.START_MARGIN_S  # one clock for all
    options = FleetOptions(
        speedup=args.speedup, ports=ports, avoider=args.avoider,
        listen=args.zenoh_listen if args.zenoh_listen is not None else [default_endpoint(creds)], credentials=creds,
        connect=args.zenoh_connect, wind_seed=args.wind_seed, only=parts[0] if len(parts) > 1 else args.only,
        obstacles=not args.no_obstacles, epoch=args.epoch,
        signing_secret=_secret(args.signing_key),
    )
    try:
        fleet = Fleet(scenario, options)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except zenoh.ZError as exc:
        raise CliError(f"cannot open the zenoh session: {zenoh_error(exc)}") from None
    except OSError as exc:
        raise CliError(f"cannot open the vehicles' ports ({exc.strerror or exc}): choose another --base-port") from None
    if open_warning is not None:  # once it is known to run at all
        print(open_warning, file=sys.stderr, flush=True)
    # Ctrl-C and SIGTERM end the loop between steps rather than raise wherever the main thread is
    # (inside a zenoh call, say); SIGUSR1 prints every thread's stack, for a fleet that will not stop
    for stop_signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop_signal, lambda *_: fleet.stop_event.set())
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    children = workers.start(_worker_arguments(args), parts[1:], args.epoch, options.listen[0], args.zenoh_connect) if len(parts) > 1 else []
    out = sys.stdout
    if children:
        print(f"{len(parts)} workers: UAVs {parts[0][0]}-{parts[0][-1]} here (pid {os.getpid()}), "
              + ", ".join(f"{p[0]}-{p[-1]} in pid {c.pid}" for p, c in zip(parts[1:], children)), flush=True)
    print(f"{scenario.name}: {len(fleet.vehicles)} vehicles, {len(fleet.movers)} dynamic obstacles, speed-up {args.speedup:g}x; "
          f"MAVLink: " + ", ".join(f"UAV {e.vehicle.id} sysid {e.system_id} -> udp {e.links[0].remote[1]} / {e.links[1].remote[1]}"
                                   for e in fleet.endpoints)
          + f"; zenoh listens on {', '.join(options.listen) or 'nothing'}"
          + (f" (TLS as member {creds.member.name!r}, with access control)" if creds else ""), flush=True)
    report = None if args.quiet else (lambda f: print(status_line(f), file=out, flush=True))
    try:
        stats = fleet.run(args.duration, args.until_done, report)
    except KeyboardInterrupt:
        stats = fleet.stats
    finally:
        closed = _close_within(fleet, CLOSE_TIMEOUT)
        workers.stop(children)
    print(status_line(fleet))
    print(f"stopped after {stats.sim_time:.1f} simulated s in {stats.wall_time:.1f} wall s "
          f"(real-time factor {stats.real_time_factor:.1f}, {stats.late_steps} late steps)", flush=True)
    if args.stats:
        print(counters_line(fleet), flush=True)
    if not closed:
        print(f"warning: the vehicles' links did not close within {CLOSE_TIMEOUT:g} s; exiting anyway", file=sys.stderr, flush=True)
        os._exit(0)  # a native thread stuck in the zenoh session would hold the interpreter's exit too
    return 0


def secured_by_default(args: argparse.Namespace) -> str | None:
    """The user's fleet key and zenoh credentials (`gcs keys init`) unless the command line names others or
    refuses them; the line that says what runs open (None when nothing does, or with --insecure)."""
    from utm_protocol.security import chosen_credentials, chosen_key, open_line

    args.signing_key = _as_argument(chosen_key(args.signing_key, args.no_signing))
    args.zenoh_tls = _as_argument(chosen_credentials(args.zenoh_tls, args.no_zenoh_tls))
    line = open_line("sim-vehicles", args.signing_key is not None, args.zenoh_tls is not None)
    return None if args.insecure else line


def _as_argument(path: Path | None) -> str | None:
    return None if path is None else str(path)


def _worker_arguments(args: argparse.Namespace) -> list[str]:
    """What every worker after the first is told: the same scenario, clock rate, layout and keys."""
    out = [args.scenario, "--speedup", repr(args.speedup), "--avoider", args.avoider, "--mavlink-host", args.mavlink_host]
    for flag, value in (("--base-port", args.base_port), ("--wind-seed", args.wind_seed), ("--signing-key", args.signing_key),
                        ("--zenoh-tls", args.zenoh_tls), ("--zenoh-member", args.zenoh_member), ("--duration", args.duration)):
        if value is not None:
            out += [flag, str(value)]
    out += [flag for flag, off in (("--no-signing", args.signing_key is None), ("--no-zenoh-tls", args.zenoh_tls is None)) if off]
    return out + ["--insecure"] + [flag for flag, on in (("--until-done", args.until_done), ("--stats", args.stats)) if on]


def _secret(path: str | None) -> bytes | None:
    from utm_protocol.signing import read_key

    if path is None:
        return None
    try:
        return read_key(path)
    except ValueError as exc:
        raise CliError(f"--signing-key {exc}") from None


def _close_within(fleet, seconds: float) -> bool:
    """Close the fleet's sockets and zenoh session; False when that did not finish in `seconds`."""
    closer = threading.Thread(target=fleet.close, name="fleet-close", daemon=True)
    closer.start()
    closer.join(seconds)
    return not closer.is_alive()


def run_router(args: argparse.Namespace) -> int:
    from utm_protocol.bus import default_endpoint, make_config

    from utm_protocol.security import chosen_credentials

    args.zenoh_tls = _as_argument(chosen_credentials(args.zenoh_tls, args.no_zenoh_tls))
    creds = _credentials(args, "router")
    listen = args.listen or [default_endpoint(creds)]
    try:
        session = zenoh.open(make_config(listen, args.connect, mode="router", credentials=creds))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except zenoh.ZError as exc:
        raise CliError(f"cannot open the zenoh router: {zenoh_error(exc)}") from None
    secured = f", TLS as member {creds.member.name!r} with access control" if creds else ""
    print(f"zenoh router listening on {', '.join(listen)}{secured} (Ctrl-C stops)", flush=True)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    try:
        while not stop:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    session.close()
    return 0


def _agent_range(text: str) -> tuple[int, int]:
    try:
        low, high = (int(x) for x in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a range LO-HI such as 3-8") from None
    if not 2 <= low <= high <= 10:
        raise argparse.ArgumentTypeError(f"{text!r}: needs 2 <= LO <= HI <= 10")
    return low, high


def _policy_list(text: str) -> tuple[str, ...]:
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    unknown = [x for x in names if x not in POLICIES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown policy {', '.join(unknown)} (choose from {', '.join(POLICIES)})")
    return names


def add_avoider_commands(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="{train,distill,eval,cases,select}")
    train_p = sub.add_parser("train", help="train the policy with PPO (resumes from DIR/checkpoint.pt)")
    train_p.add_argument("--out", default="avoider-training", help="directory for the checkpoint, snapshots/, log.csv and curve.png")
    train_p.add_argument("--iterations", type=int, default=400)
    train_p.add_argument("--seed", type=int, default=0)
    train_p.add_argument("--weights", default=None, help="also write the final weights here (and their provenance beside them)")
    train_p.add_argument("--warm-start", type=int, default=0, metavar="STEPS",
                         help="first imitate ORCA (pyrvo) for STEPS decisions per agent count (default 0: no warm start)")
    train_p.add_argument("--init", default=None, metavar="WEIGHTS",
                         help="start from these weights (e.g. the shipped ones) and fine-tune gently; ignored when resuming")
    train_p.add_argument("--agents", type=_agent_range, default=None, metavar="LO-HI",
                         help="agents per case drawn uniformly from LO-HI (2 <= LO <= HI <= 10) instead of the 2-4 then 2-10 curriculum")
    train_p.add_argument("--course", action="store_true",
                         help="train behind the conflict detection the drl avoider flies with: the policy learns the encounters with movers")
    train_p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    train_p.add_argument("--collision-reward", type=float, default=-0.25, help="reward of a collision (default GA3C-CADRL's -0.25)")
    add_regime_options(train_p, "train for")
    train_p.add_argument("--quiet", action="store_true")
    distill_p = sub.add_parser("distill", help="teach the bare policy what the drl avoider does (DAgger; resumes from DIR/checkpoint.pt)")
    distill_p.add_argument("--out", default="avoider-distill", help="directory for the checkpoint, labels.npz, snapshots/ and log.csv")
    distill_p.add_argument("--rounds", type=int, default=16)
    distill_p.add_argument("--steps", type=int, default=300, help="environment steps per round and agent count (default 300)")
    distill_p.add_argument("--envs", type=int, default=16, help="environments side by side (default 16)")
    distill_p.add_argument("--seed", type=int, default=31)
    distill_p.add_argument("--init", default=None, metavar="WEIGHTS",
                           help="the network to start from (default: the regime's shipped bare policy); ignored when resuming")
    distill_p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    distill_p.add_argument("--epochs", type=int, default=3, help="passes over every label so far in each round (default 3)")
    distill_p.add_argument("--fit-labels", type=int, default=0, metavar="N",
                           help="each round fits on N labels drawn from every round's so far, not on all of them: a label is "
                                "seen about as often in round 20 as in round 2 (default 0: all)")
    distill_p.add_argument("--lr", type=float, default=3e-4, help="Adam's learning rate for each round's fit (default 3e-4)")
    distill_p.add_argument("--safe-labels", action="store_true",
                           help="with --unsafe-weight: a label the teacher's filter would not let stand is the nearest action it would")
    distill_p.add_argument("--mistake-weight", type=float, default=1.0, metavar="W",
                           help="with --unsafe-weight: the labels where the student flew an action the filter would not let stand weigh at least W (default 1)")
    distill_p.add_argument("--student-first", action="store_true",
                           help="the student flies from the first round, for an --init that already flies well (default: the teacher flies the first)")
    distill_p.add_argument("--override-weight", type=float, default=1.0, metavar="W",
                           help="weight of the labels where the teacher's safety filter overrode its policy (default 1)")
    distill_p.add_argument("--teacher-pad", type=float, default=0.0, metavar="M",
                           help="metres added to the teacher's radius, so it keeps clearance for the student's imitation errors (default 0)")
    distill_p.add_argument("--teacher", choices=("drl", "geometric", "actions"), default="drl",
                           help="drl: the drl avoider (default); geometric: its course turning round every conflict itself; "
                                "actions: the same, with the clear action of the policy's own that makes the most progress")
    distill_p.add_argument("--detour", action="store_true",
                           help="the teacher keeps the drl avoider's detour, and the student is shown the goal the detour shows it")
    distill_p.add_argument("--unsafe-weight", type=float, default=0.0, metavar="W",
                           help="also keep the student's probability off the actions the teacher's safety filter would not let "
                                "stand, W times -log(1 - p) in the loss (default 0: the teacher's label alone)")
    distill_p.add_argument("--label-near", type=float, default=0.0, metavar="T",
                           help="also label every decision with something within T of the learner (seconds of flight; metres in "
                                "the ga3c regime), not only those in conflict and a tenth of the rest (default 0)")
    distill_p.add_argument("--near-label-weight", type=float, default=1.0, metavar="W",
                           help="weight of the imitation of the labels --label-near adds (default 1; 0: they teach only which "
                                "actions are unsafe, with --unsafe-weight)")
    distill_p.add_argument("--wall-points", type=float, default=0.0, metavar="S",
                           help="also show the student each block's sides: the points of its boundary S seconds of its flight "
                                "either way round from its closest point (default 0: as --init was shown them)")
    distill_p.add_argument("--nearness", type=float, default=0.0, metavar="S",
                           help="the student also reads exp(-gap / S) of each other it senses, gaps in seconds of flight, its "
                                "weights for it starting at zero (default 0: as --init reads them)")
    distill_p.add_argument("--hidden", type=int, default=0, metavar="H",
                           help="grow the network's LSTM to H units, deciding as --init did until trained (default 0: as --init)")
    distill_p.add_argument("--width", type=int, default=0, metavar="W",
                           help="grow its two fully connected layers to W units each, the same way (default 0: as --init)")
    distill_p.add_argument("--course", action="store_true",
                           help="the student flies behind the drl avoider's course and learns only the decisions in conflict "
                                "(the network of drl; --init defaults to its shipped weights)")
    add_regime_options(distill_p, "distill for")
    distill_p.add_argument("--quiet", action="store_true")
    eval_p = sub.add_parser("eval", help="evaluate a policy on a case file")
    eval_p.add_argument("--cases", required=True, help="JSON {\"cases\": [[[sx, sy, gx, gy, pref_speed, radius], ...], ...]}")
    eval_p.add_argument("--policy", default="drl", choices=POLICIES,
                        help="drl: the learned policy behind conflict detection, with its detour and the safety filter (default); "
                             "drl-raw: the policy alone")
    eval_p.add_argument("--dt", type=float, default=None, help="simulation step (default: the --scenario's control period, else 0.05 s)")
    eval_p.add_argument("--scenario", default=None, metavar="FILE",
                        help="fly as this scenario's vehicles: its [vehicles] sensing_range and control rate (default 8 m, 20 Hz)")
    eval_p.add_argument("--quiet", action="store_true", help="no progress bar")
    eval_p.add_argument("--limit", type=int, default=None, help="evaluate only the first N cases")
    eval_p.add_argument("--baselines", type=_policy_list, default=("orca", "straight"), metavar="A,B",
                        help="policies to run on the same cases for comparison (default orca,straight)")
    eval_p.add_argument("--weights", default=None, metavar="FILE",
                        help="the learned policy's weights for drl and drl-raw: a weights file or a training checkpoint.pt "
                             "(default: the shipped ones)")
    eval_p.add_argument("--jobs", type=int, default=1, help="processes to share the cases (default 1)")
    eval_p.add_argument("--draw-seed", type=int, default=0, metavar="S",
                        help="seed the agents' random draws differently: another draw of the same policies on the same cases (default 0)")
    eval_p.add_argument("--regime", default="uav", choices=("uav", "ga3c"),
                        help="whose shipped weights drl and drl-raw fly without --weights: the UAV regime's (the vehicles', default) "
                             "or GA3C-CADRL's (for its test cases)")
    eval_p.add_argument("--json", action="store_true")
    cases_p = sub.add_parser("cases", help="write encounter cases of our own generator (validation cases) in the eval format")
    cases_p.add_argument("--agents", type=int, required=True, help="agents per case (2-10)")
    cases_p.add_argument("--count", type=int, default=300)
    cases_p.add_argument("--seed", type=int, default=0)
    cases_p.add_argument("--out", required=True, help="the JSON file to write")
    add_regime_options(cases_p, "cases of")
    select_p = sub.add_parser("select", help="fly training snapshots as the drl avoider on validation cases and keep the best",
                              description="Fly each snapshot on every --cases file and rank them, best first: by failed cases "
                                          "(collisions and stuck, over all the files), then by the extra time to goal, the mean "
                                          "of its p50, p75 and p90 over each file's solved cases, summed over the files.")
    select_p.add_argument("snapshots", nargs="+", help="weights files, e.g. DIR/snapshots/iteration-*.pt")
    select_p.add_argument("--cases", action="append", required=True, help="a case file to score on (repeatable)")
    select_p.add_argument("--weights", default=None, help="copy the best snapshot here, with the scores beside it")
    select_p.add_argument("--policy", default="drl", choices=("drl", "drl-raw"),
                          help="fly the snapshots as the drl avoider (default) or as the bare policy")
    select_p.add_argument("--jobs", type=int, default=1, help="processes to share the cases (default 1)")
    select_p.add_argument("--scenario", default=None, metavar="FILE",
                          help="fly as this scenario's vehicles: its sensing_range and control rate (default 8 m, 20 Hz)")
    select_p.add_argument("--json", action="store_true")
    soup_p = sub.add_parser("soup", help="average the weights of networks of one size and settings (a model soup)",
                            description="Write the mean of the snapshots' parameters (e.g. the late rounds of distill runs from one "
                                        "network) as a weights file, and the .npz the vehicles fly beside it.")
    soup_p.add_argument("snapshots", nargs="+", help="weights files, e.g. DIR/snapshots/round-*.pt")
    soup_p.add_argument("--out", required=True, help="the .pt file to write")
    p.set_defaults(func=run_avoider)


def add_regime_options(p: argparse.ArgumentParser, what: str) -> None:
    from sim_vehicles.avoider.regime import REGIMES

    p.add_argument("--regime", default="ga3c", choices=REGIMES,
                   help=f"the vehicles to {what}: ga3c (GA3C-CADRL's agents: 0.5-1.5 m/s, 0.2-0.8 m, 10 Hz; default) or uav "
                        "(the --scenario's vehicles, by default ours: 1-5 m/s, 0.6 m, 8 m sensing, 20 Hz, with movers, "
                        "mixed speeds and static rectangles)")
    p.add_argument("--scenario", default=None, metavar="FILE", help="the scenario whose vehicles the uav regime takes")


def _regime(args: argparse.Namespace):
    from sim_vehicles.avoider.regime import regime_named

    return regime_named(args.regime, load_scenario(args.scenario) if args.scenario else None)


def run_avoider(args: argparse.Namespace) -> int:
    handler = {"train": _train, "distill": _distill, "eval": _evaluate, "cases": _write_cases, "select": _select,
               "soup": _soup}[args.action]
    try:
        return handler(args, args.argv[1:])
    except (OSError, ValueError) as exc:
        raise CliError(str(exc)) from None


def _provenance(argv: list[str]) -> dict:
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip() or "unknown"
    return {"command": "sim-vehicles avoider " + " ".join(argv), "commit": commit}


def _soup(args: argparse.Namespace, argv: list[str]) -> int:
    from pathlib import Path

    from sim_vehicles.avoider.soup import write_soup

    flown = write_soup([Path(p) for p in args.snapshots], Path(args.out))
    print(f"the mean of {len(args.snapshots)} networks: {args.out} (the vehicles fly {flown})")
    return 0


def _train(args: argparse.Namespace, argv: list[str]) -> int:
    from pathlib import Path

    from sim_vehicles.avoider.train import TrainConfig, train

    cfg = TrainConfig(iterations=args.iterations, seed=args.seed, warm_start=args.warm_start, threads=args.threads,
                      agents=args.agents, course=args.course, regime=args.regime, scenario=args.scenario,
                      collision_reward=args.collision_reward)
    cfg.vehicles()  # a bad --scenario is refused before anything is written
    if args.init and not Path(args.init).is_file():
        raise ValueError(f"--init {args.init}: no such weights file")
    checkpoint = train(Path(args.out), cfg, not args.quiet, Path(args.weights) if args.weights else None, _provenance(argv),
                       Path(args.init) if args.init else None)
    print(f"checkpoint {checkpoint}; log {Path(args.out) / 'log.csv'}; curve {Path(args.out) / 'curve.png'}")
    return 0


def _distill(args: argparse.Namespace, argv: list[str]) -> int:
    import json
    from pathlib import Path

    from sim_vehicles.avoider.distill import DistillConfig, distill
    from sim_vehicles.avoider.drl import weights_for

    regime = _regime(args)  # a bad --scenario is refused before anything is written
    init = Path(args.init) if args.init else weights_for(course=args.course, regime=args.regime).with_suffix(".pt")
    if not init.is_file():
        raise ValueError(f"--init {init}: no such weights file")
    if min(args.rounds, args.steps, args.envs, args.threads, args.epochs) < 1:
        raise ValueError("--rounds, --steps, --envs, --threads and --epochs must be at least 1")
    if not 1 <= args.mistake_weight < 100:
        raise ValueError(f"--mistake-weight {args.mistake_weight}: must be at least 1 (such a label weighs at least W) and under 100")
    if (args.safe_labels or args.mistake_weight != 1.0) and not args.unsafe_weight:
        raise ValueError("--safe-labels and --mistake-weight read the teacher's unsafe marks: give --unsafe-weight too")
    if args.fit_labels < 0:
        raise ValueError(f"--fit-labels {args.fit_labels}: must be at least 0 (0: every label)")
    if not 0 < args.lr < 1:
        raise ValueError(f"--lr {args.lr}: must be above 0 and below 1")
    if not args.override_weight > 0:
        raise ValueError(f"--override-weight {args.override_weight}: must be positive")
    if not 0 <= args.teacher_pad < 10:
        raise ValueError(f"--teacher-pad {args.teacher_pad}: must be at least 0 m and under 10 m")
    if not 0 <= args.unsafe_weight < 100:
        raise ValueError(f"--unsafe-weight {args.unsafe_weight}: must be at least 0 and under 100")
    if not 0 <= args.label_near <= 10:
        raise ValueError(f"--label-near {args.label_near}: must be at least 0 (0: none) and at most 10")
    if not 0 <= args.near_label_weight < 100:
        raise ValueError(f"--near-label-weight {args.near_label_weight}: must be at least 0 and under 100")
    if not 0 <= args.wall_points <= 5:
        raise ValueError(f"--wall-points {args.wall_points}: must be at least 0 s (0: none) and at most 5 s")
    if not 0 <= args.nearness <= 5:
        raise ValueError(f"--nearness {args.nearness}: must be at least 0 s (0: none) and at most 5 s")
    if not (0 <= args.hidden <= 512 and 0 <= args.width <= 2048):
        raise ValueError(f"--hidden {args.hidden} / --width {args.width}: must be 0 (as --init) to 512 / 0 to 2048")
    if args.detour and args.course:
        raise ValueError("--detour and --course: the network behind the course is taught without the detour (the course steers to the goal)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "provenance.json").write_text(json.dumps(_provenance(argv), indent=2))
    cfg = DistillConfig(rounds=args.rounds, steps=args.steps, envs=args.envs, seed=args.seed, threads=args.threads,
                        epochs=args.epochs, override_weight=args.override_weight, teacher=args.teacher, course=args.course,
                        teacher_pad=args.teacher_pad, detour=args.detour, nearness=args.nearness,
                        unsafe_weight=args.unsafe_weight, label_near=args.label_near,
                        near_label_weight=args.near_label_weight, wall_points=args.wall_points,
                        lr=args.lr, student_first=args.student_first, safe_labels=args.safe_labels,
                        mistake_weight=args.mistake_weight, hidden=args.hidden, width=args.width,
                        fit_labels=args.fit_labels)
    checkpoint = distill(out, regime, cfg, init, progress=(lambda _: None) if args.quiet else print)
    print(f"checkpoint {checkpoint}; snapshots {out / 'snapshots'}; log {out / 'log.csv'}")
    return 0


def _flown_as(args: argparse.Namespace) -> tuple[float, float]:
    """(control period, sensing range) of the --scenario's vehicles, or the defaults (0.05 s, 8 m)."""
    from sim_vehicles.avoider.evaluate import SENSING_RANGE

    vehicles = load_scenario(args.scenario).vehicles if args.scenario else None
    return (1.0 / vehicles.control_rate_hz, vehicles.sensing_range) if vehicles else (0.05, SENSING_RANGE)


def _evaluate(args: argparse.Namespace, argv: list[str]) -> int:
    from sim_vehicles.avoider.evaluate import evaluate_file, format_metrics

    if args.draw_seed < 0:
        raise ValueError(f"--draw-seed {args.draw_seed}: must be at least 0")
    period, sensing_range = _flown_as(args)
    dt = args.dt if args.dt is not None else period
    metrics = evaluate_file(args.cases, args.policy, dt, args.limit, args.baselines, weights=args.weights,
                            sensing_range=sensing_range, progress=not args.quiet, jobs=max(args.jobs, 1), regime=args.regime,
                            draw_seed=args.draw_seed)
    print(__import__("json").dumps(metrics) if args.json else format_metrics(metrics))
    return 0


def _write_cases(args: argparse.Namespace, argv: list[str]) -> int:
    import json
    from pathlib import Path

    from sim_vehicles.avoider.selection import encounter_cases

    if not 2 <= args.agents <= 10 or args.count < 1:
        raise ValueError(f"needs 2 <= --agents <= 10 and --count >= 1 (got {args.agents} and {args.count})")
    from sim_vehicles.avoider.evaluate import case_to_json

    regime = _regime(args)
    cases = encounter_cases(args.agents, args.count, args.seed, regime.decision_period if regime.name != "ga3c" else 0.05, regime)
    Path(args.out).write_text(json.dumps({"generator": _provenance(argv), "regime": regime.name, "cases": [case_to_json(c) for c in cases]}))
    print(f"{len(cases)} cases of {args.agents} agents -> {args.out}")
    return 0


def _select(args: argparse.Namespace, argv: list[str]) -> int:
    import json
    import shutil
    from pathlib import Path

    from sim_vehicles.avoider.evaluate import load_cases
    from sim_vehicles.avoider.selection import select

    case_sets = [load_cases(path) for path in args.cases]
    snapshots = [Path(s) for s in args.snapshots]
    missing = [str(s) for s in snapshots if not s.is_file()]
    if missing:
        raise ValueError(f"no such snapshot: {', '.join(missing)}")
    show = None if args.json else (lambda s: print(f"{s.snapshot}: failed {s.failed}, extra {s.extra:.3f} s {list(s.detail)}", flush=True))
    dt, sensing = _flown_as(args)
    scores = select(snapshots, case_sets, dt, progress=show, sensing_range=sensing, policy=args.policy, jobs=max(args.jobs, 1))
    table = [{"snapshot": str(s.snapshot), "failed": s.failed, "extra_s": round(s.extra, 3), "per_file": list(s.detail)} for s in scores]
    if args.weights:
        from sim_vehicles.avoider import weights

        out = Path(args.weights)
        out.parent.mkdir(parents=True, exist_ok=True)
        if scores[0].snapshot.suffix == out.suffix:
            shutil.copyfile(scores[0].snapshot, out)
        weights.save_numpy(weights.load(scores[0].snapshot), out)  # the copy the vehicles fly
        out.with_suffix(".json").write_text(json.dumps({**_provenance(argv), "cases": args.cases, "scores": table}, indent=2))
    print(json.dumps(table) if args.json else f"best: {scores[0].snapshot}" + (f" -> {args.weights}" if args.weights else ""))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-vehicles", description="Simulated point-mass UAVs on MAVLink and zenoh (SITL), and their learned avoider.",
                                epilog="`sim-vehicles SCENARIO ...` is short for `sim-vehicles fly SCENARIO ...`.")
    sub = p.add_subparsers(dest="command", required=True, metavar="{fly,router,avoider}")
    add_fleet_arguments(sub.add_parser("fly", help="run a scenario's vehicles and dynamic obstacles (the default command)"))
    router = sub.add_parser("router", help="a zenoh router joining fleets and stations on several hosts")
    router.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="default tcp/127.0.0.1:7447 (tls/127.0.0.1:7447 with --zenoh-tls; beyond loopback only with it)")
    router.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to join (repeatable)")
    add_zenoh_tls_arguments(router, "router")
    router.set_defaults(func=run_router)
    add_avoider_commands(sub.add_parser("avoider", help="train, evaluate and select the learned avoider"))
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] not in COMMANDS and argv[0] not in ("-h", "--help"):
        argv = ["fly", *argv]  # `sim-vehicles SCENARIO ...`, as before subcommands
    args = build_parser().parse_args(argv)
    args.argv = argv
    return exits.run(lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
