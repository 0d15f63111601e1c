"""The ground station end to end: `gcs fly --spawn-sitl`, other tools attached, and bad input."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil

from planner.database import open_store
from tests.helpers.paths import MINIMAL, ROOT, SCENARIOS
from tests.helpers.processes import free_port

SMALL = SCENARIOS / "small.toml"


def gcs(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.fleet
def test_fly_with_spawned_sitl_writes_report_picture_logs_and_plans(tmp_path):
    out = tmp_path / "out"
    result = gcs("fly", str(SMALL), "--spawn-sitl", "--speedup", "20", "--db", str(tmp_path / "h.sqlite"), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["all_reached"] and report["J_total_flight_time_s"] > 0
    assert report["J_total_flight_time_s"] == round(sum(u["flight_time_s"] for u in report["uavs"]), 3)
    assert report["planning"]["wind_source"].startswith("zenoh forecast")
    assert (out / "trajectories.png").stat().st_size > 20_000
    for uav in (1, 2, 3):
        plan = json.loads((out / f"uav{uav}.plan").read_text())
        assert plan["fileType"] == "Plan" and plan["mission"]["items"][0]["command"] == 16
        log = mavutil.mavlink_connection(str(out / f"uav{uav}.tlog"))
        kinds = set()
        while (msg := log.recv_match()) is not None:
            kinds.add(msg.get_type())
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED"} <= kinds
    assert "J = sum of flight times" in result.stdout


@pytest.mark.fleet
def test_mavsdk_attached_while_the_gcs_flies_sees_the_same_mission_and_progress(sitl_fleet):
    from tests.helpers.mavlink import mavsdk_mission

    flight = sitl_fleet(SMALL, speedup=5)
    outcome: dict = {}
    flying = threading.Thread(target=lambda: outcome.setdefault("report", flight.fly()))

    async def watch() -> dict:
        async with mavsdk_mission(flight.fleet.ports.api_port(1)) as mission:  # vehicle 2's API port
            flying.start()
            items = []
            for _ in range(200):
                items = await mission.download_mission()
                if items:
                    break
                await asyncio.sleep(0.05)
            progress = []
            async for p in mission.subscribe_mission_progress():
                progress.append((p.current, p.total))
                if p.total and p.current == p.total:
                    break
            return {"items": items, "progress": progress}

    seen = asyncio.run(asyncio.wait_for(watch(), timeout=120))
    flying.join(timeout=120)
    planned = flight.station.monitor.uavs[2].planned
    assert len(seen["items"]) == len(planned)
    assert seen["progress"][-1] == (len(planned), len(planned))
    assert outcome["report"]["all_reached"]


def test_bad_scenario_unreachable_database_and_unroutable_goal_are_clear_errors(tmp_path, write_scenario):
    bad = write_scenario(MINIMAL.replace("goal = [95.0, 95.0]", "goal = [95.0]"))
    result = gcs("fly", str(bad), "--spawn-sitl")
    assert result.returncode == 2 and "uav[0].goal" in result.stderr and "Traceback" not in result.stderr
    result = gcs("fly", str(SMALL), "--spawn-sitl", "--avoider", "orca")
    assert result.returncode == 2 and "invalid choice: 'orca'" in result.stderr

    result = gcs("plan", str(SMALL), "--db", f"postgresql://postgres@127.0.0.1:{free_port()}/test")
    assert result.returncode == 4 and "cannot connect" in result.stderr and "Traceback" not in result.stderr

    db = tmp_path / "h.sqlite"
    assert gcs("plan", str(SMALL), "--db", str(db), "--out", str(tmp_path / "p")).returncode == 0
    walled = MINIMAL + '\n[[obstacle]]\nkind = "rectangle"\nmin = [40.0, 0.0]\nmax = [45.0, 100.0]\n'
    result = gcs("plan", str(write_scenario(walled, "walled.toml")), "--db", str(db))
    assert result.returncode == 3 and "no feasible path for UAV 1" in result.stderr
    with open_store(db) as store:
        assert store.stats()["plans"] == 1  # what was stored before is still there, nothing half-stored


def test_no_vehicles_is_a_clear_error(tmp_path):
    result = gcs("fly", str(SMALL), "--gcs-port", str(free_port()), "--zenoh-connect", f"tcp/127.0.0.1:{free_port()}",
                 "--db", str(tmp_path / "h.sqlite"), "--quiet", "--connect-timeout", "2", timeout=120)
    assert result.returncode == 5 and "no heartbeat from vehicle(s) [1, 2, 3]" in result.stderr
    assert "waiting up to 2 s for the heartbeats of vehicle(s) [1, 2, 3]" in result.stdout
    assert "still waiting for the heartbeat of vehicle(s) [1, 2, 3]: 1 s left" in result.stdout, result.stdout


@pytest.mark.parametrize("command", [["demo"], ["fly", str(SMALL), "--spawn-sitl"], ["plan", str(SMALL)]])
def test_an_unwritable_out_is_refused_before_anything_starts(tmp_path, command):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a directory")
    result = gcs(*command, "--out", str(blocker / "out"), "--db", str(tmp_path / "h.sqlite"), timeout=60)
    assert result.returncode == 2 and f"--out {blocker / 'out'}: cannot write there" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and "spawned" not in result.stdout and not (tmp_path / "h.sqlite").exists()


@pytest.mark.fleet
def test_vehicles_that_fly_another_scenario_are_named(sitl, tmp_path):
    fleet = sitl(SMALL)
    result = gcs("fly", str(SCENARIOS / "paper.toml"), "--gcs-port", str(fleet.gcs_port), "--zenoh-connect", fleet.zenoh,
                 "--db", str(tmp_path / "h.sqlite"), "--quiet", timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    assert "the vehicles fly another world" in result.stderr and "scenario 'paper-iv-d-small', not 'paper-iv'" in result.stderr
    assert "a 2 x 2 wind grid, not 10 x 10" in result.stderr and "bounds" in result.stderr


@pytest.mark.fleet
def test_ctrl_c_during_a_flight_writes_the_partial_report_and_picture(tmp_path):
    import signal
    import time

    out = tmp_path / "out"
    command = [sys.executable, "-m", "gcs", "fly", str(SMALL), "--spawn-sitl", "--speedup", "2", "--db", str(tmp_path / "h.sqlite"),
               "--out", str(out)]
    # Ctrl-C as a terminal sends it, even when this test runs where SIGINT is ignored (a job started in the
    # background by a script): Python keeps an inherited SIG_IGN and would never raise KeyboardInterrupt
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = []
        deadline = time.time() + 120
        while time.time() < deadline and not any("missions started" in line for line in lines):
            lines.append(process.stdout.readline())
        assert any("missions started" in line for line in lines), "".join(lines)
        time.sleep(3.0)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stdout + stderr
    report = json.loads((out / "report.json").read_text())
    assert report["interrupted"] and not report["all_reached"]
    assert any("interrupted" in e["text"] for e in report["events"])
    assert all(len(u) and u["flown_length_m"] > 0 for u in report["uavs"])  # what was flown is kept
    assert (out / "trajectories.png").stat().st_size > 10_000
    assert "report is partial" in stdout and "Traceback" not in stderr


@pytest.mark.fleet
def test_paper_iv_c_three_uavs_and_the_head_on_obstacle(tmp_path):
    """Paper IV.C through `gcs fly --spawn-sitl`: all reach their targets, nothing collides or crashes."""
    out = tmp_path / "out"
    result = gcs("fly", str(SCENARIOS / "paper.toml"), "--spawn-sitl", "--speedup", "50", "--db", str(tmp_path / "h.sqlite"),
                 "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["all_reached"]
    for uav in report["uavs"]:
        assert uav["outcome"] == "completed" and uav["separation_violations"] == 0
        assert not uav["entered_strong_wind"]
        assert uav["min_separation_to_uavs_m"] > 0
        assert uav["min_separation_to_dynamic_obstacles_m"] is None or uav["min_separation_to_dynamic_obstacles_m"] > 0
    assert report["uavs"][0]["min_separation_to_dynamic_obstacles_m"] is not None  # UAV 1 met the obstacle head-on
    for uav in report["uavs"]:  # the paper's world has no buildings; its strong-wind regions were kept clear of
        assert uav["min_clearance_to_static_obstacles_m"] is None and uav["min_clearance_to_strong_wind_m"] > 0
    assert report["definitions"]["separation"].startswith("gap between two discs")
    assert all(isinstance(e["flight_time_s"], float) and isinstance(e["text"], str) for e in report["events"])


@pytest.mark.fleet
def test_the_time_limit_counts_from_the_vehicles_time_at_the_start_not_from_their_clocks_zero(tmp_path):
    """Set-up takes simulated time (the vehicles' clocks run from their start) and start() may
    return before any state has come in: the flight must still get its whole time limit."""
    import time
    import types

    import numpy as np

    from gcs.station import GroundStation, StationOptions, direct_paths
    from planner.scenario import load_scenario
    from utm_protocol.messages import State

    scenario = load_scenario(SMALL)
    station = GroundStation(scenario, StationOptions(out=tmp_path, live=False, speedup=100.0), say=lambda _: None)
    station.client = types.SimpleNamespace(vehicles={})  # no MAVLink: nothing is ever lost
    station.start = lambda: None  # returns before any state is heard
    clock = {"t": 40.0}  # the vehicles' clocks already read 40 s when the flight starts

    def tick(monitor):
        clock["t"] += 0.5
        for uav in scenario.uavs:
            monitor.on_state(State("vehicle", uav.id, clock["t"], np.array(uav.start, float), np.zeros(2), uav.radius, "flying"))

    began = time.time()
    monitor = station.fly(direct_paths(scenario), scenario.current_wind(), time_limit=10.0, on_tick=tick)
    assert time.time() - began < 15.0  # ended by the limit, not by the wall-time deadline
    assert monitor.sim_time == 40.5 + 10.0  # the whole 10 s after the first state heard (at 40.5 s)


def test_spawned_fleets_reserve_their_whole_port_layout_on_the_host():
    """A fleet's layout includes ports it only sends to (nobody binds them): binding cannot tell
    that they are taken, the host-wide reservation does."""
    from gcs.sitl import _live_layouts, free_layout
    from utm_protocol.ports import Ports

    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from gcs.sitl import free_layout; "
                               "print(free_layout(3), flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        theirs = Ports.from_base(int(holder.stdout.readline()), 3).all_ports(3)
        assert theirs in list(_live_layouts().values())
        for _ in range(20):
            assert not Ports.from_base(free_layout(3), 3).all_ports(3) & theirs
    finally:
        holder.kill()
        holder.wait()
    assert theirs not in list(_live_layouts().values())  # gone with its process


def test_spawned_vehicles_that_exit_before_their_heartbeat_end_the_wait_at_once(tmp_path):
    from gcs.station import GroundStation, NoVehiclesError, StationOptions
    from planner.scenario import load_scenario

    said: list[str] = []
    options = StationOptions(db=str(tmp_path / "h.sqlite"), gcs_port=free_port(), zenoh_connect=[f"tcp/127.0.0.1:{free_port()}"],
                             out=tmp_path, live=False, heartbeat_timeout=60.0,
                             spawned_failures=lambda: ["sim-vehicles exited with status 1: error: no such avoider"])
    station = GroundStation(load_scenario(SMALL), options, said.append)
    began = time.time()
    try:
        with pytest.raises(NoVehiclesError, match="exited before their first heartbeat: sim-vehicles exited with status 1: error: no such"):
            station.connect()
    finally:
        station.close()
    assert time.time() - began < 10  # not the 60 s of the timeout


class _Clock:
    """A monitor whose flight clock moves `rate` simulated s per wall s until `stops_at` (a fleet running behind)."""

    def __init__(self, rate: float, stops_at: float) -> None:
        self.began, self.rate, self.stops_at = time.time(), rate, stops_at

    def flight_time(self) -> float:
        return min((time.time() - self.began) * self.rate, self.stops_at)

    def check_links(self) -> None:
        pass

    def finished(self) -> bool:
        return False

    def all_silent(self) -> bool:
        return False  # its vehicles still heartbeat: a stalled clock is given up after STALL_S


def test_a_flight_is_watched_while_the_vehicles_clock_moves_and_given_up_when_it_stalls(tmp_path, monkeypatch):
    import gcs.station as station_module
    from gcs.station import GroundStation, StationOptions
    from planner.scenario import load_scenario

    monkeypatch.setattr(station_module, "STALL_S", 0.5)
    said: list[str] = []
    station = GroundStation(load_scenario(SMALL), StationOptions(out=tmp_path, live=False, speedup=50.0), said.append)
    station.client = type("NoVehicles", (), {"vehicles": {}})()
    station.monitor = _Clock(rate=4.0, stops_at=float("inf"))  # 4x where 50x was asked: 10 s of flight take 2.5 s, not 0.2
    began = time.time()
    station._watch(10.0, None)
    assert time.time() - began >= 2.4 and station.monitor.flight_time() >= 10.0
    assert any("time limit: 10 s of flight" in s for s in said), said

    station.monitor = _Clock(rate=4.0, stops_at=2.0)  # the clock stops after 2 s of flight
    began = time.time()
    station._watch(10.0, None)
    assert 0.9 <= time.time() - began < 3.0
    assert any("stalled at 2 s of flight" in s for s in said), said

    monkeypatch.setattr(station_module, "SILENT_FLEET_S", 1.5)
    station.monitor = _Clock(rate=4.0, stops_at=2.0)
    station.monitor.all_silent = lambda: True  # every vehicle silent at once: waited for longer than a stall
    began = time.time()
    station._watch(10.0, None)
    assert 1.4 <= time.time() - began < 4.0 and any("every vehicle silent for 2 s" in s for s in said), said


@pytest.mark.fleet
def test_a_flight_whose_station_cannot_connect_stops_its_vehicles(tmp_path, monkeypatch):
    from gcs.sitl import SpawnedFleet
    from gcs.station import GroundStation, NoVehiclesError
    from gcs.testing import Flight

    started: list[SpawnedFleet] = []
    real_start = SpawnedFleet.start
    monkeypatch.setattr(SpawnedFleet, "start", lambda self: started.append(self) or real_start(self))

    def refuse(self) -> None:
        raise NoVehiclesError("no heartbeat from vehicle(s) [1, 2, 3] within 20 s")

    monkeypatch.setattr(GroundStation, "connect", refuse)
    with pytest.raises(NoVehiclesError):
        Flight(SMALL, 20.0, tmp_path / "flight", separate=False, db=None)
    assert started and started[0].processes
    assert all(p.poll() is not None for p in started[0].processes.values())  # no fleet left flying beside the next tests
