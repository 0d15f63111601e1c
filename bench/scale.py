"""Fleet scale benchmark (issue: large scale): real-time factor against vehicle count, dense and sparse.

Every vehicle flies with the drl avoider, its MAVLink links serving telemetry and the zenoh bus
carrying every state at the control rate, flat out (a speed-up the fleet cannot reach) for a few
wall seconds once all are in the air. Dense: two groups of vehicles 12 m apart, one flying east
and one flying north, crossing in one square (every vehicle meets the other group). Sparse: a
grid about 90 m apart flying east (as bench/sim.py). A station process listens on the ground-station
port and heartbeats, so every vehicle streams its telemetry to it, and turns off the streams it
does not read, as `gcs` does (``gcs.station.quiet_streams``). In the same run, the same fleet with the
previous release's tracks (one filterpy ``KalmanFilter`` object per neighbour, the peer) and
IR-SIM stepping as many robots with no I/O. Then where a dense step's time goes (tracks, the
vehicles' avoider and dynamics, the bus, MAVLink). Then the fleet as it runs by default, split
over one worker process per core that share only zenoh, on one clock at a given speed-up (the
targets: 100 at 3x, 250 at 1x): the slowest worker's sustained real-time factor and its share of
late steps (a worker that keeps up sustains the speed-up asked; one that cannot falls behind).

Also: planning the generated 250-UAV city (3 km, 30 x 30 regions, beta = 1 m), fresh and through
the database, with both cores.

Run: python bench/scale.py [--counts 10 30 100 250] [--seconds S] [--planning-uavs 250] [--skip-fleet] [--workers N] [--split-at 100:3 250:1]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from sim import free_base, run_irsim, scenario_for as sparse, start_missions  # noqa: E402

from gcs.monitor import Monitor  # noqa: E402
from planner.scenario import parse_scenario  # noqa: E402
from sim_vehicles import tracks  # noqa: E402
from utm_protocol.messages import State  # noqa: E402
from sim_vehicles.fleet import Fleet, FleetOptions  # noqa: E402
from utm_protocol.ports import Ports  # noqa: E402


def dense(count: int):
    """Two groups 12 m apart crossing at right angles: east-bound rows and north-bound columns."""
    half = count // 2
    side = max(int(math.ceil(math.sqrt(half))), 1)
    uavs = []
    for n in range(count):
        group, k = divmod(n, half) if n < 2 * half else (0, n - 2 * half)
        i, j = k % side, k // side
        if group == 0:  # east-bound: starts west of the crossing
            start, goal = (300.0 - 12.0 * i, 400.0 + 12.0 * j), (900.0 - 12.0 * i, 400.0 + 12.0 * j)
        else:  # north-bound: starts south of it
            start, goal = (400.0 + 12.0 * i, 300.0 - 12.0 * j), (400.0 + 12.0 * i, 900.0 - 12.0 * j)
        uavs.append({"id": n + 1, "start": list(start), "goal": list(goal), "radius": 0.6, "max_speed": 5.0})
    return _scenario(f"dense-{count}", uavs)


def _scenario(name: str, uavs: list[dict]):
    data = {"name": name, "world": {"bounds": [0.0, 1600.0, 0.0, 1000.0]}, "wind": {"rows": 1, "cols": 1, "speeds": [[2.0]]},
            "uav": uavs}
    return parse_scenario(data, Path(f"{name}.toml"))


class FilterpyTracks(tracks.TrackTable):
    """The previous release's tracks, the peer: one filterpy KalmanFilter object per neighbour."""

    def ingest_many(self, states, own_position, now, believable=None) -> None:
        from filterpy.kalman import KalmanFilter

        for s in states:
            key = (s.kind, s.id)
            if key == self.own:
                continue
            if tracks.implausible(s, now, tracks.MAX_AHEAD_S) is not None:
                self.disbelieved += 1
                continue
            near = float(np.hypot(*(np.asarray(s.position) - own_position))) <= self.sensing_range + s.radius
            kf = self.filters.get(key)
            if kf is not None and not near:
                del self.filters[key]
            elif kf is not None and s.t > kf.t:
                dt = s.t - kf.t
                kf.F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
                kf.Q = tracks.cv_model(np.array([dt]), self.accel_sigma)[1][0]
                kf.predict()
                kf.update(np.asarray(s.position, dtype=float))
                kf.t, kf.heard, kf.radius = s.t, now, s.radius
            elif kf is None and near:
                kf = self.filters[key] = KalmanFilter(dim_x=4, dim_z=2)
                kf.x = np.array([s.position[0], s.velocity[0], s.position[1], s.velocity[1]], dtype=float)
                kf.H, kf.R = tracks.H.copy(), np.eye(2) * self.position_sigma**2
                kf.P = np.diag([self.position_sigma**2, 1.0, self.position_sigma**2, 1.0])
                kf.t, kf.heard, kf.radius = s.t, now, s.radius
        self._mirror()

    def _mirror(self) -> None:
        """Expose the filters as the arrays the vehicle reads."""
        self.keys = list(self.filters)
        self.row = {key: i for i, key in enumerate(self.keys)}
        self.status = ["flying"] * len(self.keys)
        kfs = list(self.filters.values())
        self.x = np.array([kf.x for kf in kfs]).reshape(-1, 4)
        self.t = np.array([kf.t for kf in kfs])
        self.heard = np.array([kf.heard for kf in kfs])
        self.radius = np.array([kf.radius for kf in kfs])

    def expire(self, t: float):
        stale = [key for key, kf in self.filters.items() if t - kf.heard > self.max_age]
        for key in stale:
            del self.filters[key]
        self._mirror()
        return stale


