"""Live-map benchmark (issue: live map): a page of 250 moving UAVs in headless Chromium, on the 2-D canvas the
map draws on against Bokeh's WebGL backend (the peer: what Bokeh recommends for many glyphs).

Each backend gets a fresh map server on a free loopback port and a fresh browser; once all UAVs are on the
page the page's own probe counts its animation frames and the server's updates for `--seconds` and times
each update from the frame leaving the station to the page's model holding it. The targets: at least 10
frames and 2 updates a second (the server sends 4), the update latency's median under 0.5 s. The browser
has no GPU here (as in CI), so WebGL runs in software (SwiftShader). Browser, page server and probe share
the machine's cores, so the frame rate spreads from round to round: each figure is the median of `--rounds`.

Run: python bench/livemap.py [--uavs 250] [--seconds 6] [--rounds 3] [--backends canvas webgl]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))
from common import machine  # noqa: E402

from gcs.livemap import MapServer  # noqa: E402
from tests.helpers.browser import CHROMIUM, find_binary, chromium, open_page, wait_page_data  # noqa: E402
from tests.helpers.processes import free_port  # noqa: E402
from tests.helpers.swarm import PageTiming, Swarm, time_page  # noqa: E402


def measure(backend: str, uavs: int, seconds: float) -> PageTiming:
    swarm = Swarm(uavs)
    server = MapServer(swarm, free_port(), backend=backend).start()
    try:
        with chromium() as browser:
            open_page(browser, server.url)
            wait_page_data(browser, "uavs", lambda d: len(d["id"]) == uavs, 60, f"{uavs} UAVs")
            return time_page(browser, swarm, seconds)
    finally:
        server.stop()


def browser_version() -> str:
    try:
        return subprocess.run([find_binary(CHROMIUM), "--version"], capture_output=True, text=True, timeout=30).stdout.strip()
    except (AssertionError, OSError, subprocess.SubprocessError) as exc:
        return f"unknown ({exc})"


def summary(rounds: list[PageTiming]) -> dict[str, float]:
    """The median over rounds of each figure, and the spread of the frame rate."""
    fps = [t.fps for t in rounds]
    return {"fps": statistics.median(fps), "fps_min": min(fps), "fps_max": max(fps),
            "updates": statistics.median(t.updates_per_s for t in rounds),
            "p50": statistics.median(t.latency(50) for t in rounds), "p90": statistics.median(t.latency(90) for t in rounds)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--uavs", type=int, default=250)
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--rounds", type=int, default=3, help="fresh server and browser per round; medians are shown")
    parser.add_argument("--backends", nargs="+", default=["canvas", "webgl"], choices=["canvas", "webgl"])
    args = parser.parse_args()
    logging.getLogger("bokeh.server.views.ws").setLevel(logging.ERROR)  # not the updates still in flight to a browser that has closed
    print(f"machine: {machine()}; browser: {browser_version()} (headless)")
    print(f"{args.uavs} UAVs moving; per backend {args.rounds} rounds of {args.seconds:g} s, medians (frames/s: min-max)")
    print(f"{'backend':>8} {'frames/s':>9} {'min-max':>11} {'updates/s':>10} {'latency p50 ms':>15} {'p90 ms':>7}")
    got = {}
    for backend in args.backends:
        s = got[backend] = summary([measure(backend, args.uavs, args.seconds) for _ in range(args.rounds)])
        print(f"{backend:>8} {s['fps']:>9.1f} {s['fps_min']:>5.1f}-{s['fps_max']:<5.1f} {s['updates']:>10.1f} "
              f"{s['p50'] * 1e3:>15.0f} {s['p90'] * 1e3:>7.0f}")
    if {"canvas", "webgl"} <= set(got):
        canvas, webgl = got["canvas"], got["webgl"]
        print(f"canvas / webgl: {canvas['fps'] / max(webgl['fps'], 1e-9):.1f}x the frames per second, "
              f"{webgl['p50'] / max(canvas['p50'], 1e-9):.1f}x lower median latency")
    if "canvas" in got:
        s = got["canvas"]
        met = s["fps"] >= 10 and s["updates"] >= 2 and s["p50"] < 0.5
        print(f"targets (>= 10 frames/s, >= 2 updates/s, latency p50 < 0.5 s) on the map's canvas: {'met' if met else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
