"""SITL fleet benchmark (issue: vehicles): real-time factor and zenoh state latency.

3, 30 and 100 vehicles with the straight-line avoider, each flying a 600 m mission, with their
MAVLink links serving telemetry and the zenoh bus carrying every state at the control rate
(20 Hz simulated). Our fleet runs flat out (a speed-up it cannot reach) to measure its real-time
factor; the peer, IR-SIM (a Python multi-robot simulator a user might pick instead, with no
networking at all), steps the same number of omnidirectional robots at the same 0.05 s step.
Then our fleet runs at a speed-up it sustains while a separate zenoh session measures the age
of each received state (wall time at receipt minus the wall time of its simulated instant).

Run: python bench/sim.py [--seconds S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from planner.scenario import parse_scenario  # noqa: E402
from utm_protocol.bus import make_config  # noqa: E402
from utm_protocol.messages import decode_state  # noqa: E402
from sim_vehicles.fleet import Fleet, FleetOptions  # noqa: E402
from utm_protocol.ports import Ports  # noqa: E402
from sim_vehicles.mission import MissionItem  # noqa: E402


def scenario_for(count: int):
    side = int(np.ceil(np.sqrt(count)))
    uavs = []
    for i in range(count):
        x, y = 100 + (i % side) * 800 / max(side - 1, 1), 100 + (i // side) * 800 / max(side - 1, 1)
        uavs.append({"id": i + 1, "start": [x, y], "goal": [min(x + 600, 990.0), y], "radius": 0.6, "max_speed": 5.0})
    data = {"name": f"bench-{count}", "world": {"bounds": [0.0, 1600.0, 0.0, 1000.0]},
            "wind": {"rows": 1, "cols": 1, "speeds": [[2.0]]}, "uav": uavs}
    return parse_scenario(data, Path(f"bench-{count}.toml"))


def start_missions(fleet: Fleet) -> None:
    """Give every vehicle a two-waypoint mission and start it (what a GCS would do over MAVLink)."""
    for v in fleet.vehicles:
        points = [v.uav.start, (v.uav.start[0] + 600.0, v.uav.start[1])]
        items = []
        for seq, (x, y) in enumerate(points):
            lat, lon = v.frame.to_int(x, y)
            items.append(MissionItem(seq, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, lat, lon, 20.0))
        v.set_mission(items)
        v.arm()
        v.start_mission()


def free_base(count: int) -> int:
    return 20000 + (os.getpid() % 50) * 400 + count  # a wide layout well away from PX4's default ports


def run_ours(count: int, seconds: float, speedup: float, measure_latency: bool,
             signing_secret: bytes | None = None) -> tuple[float, list[float]]:
    endpoint = f"tcp/127.0.0.1:{30000 + os.getpid() % 1000 + count}"
    options = FleetOptions(speedup=speedup, ports=Ports.from_base(free_base(count), count), listen=[endpoint], obstacles=False,
                           avoider="straight", signing_secret=signing_secret)
    fleet = Fleet(scenario_for(count), options)
    start_missions(fleet)
    ages: list[float] = []
    session = sub = None
    if measure_latency:
        import zenoh

        session = zenoh.open(make_config([], [endpoint]))

        def on_state(sample) -> None:
            s = decode_state(sample.payload.to_bytes())
            if s is not None and s.t > 0.5:
                ages.append(time.time() - fleet.clock.wall_of(s.t))

        sub = session.declare_subscriber("utm/vehicle/*/state", on_state)
        time.sleep(0.5)
    timer = threading.Timer(seconds, fleet.stop_event.set)
    timer.start()
    stats = fleet.run()
    timer.cancel()
    if session is not None:
        sub.undeclare()
        session.close()
    fleet.close()
    return stats.real_time_factor, ages


def run_irsim(count: int, seconds: float) -> float | None:
    try:
        import irsim
    except ImportError:
        return None
    os.environ.setdefault("MPLBACKEND", "Agg")
    world = f"""world:
  height: 1000
  width: 1600
  step_time: 0.05
  sample_time: 0.05
  offset: [0, 0]
  collision_mode: 'unobstructed'
robot:
  - number: {count}
    distribution: {{name: 'random', range_low: [100, 100, 0], range_high: [900, 900, 0]}}
    kinematics: {{name: 'omni'}}
    shape: {{name: 'circle', radius: 0.6}}
    vel_max: [5, 5]
    behavior: {{name: 'dash'}}
    goal: [1500, 500, 0]
"""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "world.yaml"
        path.write_text(world)
        env = irsim.make(str(path), display=False, log_level="ERROR")
        steps, began = 0, time.perf_counter()
        while time.perf_counter() - began < seconds:
            env.step()
            steps += 1
        return steps * 0.05 / (time.perf_counter() - began)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print(f"{'vehicles':>8} {'ours RTF':>9} {'IR-SIM RTF':>11} {'ours/IR-SIM':>12} {'latency @':>10} {'p50 ms':>8} {'p99 ms':>8}")
    for count, sustained in ((3, 50.0), (30, 5.0), (100, 1.0)):
        ours, _ = run_ours(count, args.seconds, 10_000.0, False)
        peer = run_irsim(count, args.seconds)
        _, ages = run_ours(count, args.seconds, sustained, True)
        p50 = statistics.median(ages) * 1e3 if ages else float("nan")
        p99 = float(np.percentile(ages, 99)) * 1e3 if ages else float("nan")
        peer_text = f"{peer:>11.1f}" if peer else f"{'n/a':>11}"
        ratio = f"{ours / peer:>11.2f}x" if peer else f"{'n/a':>12}"
        print(f"{count:>8} {ours:>9.1f} {peer_text} {ratio} {sustained:>9g}x {p50:>8.2f} {p99:>8.2f}")
    print("targets: at least 50x real time for 3 vehicles, at least 1x for 100 vehicles (ours carries MAVLink and zenoh; IR-SIM no I/O)")


if __name__ == "__main__":
    main()
