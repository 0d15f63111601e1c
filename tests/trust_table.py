"""The trust page's table: every attack of the two trust rounds, against real processes, counted.

    python -m tests.trust_table [--frames 100000] [--payloads 10000] [--out table.md]

Three parts. Vehicles alone: fuzzed MAVLink frames at a signed and an unsigned fleet, then whether it
still lives and answers. Two flights of `gcs fly` against hand-started `sim-vehicles fly` (unsigned
MAVLink with plain zenoh, and signed with TLS), on a small world whose wind changes every 5 s: first
single crafted inputs, three seconds apart, each with the station's CPU measured in the seconds after
it; then the floods (fuzzed frames at the station, malformed zenoh payloads, page loads of the live
map), during which the flight must go on. A flight ended early is one whose `gcs fly` did not exit 0
with every UAV arrived. Last, thirty extreme scenario files, each to be refused in one line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from gcs.link import MavlinkClient
from tests.helpers.attacks import fuzzed_frames, poison_station, poison_vehicles
from tests.helpers.extremes import EXTREMES
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import free_base_port, free_port, stop_process
from planner.scenario import load_scenario
from utm_protocol import credentials
from utm_protocol.bus import Bus, make_config
from utm_protocol.messages import Forecast, State, encode_forecast, encode_state
from utm_protocol.ports import Ports
from utm_protocol.signing import new_key, read_key

CPU_LIMIT, CPU_SECONDS = 0.5, 2.0  # the goal: no single input keeps the station above half a core for more than 2 s
TICK_HZ = os.sysconf("SC_CLK_TCK")


@dataclass
class Row:
    what: str
    attempts: int
    crashes: int = 0
    wedged: int = 0
    ended_early: int = 0
    cpu_over_s: float | None = None  # the longest stretch the station spent above CPU_LIMIT after the input
    cpu_peak: float = 0.0  # its highest share of a core then (a quarter-second sample)

    def cells(self) -> list[str]:
        cpu = "-" if self.cpu_over_s is None else f"{self.cpu_over_s:.1f} s (peak {self.cpu_peak:.0%})"
        return [self.what, str(self.attempts), str(self.crashes), str(self.wedged), str(self.ended_early), cpu]


@dataclass
class CpuWatch:
    """Samples a process's CPU share every 0.25 s on a thread of its own."""

    pid: int
    samples: list[tuple[float, float]] = field(default_factory=list)  # (wall, share of a core since the last sample)
    running: bool = True

    def start(self) -> "CpuWatch":
        threading.Thread(target=self._run, daemon=True).start()
        return self

    def _ticks(self) -> int:
        with open(f"/proc/{self.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])

    def _run(self) -> None:
        try:
            last, at = self._ticks(), time.time()
            while self.running:
                time.sleep(0.25)
                ticks, now = self._ticks(), time.time()
                self.samples.append((now, (ticks - last) / TICK_HZ / (now - at)))
                last, at = ticks, now
        except (OSError, IndexError, ValueError):
            return  # the process is gone

    def peak(self, since: float, until: float) -> float:
        return max((share for wall, share in self.samples if since <= wall <= until), default=0.0)

    def longest_over(self, since: float, until: float) -> float:
        longest = run = 0.0
        for wall, share in self.samples:
            if since <= wall <= until:
                run = run + 0.25 if share > CPU_LIMIT else 0.0
                longest = max(longest, run)
        return longest


def dynamic_world(directory: Path) -> Path:
    """scenarios/small.toml, slower (the flight lasts long enough for every attack) and with a wind that changes."""
    text = (SCENARIOS / "small.toml").read_text().replace("max_speed = 1.0", "max_speed = 0.15")
    text = text.replace("zeta = 7.0", "zeta = 7.0\nupdate_period_s = 5.0")
    path = directory / "trust-world.toml"
    path.write_text(text)
    return path


def vehicles_alone(frames: int, signed: bool, home: Path) -> Row:
    key = home / "fleet.key"
    new_key(key, force=True)
    base = free_base_port()
    ports = Ports.from_base(base, 3)
    args = ["--signing-key", str(key)] if signed else ["--insecure"]
    fleet = subprocess.Popen([sys.executable, "-m", "sim_vehicles", "fly", str(SCENARIOS / "small.toml"), "--base-port", str(base),
                              "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--quiet", "--no-zenoh-tls", *args],
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(home))
    row = Row(f"{frames} fuzzed MAVLink frames at a vehicle, {'signed' if signed else 'unsigned'} fleet", frames)
    try:
        with MavlinkClient(ports.gcs_remote, secret=read_key(key) if signed else None) as client:
            client.wait_heartbeats([1], timeout=60)
            address = client.vehicles[1].address
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for k, frame in enumerate(fuzzed_frames(random.Random(16), frames)):
                    s.sendto(frame, address)
                    if k % 500 == 499:
                        time.sleep(0.05)
            time.sleep(1.0)
            row.crashes = int(fleet.poll() is not None)
            beat = client.vehicles[1].last_heartbeat
            time.sleep(3.0)
            answers = client.vehicles[1].last_heartbeat > beat
            try:
                answers = answers and client.command(1, 512, 0, retries=4) == 0  # REQUEST_MESSAGE (HEARTBEAT): accepted
            except Exception:  # noqa: BLE001 - no answer is the finding
                answers = False
            row.wedged = int(not answers)
    finally:
        stop_process(fleet)
    return row


def _env(home: Path) -> dict:
    return {**os.environ, "XDG_CONFIG_HOME": str(home / "config"), "XDG_DATA_HOME": str(home / "data"), "PYTHONUNBUFFERED": "1"}


class TrustFlight:
    """`sim-vehicles fly` and `gcs fly --map` against it, by hand, on free loopback ports."""

    def __init__(self, world: Path, home: Path, secured: bool) -> None:
        self.secured, self.home = secured, home
        self.scenario = load_scenario(world)
        self.base = free_base_port()
        self.ports = Ports.from_base(self.base, 3)
        self.zenoh = f"{'tls' if secured else 'tcp'}/127.0.0.1:{free_port()}"
        self.map_port = free_port()
        self.key, self.credentials = home / "fleet.key", home / "zenoh"
        if secured:
            new_key(self.key, force=True)
            credentials.init(self.credentials, force=True)
        fleet_args = ["--signing-key", str(self.key), "--zenoh-tls", str(self.credentials)] if secured else ["--insecure"]
        station_args = ["--signing-key", str(self.key), "--zenoh-tls", str(self.credentials)] if secured else ["--insecure"]
        self.fleet = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicles", "fly", str(world), "--base-port", str(self.base), "--zenoh-listen", self.zenoh,
             "--quiet", *fleet_args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(home))
        self.station = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", str(world), "--gcs-port", str(self.ports.gcs_remote), "--zenoh-connect", self.zenoh,
             "--db", str(home / "history.sqlite"), "--out", str(home / "out"), "--map", str(self.map_port), "--connect-timeout", "120",
             *station_args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(home))
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.station.stdout), daemon=True).start()
        self.cpu = CpuWatch(self.station.pid).start()
        self.bus = Bus(make_config([], [self.zenoh], credentials=credentials.load(self.credentials, "fleet") if secured else None))

    def wait_started(self, timeout: float = 180.0) -> None:
        deadline = time.time() + timeout
        while time.time() < deadline and not any("missions started" in line for line in self.lines):
            if self.station.poll() is not None:
                raise RuntimeError("gcs fly ended before its missions started:\n" + "".join(self.lines[-30:]))
            time.sleep(0.2)

    def single(self, row: Row, attack) -> Row:
        """One crafted input; the station's CPU over the 3 s after it."""
        began = time.time()
        attack()
        time.sleep(3.0)
        row.cpu_over_s, row.cpu_peak = self.cpu.longest_over(began, time.time()), self.cpu.peak(began, time.time())
        row.crashes = int(self.station.poll() is not None and self.station.returncode != 0)
        return row

    def finish(self) -> tuple[int, str]:
        """How many UAVs did not arrive (all of them when `gcs fly` did not exit 0 with a report), and its last lines."""
        try:
            self.station.wait(timeout=600)
        finally:
            self.cpu.running = False
            self.bus.close()
            stop_process(self.station)
            stop_process(self.fleet)
        report = self.home / "out" / "report.json"
        uavs = json.loads(report.read_text())["uavs"] if report.is_file() else []
        missing = sum(u["outcome"] != "completed" for u in uavs) if uavs and self.station.returncode in (0, 1) else 3
        return missing, "".join(self.lines[-15:])


