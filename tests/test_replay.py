"""Replays of finished flights: the report's timeline and the tlogs back as map frames, and bad directories."""

from __future__ import annotations

import json
import shutil
import socket
import struct
import subprocess
import sys
import types

import numpy as np
import pytest

from gcs.link import VehicleState
from gcs.livemap import MapError, MapServer
from gcs.mission import frame_of
from gcs.monitor import Monitor
from gcs.replay import ReplayError, ReplaySource, load_flight
from gcs.report import timeline, write_report
from planner.scenario import load_scenario
from pymavlink.dialects.v20 import common as mavlink
from tests.helpers.paths import ROOT, SCENARIOS
from utm_protocol.messages import State

SCENARIO = SCENARIOS / "paper.toml"
START_S = 100.0  # the vehicles' clock when the flight began


def _flown(tmp_path):
    """A flight of UAV 1 eastwards at 5 m/s for 20 s, replanned at t = 10 s, holding from t = 12 s; its output directory."""
    scenario = load_scenario(SCENARIO)
    client = types.SimpleNamespace(vehicles={u.id: VehicleState(u.id) for u in scenario.uavs})
    monitor = Monitor(scenario, {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}, client, scenario.current_wind())
    frame, encoder = frame_of(scenario), mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = tmp_path / "flight"
    out.mkdir()
    with open(out / "uav1.tlog", "wb") as tlog:
        for k in range(0, 101):
            t = k * 0.2
            x, y = 10.0 + 5.0 * t, 20.0
            monitor.on_state(State("vehicle", 1, START_S + t, np.array([x, y]), np.array([5.0, 0.0]), 0.6, "flying"))
            lat, lon, _ = frame.to_geodetic(x, y)
            msg = encoder.global_position_int_encode(int((START_S + t) * 1000), int(lat * 1e7), int(lon * 1e7), 0, 0, 500, 0, 0, 9000)
            tlog.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(encoder))
            if k == 50:
                monitor.replace_plan(1, np.array([[x, y], [500.0, 500.0], [990.0, 990.0]]))
            if k == 60:
                monitor.set_holding(1, True)
                monitor.note("UAV 1 holds where it is")
    monitor.add_wind(START_S + 15.0, np.full(100, 9.0))
    replans = [{"uav": 1, "forecast_seq": 3, "flight_time_s": 10.0, "cause": "forecast 3", "source": "database + tuning",
                "latency_s": 0.021, "length_m": 1234.5, "detail": ""}]
    write_report(out / "report.json", {"uavs": [], "events": monitor.events, "timeline": timeline(monitor), "replanning": {"replans": replans}})
    shutil.copyfile(SCENARIO, out / "scenario.toml")
    return out


def test_a_replay_shows_the_flight_as_it_was_at_each_instant(tmp_path):
    flight = load_flight(_flown(tmp_path))
    assert flight.duration == pytest.approx(20.0)
    source = ReplaySource(flight)
    early, late = source.frame_at(4.0), source.frame_at(18.0)
    (one,) = [u for u in early.uavs if u.id == 1]
    assert one.x == pytest.approx(30.0, abs=0.05) and one.y == pytest.approx(20.0, abs=0.05)  # from the tlog, in local metres
    assert one.heading == pytest.approx(0.0, abs=1e-6) and one.status == "flying"  # hdg 90 deg: east
    assert len(early.plans[1]) == 2 and early.superseded[1] == []
    (one,) = [u for u in late.uavs if u.id == 1]
    assert one.status == "holding" and one.x == pytest.approx(100.0, abs=0.05)
    assert len(late.plans[1]) == 3 and len(late.superseded[1]) == 1 and late.plan_version > early.plan_version
    assert len(early.trails[1]) == 21 and len(late.trails[1]) == 91
    assert [t for t, _ in early.winds] == [0.0] and [t for t, _ in late.winds] == [0.0, 15.0]
    assert not early.events and [e["text"] for e in late.events] == ["UAV 1 for forecast 3: database + tuning, 21 ms, 1234.5 m",
                                                                      "UAV 1 holds where it is"]
    assert {u.id for u in early.uavs} == {1}  # the others have no telemetry log: not drawn


@pytest.mark.parametrize("damage, said", [
    (lambda out: shutil.rmtree(out), "no such directory"),
    (lambda out: (out / "report.json").unlink(), "no report.json"),
    (lambda out: (out / "report.json").write_text("{not json"), "not a readable report"),
    (lambda out: (out / "report.json").write_text(json.dumps({"uavs": []})), "not a flight report.*timeline"),
    (lambda out: (out / "uav1.tlog").unlink(), "no telemetry log"),
])
def test_a_directory_that_is_no_finished_flight_is_refused_by_name(tmp_path, damage, said):
    out = _flown(tmp_path)
    damage(out)
    with pytest.raises(ReplayError, match=said):
        load_flight(out)