STATION = """
import sys, time
from gcs.link import MavlinkClient
from gcs.station import quiet_streams
with MavlinkClient(int(sys.argv[1])) as client:  # heartbeats to every vehicle it hears: their telemetry flows to it
    time.sleep(2.0)
    quiet_streams(client, sorted(client.vehicles))  # as `gcs` does: only the streams a station reads
    time.sleep(float(sys.argv[2]))
"""


def run(scenario, seconds: float, peer_tracks: bool = False) -> tuple[float, dict[str, float]]:
    count = len(scenario.uavs)
    ports = Ports.from_base(free_base(count) + 7000, count)
    options = FleetOptions(speedup=10_000.0, ports=ports, listen=[f"tcp/127.0.0.1:{31000 + count}"], obstacles=False, avoider="drl")
    station = subprocess.Popen([sys.executable, "-c", STATION, str(ports.gcs_remote), str(seconds + 30)])
    fleet = Fleet(scenario, options)
    if peer_tracks:
        for v in fleet.vehicles:
            old = v.tracks
            v.tracks = FilterpyTracks(*old.own, old.sensing_range)
            v.tracks.filters = {}
    start_missions(fleet)
    _run_for(fleet, 3.0)  # take-off, the first encounters and the station's stream settings, not timed
    fleet.profile.clear()
    steps_before = fleet.stats.steps
    stats = _run_for(fleet, seconds)
    fleet.close()
    station.terminate()
    station.wait()
    steps = max(stats.steps - steps_before, 1)
    return stats.real_time_factor, {part: total / steps * 1e3 for part, total in fleet.profile.items()}


def _run_for(fleet: Fleet, seconds: float):
    fleet.stop_event.clear()
    timer = threading.Timer(seconds, fleet.stop_event.set)
    timer.start()
    stats = fleet.run()
    timer.cancel()
    return stats


def _worker(layout: str, count: int, block: list[int], base: int, listen: str, connect: list[str], epoch: float,
            speedup: float, seconds: float, results) -> None:
    """One fleet worker of `run_workers` (its own process): its block of the fleet, on the shared clock."""
    scenario = (dense if layout == "dense" else sparse)(count)
    options = FleetOptions(speedup=speedup, ports=Ports.from_base(base, count), listen=[listen], connect=connect,
                           obstacles=False, avoider="drl", only=block, epoch=epoch)
    fleet = Fleet(scenario, options)
    start_missions(fleet)
    _run_for(fleet, 3.0)  # not timed, as in `run`
    late, steps = fleet.stats.late_steps, fleet.stats.steps
    stats = _run_for(fleet, seconds)
    fleet.close()
    results.put((stats.real_time_factor, (stats.late_steps - late) / max(stats.steps - steps, 1)))


