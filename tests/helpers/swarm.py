"""A page of many UAVs for the live map's browser test and benchmark, and the page-side probe that times it."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from gcs.mapview import FlightFrame, UavView, world_view
from planner.colours import uav_colour
from planner.scenario import load_scenario
from tests.helpers.paths import SCENARIOS


class Swarm:
    """`count` UAVs on circles, a frame whenever the page asks; `t` is wall seconds since `t0` (the latency probe)."""

    def __init__(self, count: int = 250) -> None:
        self.scenario = load_scenario(SCENARIOS / "paper.toml")
        self.count, self.t0 = count, time.time()
        angles = np.linspace(0, 2 * math.pi, count, endpoint=False)
        self.centres = np.c_[500 + 350 * np.cos(angles), 500 + 350 * np.sin(angles)]
        ids = list(range(1, count + 1))
        spots = {i: (float(x), float(y)) for i, (x, y) in zip(ids, self.centres)}
        self.world = dataclasses.replace(world_view(self.scenario), uav_ids=ids, colours={i: uav_colour(i - 1) for i in ids},
                                         starts=spots, goals=spots)
        self.trails: dict[int, list] = {i: [] for i in self.world.uav_ids}

    def frame(self) -> FlightFrame:
        t = time.time() - self.t0
        frame = FlightFrame(round(t, 1), winds=[(0.0, self.scenario.current_wind())])
        phase = t * 0.2
        for k, (cx, cy) in enumerate(self.centres):
            x, y = cx + 40 * math.cos(phase + k), cy + 40 * math.sin(phase + k)
            self.trails[k + 1].append((t, x, y))
            tracked = (("vehicle", k), ("vehicle", k + 2)) if 1 < k + 1 < self.count else ()  # its neighbours on the ring
            frame.uavs.append(UavView(k + 1, x, y, phase + k + math.pi / 2, "flying", tracked))
            frame.trails[k + 1] = self.trails[k + 1]
        return frame


# counts the page's animation frames and the status line's changes (one per update from the server) for
# `seconds`, and how long after the swarm made it each update's flight time reached the page
PROBE = """
const [T0, seconds] = [arguments[0], arguments[1]];
const done = arguments[arguments.length - 1];
const status = Bokeh.documents[0].get_model_by_name('status');
let frames = 0, updates = 0, last = status.text;
const latencies = [];
const began = performance.now();
function tick() {
  frames++;
  if (status.text !== last) {
    last = status.text;
    updates++;
    const m = /flight time ([0-9.]+) s/.exec(last);
    if (m) latencies.push(Date.now() / 1000 - (T0 + parseFloat(m[1])));
  }
  if (performance.now() - began < seconds * 1000) requestAnimationFrame(tick);
  else done({frames: frames, updates: updates, seconds: (performance.now() - began) / 1000, latencies: latencies});
}
requestAnimationFrame(tick);
"""


@dataclass(frozen=True)
class PageTiming:
    frames: int
    updates: int
    seconds: float
    latencies: tuple[float, ...]

    @property
    def fps(self) -> float:
        return self.frames / self.seconds

    @property
    def updates_per_s(self) -> float:
        return self.updates / self.seconds

    def latency(self, q: float) -> float:
        return float(np.percentile(self.latencies, q)) if self.latencies else math.inf


def time_page(driver, swarm: Swarm, seconds: float) -> PageTiming:
    """Run the probe on the open page for `seconds`."""
    driver.set_script_timeout(seconds + 60)
    got = driver.execute_async_script(PROBE, swarm.t0, seconds)
    return PageTiming(int(got["frames"]), int(got["updates"]), float(got["seconds"]), tuple(got["latencies"]))