def forged_states(flight: TrustFlight) -> None:
    """Nine "done" states at the goals, far from where the UAVs are (once: exit 0, "all reached", after 58 m)."""
    for k in range(9):
        uav = flight.scenario.uavs[k % len(flight.scenario.uavs)]
        flight.bus.put(f"utm/vehicle/{uav.id}/state",
                       encode_state(State("vehicle", uav.id, 1.0 + k, uav.goal, (0.0, 0.0), uav.radius, "done")))


def forecast_bomb(flight: TrustFlight) -> None:
    """A forecast of the flight's own grid whose sequence number is 2^31 - 1."""
    scenario, w = flight.scenario, flight.scenario.wind
    bomb = Forecast(scenario.name, scenario.bounds, w.rows, w.cols, w.zeta, scenario.current_wind(), 2**31 - 1, 10.0)
    flight.bus.put("utm/wind/forecast", encode_forecast(bomb))


def huge_payload(flight: TrustFlight) -> None:
    flight.bus.put("utm/vehicle/1/state", b"{" + b" " * 10_000_000 + b"}")


def deep_payload(flight: TrustFlight) -> None:
    flight.bus.put("utm/vehicle/2/state", b'{"v":1,"x":' + b"[" * 30_000 + b"]" * 30_000 + b"}")