def run_workers(layout: str, count: int, workers: int, speedup: float, seconds: float) -> tuple[float, float]:
    """The fleet split over `workers` processes that share only zenoh (as `sim-vehicles fly --workers`), on one
    clock at `speedup`: the slowest worker's real-time factor (at most `speedup`) and its share of late steps."""
    import multiprocessing

    from sim_vehicles.workers import blocks, free_endpoint

    context = multiprocessing.get_context("spawn")  # no fork of a process that has run zenoh sessions
    results = context.Queue()
    base = free_base(count) + 9000
    ports = Ports.from_base(base, count)
    station = subprocess.Popen([sys.executable, "-c", STATION, str(ports.gcs_remote), str(seconds + 40)])
    listens = [free_endpoint("tcp/127.0.0.1:0") for _ in range(workers)]
    epoch = time.time() + 8.0  # the workers import, bind and join before simulated t = 0
    procs = [context.Process(target=_worker, args=(layout, count, block, base, listens[w], listens[:w], epoch, speedup, seconds, results))
             for w, block in enumerate(blocks(list(range(1, count + 1)), workers))]
    try:
        for proc in procs:
            proc.start()
        outcomes = [results.get(timeout=seconds + 120) for _ in procs]
    finally:
        for proc in procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        station.terminate()
        station.wait()
    return min(r for r, _ in outcomes), max(late for _, late in outcomes)


class PreviousMonitor(Monitor):
    """The previous release's station monitor, the peer: every state looped in Python over every object
    heard at its instant (separations and alerts)."""

    def _separations(self, s: State) -> None:
        """Gaps between `s` and every object heard at the same instant, in one numpy pass (linear in the
        objects, not a Python loop over them): each UAV's minimum separations, losses of separation, alerts."""
        me = self._rows[(s.kind, s.id)]
        n = len(self._rows)
        same = np.abs(self._t[:n] - s.t) <= 1e-6
        same[me] = False
        if s.kind == "obstacle":
            same &= self._vehicle[:n]  # two obstacles keep no separation
        rows = np.flatnonzero(same)
        if not len(rows):
            self._clear_alerts(s, {})
            return
        gaps = np.hypot(self._xy[rows, 0] - s.position[0], self._xy[rows, 1] - s.position[1]) - s.radius - self._radius[rows]
        mine = self._tracked(s)
        if mine is not None:  # `s` against everyone
            for is_vehicle, name in ((True, "min_separation_uav"), (False, "min_separation_obstacle")):
                chosen = gaps[self._vehicle[rows] == is_vehicle]
                if len(chosen):
                    setattr(mine, name, min(getattr(mine, name), float(chosen.min())))
            if s.status in ("flying", "armed") and mine.started is not None:
                mine.separation_violations += int((gaps < 0).sum())
        name = "min_separation_uav" if s.kind == "vehicle" else "min_separation_obstacle"
        for row, gap in zip(rows.tolist(), gaps.tolist()):  # everyone against `s`: only the few it comes close to do work
            key = self._keys[row]
            if key[0] != "vehicle":
                continue
            record = self.uavs.get(key[1])
            if record is None or (gap >= getattr(record, name) and gap >= 0):
                continue
            other = self._latest[key]
            if other.status in ("crashed", "idle"):
                continue  # a wreck on the ground keeps no separation
            setattr(record, name, min(getattr(record, name), gap))
            if gap < 0 and other.status in ("flying", "armed") and record.started is not None:
                record.separation_violations += 1  # holding and loitering in the air count as flying
        self._clear_alerts(s, dict(zip((self._keys[r] for r in rows.tolist()), gaps.tolist())))

    def _clear_alerts(self, s: State, gaps: dict) -> None:
        """An event when two objects in the air begin to overlap (once per encounter)."""
        me = (s.kind, s.id)
        for key, gap in gaps.items():
            if gap >= 0:
                self._overlapping.discard(frozenset((me, key)))
            else:
                self._overlap(s, key, gap)


