"""A fleet split over worker processes (`--workers`): they share only zenoh, and a vehicle sees the
vehicles of another worker exactly as its own."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from sim_vehicles.workers import blocks, default_workers
from tests.helpers.mavlink import wait_for
from tests.helpers.paths import SCENARIOS
from utm_protocol.bus import Bus, make_config
from utm_protocol.messages import State


def test_blocks_split_evenly_and_small_fleets_keep_one_worker():
    assert blocks([1, 2, 3, 4, 5], 2) == [[1, 2, 3], [4, 5]]
    assert blocks([1, 2], 8) == [[1], [2]]
    assert default_workers(3) == 1 and default_workers(250) >= 1


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


@pytest.mark.fleet
def test_two_workers_fly_one_fleet_and_see_each_other(sitl):
    fleet = sitl(SCENARIOS / "small.toml", "--workers", "2", speedup=2.0)  # UAVs 1-2 here, 3 in a second process
    listener = Bus(make_config([], [fleet.zenoh]))
    heard: list[State] = []
    listener.on_states(heard.append)
    try:
        wait_for(lambda: {s.id for s in heard if s.kind == "vehicle"} == {1, 2, 3}, 30, "the states of all three UAVs")
        second = children_of(fleet.process.pid)
        assert len(second) == 1  # the second worker
        time.sleep(1.0)
        latest = {s.id: s for s in heard if s.kind == "vehicle"}
        assert ("vehicle", 3) in latest[1].tracked and ("vehicle", 1) in latest[3].tracked  # across the processes, both ways
    finally:
        listener.close()
    fleet.stop()
    wait_for(lambda: not Path(f"/proc/{second[0]}").exists(), 10, "the second worker gone with the first")