def long_tracked(flight: TrustFlight) -> None:
    state = {"v": 1, "kind": "vehicle", "id": 3, "t": 1.0, "p": [0, 0], "vel": [0, 0], "r": 0.3, "status": "flying",
             "tracked": [["vehicle", k] for k in range(10**6)]}
    flight.bus.put("utm/vehicle/3/state", json.dumps(state).encode())


def relay_heartbeats(flight: TrustFlight) -> None:
    """Vehicle 1's signed heartbeats, heard on its unused API port, relayed to the station for 2 s."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as relay:
        relay.bind(("127.0.0.1", flight.ports.api_port(0)))
        relay.settimeout(0.2)
        deadline = time.time() + 2.0
        while time.time() < deadline:
            try:
                data, _ = relay.recvfrom(65535)
                relay.sendto(data, ("127.0.0.1", flight.ports.gcs_remote))
            except TimeoutError:
                pass


def map_storm(flight: TrustFlight, loads: int = 150) -> None:
    for _ in range(loads):
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{flight.map_port}/", timeout=10) as page:
                page.read()
        except OSError:
            pass


def zenoh_flood(flight: TrustFlight, payloads: int) -> None:
    rng = random.Random(14)
    keys = ["utm/vehicle/{}/state", "utm/obstacle/{}/state", "utm/vehicle/{}/mission", "utm/wind/forecast"]
    values = [None, True, "x", [], {}, [1.0], float("nan"), 1e308, -1, 2**70, "NaN"]
    for k in range(payloads):
        kind = rng.randrange(4)
        if kind == 0:
            payload = json.dumps({"v": 1, "kind": "vehicle", "id": rng.randrange(1, 4), "t": rng.choice(values), "p": [0, 0]}).encode()
        elif kind == 1:
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 200)))
        elif kind == 2:
            payload = b"[" * rng.choice([1, 1000, 100_000])
        else:
            payload = b"{" + b" " * (2_000_000 if k % 500 == 0 else rng.choice([10, 100_000])) + b"}"  # small and huge
        flight.bus.put(rng.choice(keys).format(rng.randrange(1, 4)), payload)
        if k % 200 == 199:
            time.sleep(0.05)


def station_frames(flight: TrustFlight, frames: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for k, frame in enumerate(fuzzed_frames(random.Random(17), frames, source=201)):  # a tool's id: heard, never believed
            s.sendto(frame, ("127.0.0.1", flight.ports.gcs_remote))
            if k % 500 == 499:
                time.sleep(0.05)


def one_flight(world: Path, secured: bool, frames: int, payloads: int, home: Path) -> list[Row]:
    name = "signed MAVLink, zenoh TLS (a fleet member attacks)" if secured else "unsigned MAVLink, plain zenoh"
    flight = TrustFlight(world, home, secured)
    rows: list[Row] = []
    try:
        flight.wait_started()
        singles = [("forged \"done\" states (9)", 9, lambda: forged_states(flight)),
                   ("the forecast bomb (sequence 2^31 - 1)", 1, lambda: forecast_bomb(flight)),
                   ("a 10 MB zenoh payload", 1, lambda: huge_payload(flight)),
                   ("a 30000-deep JSON payload", 1, lambda: deep_payload(flight)),
                   ("a state tracking 10^6 objects", 1, lambda: long_tracked(flight))]
        if secured:
            singles += [("timestamp poisoning, vehicles and station (12 datagrams)", 12,
                         lambda: (poison_vehicles([flight.ports.gcs_local_base + i for i in range(3)], 2),
                                  poison_station(flight.ports.gcs_remote, [1, 2, 3], 1))),
                        ("a vehicle's signed heartbeats relayed to the station (2 s)", 2, lambda: relay_heartbeats(flight))]
        for what, attempts, attack in singles:
            rows.append(flight.single(Row(f"{name}: {what}", attempts), attack))
        floods = [(f"{frames} fuzzed MAVLink frames at the station", frames, lambda: station_frames(flight, frames)),
                  (f"{payloads} malformed zenoh payloads (small and up to 2 MB)", payloads, lambda: zenoh_flood(flight, payloads)),
                  ("150 page loads of the live map", 150, lambda: map_storm(flight))]
        for what, attempts, attack in floods:
            row = Row(f"{name}: {what}", attempts)
            attack()
            if flight.station.poll() is not None:  # over before the flood was: it did not meet all of it in flight
                row.what += " (the flight had ended before the flood did)"
                row.crashes = int(flight.station.returncode != 0)
            rows.append(row)
    finally:
        missing, tail = flight.finish()
    for row in rows:
        row.ended_early, row.wedged = int(missing > 0), missing
    if missing:
        print(f"the flight ({name}) did not complete:\n{tail}", file=sys.stderr)
    return rows


def extreme_scenarios(home: Path) -> Row:
    row = Row(f"{len(EXTREMES)} extreme scenario files (`planner plan`)", len(EXTREMES))
    for text in EXTREMES.values():
        path = home / "extreme.toml"
        path.write_text(text)
        done = subprocess.run([sys.executable, "-m", "planner", "plan", str(path)], capture_output=True, text=True, cwd=ROOT,
                              timeout=300, env=_env(home))
        row.crashes += int(done.returncode != 2 or "Traceback" in done.stderr or len(done.stderr.strip().splitlines()) != 1)
    return row


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            return next(line.split(":", 1)[1].strip() for line in info if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.machine()


def table(rows: list[Row], seconds: float) -> str:
    head = ["input", "attempts", "crashes", "wedged vehicles", "flights ended early", f"station CPU > {CPU_LIMIT:.0%} after it"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r.cells()) + " |" for r in rows]
    machine = f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    lines.append(f"\n`python -m tests.trust_table` on {machine}, {time.strftime('%Y-%m-%d')}, {seconds / 60:.1f} min.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="fuzzed MAVLink frames per target (default 100000)")
    parser.add_argument("--payloads", type=int, default=10_000, help="malformed zenoh payloads per flight (default 10000)")
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    args = parser.parse_args(argv)
    began = time.time()
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="utm-trust-") as scratch:
        scratch = Path(scratch)
        world = dynamic_world(scratch)
        for signed in (False, True):
            rows.append(vehicles_alone(args.frames, signed, scratch / f"alone-{signed}"))
        for secured in (False, True):
            rows += one_flight(world, secured, args.frames, args.payloads, scratch / f"flight-{secured}")
        rows.append(extreme_scenarios(scratch))
    text = table(rows, time.time() - began)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    failed = [r for r in rows if r.crashes or r.wedged or r.ended_early or (r.cpu_over_s or 0.0) > CPU_SECONDS]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