def monitoring(counts: list[int], ticks: int = 20) -> None:
    """The station's cost per vehicle state (``Monitor.on_state``) with `count` UAVs of one flight in the
    dense layout, all heard at every instant, against the previous release's monitor."""
    print("\nthe station's monitoring cost per state heard (dense layout, every UAV at every instant)")
    print(f"{'vehicles':>8} {'ours us':>8} {'previous us':>12} {'ratio':>7} {'states/s ours':>14}")
    for count in counts:
        scenario = dense(count)
        plans = {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}
        client = types.SimpleNamespace(vehicles={})
        rng = np.random.default_rng(count)
        walk = np.array([u.start for u in scenario.uavs], float) + 100.0  # after 20 s the two groups cross
        streams = []
        for k in range(ticks):
            walk += rng.normal(0.0, 0.3, walk.shape)
            streams.append([State("vehicle", u.id, 20.0 + 0.05 * k, walk[i].copy(), np.zeros(2), 0.6, "flying")
                            for i, u in enumerate(scenario.uavs)])
        costs = []
        for state in streams[0][:2]:  # the compiled kernels loaded, not timed
            Monitor(scenario, plans, client, np.array([2.0]), speedup=1.0).on_state(state)
        for kind in (Monitor, PreviousMonitor):
            monitor = kind(scenario, plans, client, np.array([2.0]), speedup=1.0)
            began = time.perf_counter()
            for states in streams:
                for state in states:
                    monitor.on_state(state)
            costs.append((time.perf_counter() - began) / (ticks * count))
            result = sorted((r.id, r.min_separation_uav, r.separation_violations) for r in monitor.uavs.values())
            if kind is Monitor:
                ours_result = result
            elif result != ours_result:
                raise SystemExit(f"the monitors disagree at {count} UAVs")
        ours, previous = costs
        print(f"{count:>8} {ours * 1e6:>8.1f} {previous * 1e6:>12.1f} {previous / ours:>6.1f}x {1 / ours:>14.0f}", flush=True)