def _report_with(out, change) -> None:
    report = json.loads((out / "report.json").read_text())
    change(report)
    (out / "report.json").write_text(json.dumps(report))


CRAFTED = {  # 11 of 29 crafted directories once gave a traceback
    "deep JSON": (lambda out: (out / "report.json").write_text('{"timeline": {}, "x": ' + "[" * 100_000 + "]" * 100_000 + "}"),
                  "not a readable report|not a flight report"),
    "a string for a wind time": (lambda out: _report_with(out, lambda r: r["timeline"]["winds"][0].update(t="soon")), r"winds\[0\]\.t"),
    "a wind of 3 regions": (lambda out: _report_with(out, lambda r: r["timeline"]["winds"][0].update(speeds=[1, 2, 3])), "one speed per region"),
    "a plan of numbers": (lambda out: _report_with(out, lambda r: r["timeline"]["uavs"]["1"]["plans"][0].update(waypoints=[1, 2])),
                          r"plans\[0\]\.waypoints"),
    "activities of dicts": (lambda out: _report_with(out, lambda r: r["timeline"]["uavs"]["1"].update(activity=[{"t": 1}])), "activity"),
    "a UAV keyed by a word": (lambda out: _report_with(out, lambda r: r["timeline"]["uavs"].update(one={})), "keyed by ids"),
    "obstacle tracks of pairs": (lambda out: _report_with(out, lambda r: r["timeline"].update(obstacles={"1": [[1, 2]]})), "obstacles"),
    "events of numbers": (lambda out: _report_with(out, lambda r: r.update(events=[1, 2])), r"events\[0\]"),
    "an event time of text": (lambda out: _report_with(out, lambda r: r.update(events=[{"text": "x", "flight_time_s": "late"}])),
                              "flight_time_s"),
    "replans of text": (lambda out: _report_with(out, lambda r: r.update(replanning={"replans": "many"})), "replans"),
    "a replan latency of text": (lambda out: _report_with(out, lambda r: r["replanning"]["replans"][0].update(latency_s="fast")), "latency_s"),
    "a timeline that is a list": (lambda out: _report_with(out, lambda r: r.update(timeline=[])), "timeline"),
    "a 300 MB tlog": (lambda out: _sparse(out / "uav1.tlog", 300 * 1024 * 1024), "over the .* a UAV's log may have"),
    "a raster outside the directory": (lambda out: _outside_raster(out), "lies outside"),
}


def _sparse(path, size: int) -> None:
    with open(path, "r+b") as f:
        f.truncate(size)


def _outside_raster(out) -> None:
    elsewhere = out.parent / "secret.npy"
    np.save(elsewhere, np.ones((4, 4)))
    with open(out / "scenario.toml", "a") as f:
        f.write('\n[[obstacle]]\nkind = "raster"\nfile = "../secret.npy"\nbounds = [0.0, 10.0, 0.0, 10.0]\n')


@pytest.mark.parametrize("name", list(CRAFTED))
def test_a_crafted_directory_is_refused_in_one_line(tmp_path, name):
    damage, said = CRAFTED[name]
    out = _flown(tmp_path)
    damage(out)
    with pytest.raises(ReplayError, match=said):
        load_flight(out)


def test_gcs_replay_of_a_bad_directory_and_a_bad_port_exit_2_with_one_line(tmp_path):
    for args, said in ((["replay", str(tmp_path / "nowhere")], "no such directory"),
                       (["replay", str(tmp_path), "--map", "70000"], "port number")):
        done = subprocess.run([sys.executable, "-m", "gcs", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_a_taken_port_is_said_so(tmp_path):
    flight = load_flight(_flown(tmp_path))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(MapError, match="cannot serve the map on 127.0.0.1:.*in use"):
            MapServer(ReplaySource(flight), taken.getsockname()[1]).start()



def test_a_replay_waits_for_its_first_page(tmp_path, monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr("gcs.replay.time.time", lambda: clock[0])
    source = ReplaySource(load_flight(_flown(tmp_path)), speed=2.0)
    clock[0] += 60.0  # a browser slow to come up: the flight's 20 s would be over at 2x
    assert not source.started() and not source.finished() and source.now() == 0.0
    assert source.frame().t == 0.0 and source.started()
    clock[0] += 3.0
    assert source.frame().t == pytest.approx(6.0) and not source.finished()
    clock[0] += 7.0
    assert source.frame().t == pytest.approx(20.0) and source.finished()
