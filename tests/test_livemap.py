"""The live traffic map in a real browser (headless Chromium), during a spawned flight and in its replay."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.livemap import MapServer
from tests.helpers.browser import chromium, loaded_from_elsewhere, open_page, page_data, page_snapshot, page_text, wait_page_data
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import free_port, stop_process
from tests.helpers.swarm import Swarm, time_page


def _positions(data: dict) -> dict[int, tuple[float, float]]:
    return {int(i): (x, y) for i, x, y in zip(data["id"], data["x"], data["y"])}


def _moved(first: dict, second: dict) -> dict[int, float]:
    a, b = _positions(first), _positions(second)
    return {i: math.dist(a[i], b[i]) for i in a if i in b}


def _screenshot(driver, tmp_path: Path, name: str) -> Path:
    """Saved in the test's directory, or where UTM_MAP_SCREENSHOTS says (the documentation's pictures are made so)."""
    folder = Path(os.environ.get("UTM_MAP_SCREENSHOTS", tmp_path))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    driver.save_screenshot(str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return path


@pytest.mark.fleet
def test_the_map_follows_a_spawned_flight_and_replays_it(tmp_path):
    port, out = free_port(), tmp_path / "out"
    flight = subprocess.Popen(
        [sys.executable, "-m", "gcs", "fly", str(SCENARIOS / "paper.toml"), "--spawn-sitl", "--speedup", "10", "--quiet",
         "--db", str(tmp_path / "history.sqlite"), "--build-db", "12", "--out", str(out), "--map", str(port)],
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    origin = f"http://127.0.0.1:{port}/"
    try:
        with chromium() as browser:
            open_page(browser, origin, timeout=120)
            regions = wait_page_data(browser, "regions", lambda d: "x" in d["hatch"], 60, "a strong-wind region")
            strong = [i for i, h in enumerate(regions["hatch"]) if h == "x"]
            assert all(regions["speed"][i] > 7.0 for i in strong)  # paper.toml: zeta = 7 m/s
            plans = wait_page_data(browser, "plans", lambda d: len(d["xs"]) == 3, 120, "the three planned paths")
            assert all(len(xs) >= 2 for xs in plans["xs"]) and sorted(plans["uav"]) == [1, 2, 3]
            first = wait_page_data(browser, "uavs", lambda d: d["status"].count("flying") == 3, 120, "three UAVs flying")
            time.sleep(2.0)
            second = page_data(browser, "uavs")
            assert all(d > 5.0 for d in _moved(first, second).values()), (first, second)  # 2 s at 10x: tens of metres
            assert len(page_data(browser, "trails")["x"]) > 3
            assert loaded_from_elsewhere(browser, origin) == []
            _screenshot(browser, tmp_path, "live-map.png")
        output, _ = flight.communicate(timeout=300)
        assert flight.returncode == 0, output
        assert "live map: " + origin in output
    finally:
        stop_process(flight)

    replay_port = free_port()
    replay = subprocess.Popen([sys.executable, "-m", "gcs", "replay", str(out), "--map", str(replay_port), "--speed", "30"],
                              cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with chromium() as browser:
            open_page(browser, f"http://127.0.0.1:{replay_port}/")
            first = wait_page_data(browser, "uavs", lambda d: d["status"].count("flying") == 3, 60, "the replay's three UAVs flying")
            time.sleep(1.5)
            assert all(d > 5.0 for d in _moved(first, page_data(browser, "uavs")).values())
            assert len(page_data(browser, "plans")["xs"]) == 3
            wait_page_data(browser, "uavs", lambda d: d["status"].count("arrived") == 3, 60, "every UAV arrived at the end")
            assert "reached its target" in page_text(browser, "events")
    finally:
        stop_process(replay)


def test_a_page_of_250_uavs_keeps_up(tmp_path):
    # how fast the page draws and how soon an update reaches it are measured by bench/livemap.py; here, that
    # the updates keep coming with all 250 on the page, and that a selected UAV's tracks are drawn at them
    swarm = Swarm(250)
    server = MapServer(swarm, free_port()).start()
    try:
        with chromium() as browser:
            open_page(browser, server.url)
            wait_page_data(browser, "uavs", lambda d: len(d["id"]) == 250, 30, "250 UAVs")
            timing = time_page(browser, swarm, 4.0)
            browser.execute_script("Bokeh.documents[0].get_model_by_name('selected').value = '5'")  # as choosing it in the list
            sensing = wait_page_data(browser, "sensing", lambda d: len(d["x"]) == 1, 10, "UAV 5's sensing range")
            wait_page_data(browser, "tracked", lambda d: len(d["x"]) == 2, 10, "the two UAVs UAV 5 tracks")
            tracked, shown = page_snapshot(browser, "tracked", "uavs")  # the UAVs fly 2 m an update: both of one update
            uavs = _positions(shown)
            assert sensing["r"] == [swarm.world.sensing_range] and len(tracked["x"]) == 2
            assert all(min(math.dist((x, y), uavs[i]) for i in (4, 6)) < 5.0 for x, y in zip(tracked["x"], tracked["y"]))
            _screenshot(browser, tmp_path, "live-map-250.png")
    finally:
        server.stop()
    assert timing.updates >= 4  # 16 sent in 4 s: a page that stalls under 250 UAVs, or a server that stops sending, counts few
    assert len(timing.latencies) == timing.updates  # each update's status line carries its frame's flight time


def test_the_map_cannot_be_framed_rebound_or_stormed(tmp_path):
    """About 150 page loads a minute once built as many Bokeh documents in the station's process and stalled it."""
    import threading
    import urllib.error
    import urllib.request

    server = MapServer(Swarm(20), free_port()).start()
    gaps, running = [], threading.Event()
    running.set()

    def tick() -> None:  # the station's monitoring loop stands in: how long it waits between two turns
        last = time.perf_counter()
        while running.is_set():
            time.sleep(0.05)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now

    ticker = threading.Thread(target=tick)
    ticker.start()
    try:
        with urllib.request.urlopen(server.url, timeout=10) as page:
            assert page.headers["X-Frame-Options"] == "DENY" and "frame-ancestors 'none'" in page.headers["Content-Security-Policy"]
        rebound = urllib.request.Request(server.url, headers={"Host": f"attacker.example:{server.port}"})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(rebound, timeout=10)
        assert refused.value.code == 403
        for _ in range(150):
            with urllib.request.urlopen(server.url, timeout=10) as page:
                assert page.status == 200  # a page, if only the one-line refusal
        opened = server.pages.open
    finally:
        running.clear()
        ticker.join()
        server.stop()
    assert server.pages.refused >= 151 - 8 and opened <= 8  # of 151 requests, a burst of 8 built a page
    assert max(gaps) < 1.0, max(gaps)  # a stall of about a second once ended a flight as "all lost"