def planning(uavs: int, size: float, regions: int) -> None:
    """Plan a generated city fresh (A* for all) and through the database (query + tuning) for the next wind."""
    import resource
    import tempfile

    from planner.database import open_store
    from planner.generate import CitySpec, generate, to_toml
    from planner.scenario import load_scenario
    from planner.service import PlanningService
    from planner.wind import scenarios as wind_scenarios

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "city.toml"
        path.write_text(to_toml(generate(CitySpec(size=size, regions=regions, uavs=uavs, seed=1))))
        scenario = load_scenario(path)
        first, second = wind_scenarios(scenario.wind, scenario.regions, 2)
        ends = [scenario.regions.region_index(*p) for u in scenario.uavs for p in (u.start, u.goal)]
        second[ends] = np.minimum(second[ends], scenario.wind.zeta - 1.0)  # the next snapshot, every mission's ends flyable
        with open_store(Path(tmp) / "warm.sqlite") as store:  # compile the kernels, load the caches (not timed)
            warm = PlanningService(store)
            warm.plan(scenario, first)
            warm.plan(scenario, second, insert=False)
        with open_store(Path(tmp) / "h.sqlite") as store:
            service = PlanningService(store)
            began = time.perf_counter()
            fresh = service.plan(scenario, first)  # an empty store: A* for every UAV, then stored
            fresh_s = time.perf_counter() - began
            began = time.perf_counter()
            tuned = service.plan(scenario, second, insert=False)  # the next snapshot: query + tuning
            tuned_s = time.perf_counter() - began
    per_uav = [u.length for u in fresh.uavs]
    repaired = sum(u.repaired for u in tuned.uavs)
    print(f"\nplanning {uavs} UAVs in a generated {size:g} m city ({regions} x {regions} regions, beta = 1 m, "
          f"{len(scenario.obstacles)} buildings), {os.cpu_count()} threads")
    print(f"  fresh A* for all: {fresh_s:.2f} s ({fresh_s / uavs * 1e3:.1f} ms per UAV; mean path {np.mean(per_uav):.0f} m)")
    print(f"  through the database, next wind snapshot: {tuned_s:.2f} s (query {tuned.timings['query_s'] * 1e3:.1f} ms, "
          f"{sum(u.method == 'tuned' for u in tuned.uavs)} tuned, {repaired} stretches repaired); {fresh_s / tuned_s:.1f}x")
    print(f"  peak resident memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB; "
          "targets: at most 10 s fresh, 2 s through the database")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--counts", type=int, nargs="*", default=[10, 30, 100, 250])
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--planning-uavs", type=int, default=250, help="0: no planning part")
    parser.add_argument("--skip-fleet", action="store_true", help="only the planning part")
    parser.add_argument("--monitor-counts", type=int, nargs="*", default=[100, 250, 1000], help="UAVs of the station's monitoring cost")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes of the split fleet (default: one per core)")
    parser.add_argument("--split-at", type=str, nargs="*", default=["100:3", "250:1"], metavar="COUNT:SPEEDUP",
                        help="fleet sizes flown split over --workers at a speed-up, both layouts (default the targets: 100:3 250:1)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    if args.planning_uavs:
        planning(args.planning_uavs, 3000.0, 30)
    if args.monitor_counts:
        monitoring(args.monitor_counts)
    if args.skip_fleet:
        return
    print("real-time factor, drl avoider, MAVLink telemetry and zenoh on (flat out)")
    print(f"{'vehicles':>8} {'layout':>7} {'ours':>7} {'filterpy tracks':>16} {'ratio':>7} {'IR-SIM':>8} {'ours/IR-SIM':>12}")
    splits = {}
    for count in args.counts:
        for layout, make in (("dense", dense), ("sparse", sparse)):
            ours, split = run(make(count), args.seconds)
            peer, _ = run(make(count), args.seconds, peer_tracks=True)
            irsim = run_irsim(count, args.seconds) if layout == "sparse" else None
            splits[(count, layout)] = split
            irsim_text = f"{irsim:>8.2f} {ours / irsim:>11.2f}x" if irsim else f"{'':>8} {'':>12}"
            print(f"{count:>8} {layout:>7} {ours:>7.2f} {peer:>16.2f} {ours / peer:>6.2f}x {irsim_text}", flush=True)
    print("\nwhere a dense step goes (ms per step of the whole fleet)")
    parts = ("tracks", "vehicles", "bus", "mavlink", "other")
    print(f"{'vehicles':>8} " + " ".join(f"{p:>9}" for p in parts))
    for (count, layout), split in splits.items():
        if layout == "dense":
            print(f"{count:>8} " + " ".join(f"{split.get(p, 0.0):>9.2f}" for p in parts))
    if args.split_at:
        print(f"\nthe fleet split over {args.workers} worker processes sharing only zenoh (sim-vehicles fly --workers), "
              "on one clock at the given speed-up: the slowest worker's real-time factor and share of late steps")
        print(f"{'vehicles':>8} {'layout':>7} {'asked':>6} {'sustained':>10} {'late steps':>11}")
        for spec in args.split_at:
            count, speedup = int(spec.split(":")[0]), float(spec.split(":")[1])
            for layout in ("dense", "sparse"):
                factor, late = run_workers(layout, count, args.workers, speedup, args.seconds)
                print(f"{count:>8} {layout:>7} {speedup:>5.1f}x {factor:>9.2f}x {late:>10.1%}", flush=True)
    print("targets (issue): dense, 100 vehicles at least 3x, 250 at least 1x; PX4 Gazebo SITL about 200 at 0.9x (cap 254), "
          "gym-pybullet-drones 80 at 0.8x")


if __name__ == "__main__":
    main()
