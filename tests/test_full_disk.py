"""A full disk for --out: the report goes out once space returns, or the station says in one line where
it could not write (once, an ENOSPC traceback chain and no report). A tmpfs of 256 KiB is the disk."""

from __future__ import annotations

import subprocess
import threading
import time
import types

import numpy as np
import pytest

import gcs.station as station_module
from gcs.link import VehicleState
from gcs.monitor import Monitor
from gcs.station import GroundStation, StationError, StationOptions
from planner.scenario import load_scenario
from tests.helpers.paths import SCENARIOS
from utm_protocol.messages import State

SMALL = SCENARIOS / "small.toml"


@pytest.fixture
def full_disk(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], capture_output=True, text=True)
    assert mounted.returncode == 0, f"this test mounts a tmpfs as root: {mounted.stderr}"
    (disk / "flight").mkdir()
    filler = disk / "filler"
    subprocess.run(["dd", "if=/dev/zero", f"of={filler}", "bs=4k"], capture_output=True)  # until the disk is full
    yield disk, filler
    for _ in range(20):  # the timer that frees space may still hold the file for a moment
        if subprocess.run(["umount", str(disk)], capture_output=True).returncode == 0:
            break
        time.sleep(0.25)
    else:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def _finished_station(out) -> tuple[GroundStation, Monitor, dict]:
    scenario = load_scenario(SMALL)
    station = GroundStation(scenario, StationOptions(out=out / "flight", live=False), lambda _: None)
    client = types.SimpleNamespace(vehicles={u.id: VehicleState(u.id) for u in scenario.uavs})
    paths = {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}
    monitor = Monitor(scenario, paths, client, scenario.current_wind())
    monitor.on_state(State("vehicle", 1, 1.0, np.asarray(scenario.uavs[0].start, float), np.zeros(2), 0.3, "flying"))
    return station, monitor, paths


def test_the_report_goes_out_when_space_returns(full_disk):
    disk, filler = full_disk
    station, monitor, paths = _finished_station(disk)
    said = []
    station.say = said.append
    threading.Timer(2.0, filler.unlink).start()  # someone frees space
    data = station.outputs(monitor, monitor.wind, paths, {})
    assert (disk / "flight" / "report.json").is_file() and data["files"]["report"].endswith("report.json")
    assert sum("the disk is full" in line for line in said) == 1, said


def test_a_disk_that_stays_full_is_one_line_naming_where(full_disk, monkeypatch):
    disk, _ = full_disk
    monkeypatch.setattr(station_module, "FULL_DISK_WAIT_S", 1.5)
    station, monitor, paths = _finished_station(disk)
    started = time.time()
    with pytest.raises(StationError, match=r"cannot write .*report.json: No space left on device"):
        station.outputs(monitor, monitor.wind, paths, {})
    assert time.time() - started < 10.0
