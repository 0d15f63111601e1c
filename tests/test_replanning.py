"""Wind that changes in flight, piece by piece: the timeline, the forecast gate, the replanner's
faults (a refused upload, a lost forecast, bad forecasts) and the vehicle's side of a mission
replaced in flight."""

from __future__ import annotations

import dataclasses
import time
import types

import numpy as np
import pytest

from gcs.link import VehicleState
from gcs.monitor import Monitor
from gcs.replanning import ForecastGate, Replanner
from gcs.transfers import TransferResult
from planner.database import open_store
from planner.scenario import ScenarioError, load_scenario
from planner.service import PlanningService
from planner.wind import WindTimeline, reachable_statuses, scenarios
from tests.helpers.paths import MINIMAL, SCENARIOS
from utm_protocol.messages import Forecast

DYNAMIC = SCENARIOS / "paper-dynamic.toml"


def forecast_of(scenario, speeds, seq, t_effective, rows=None, cols=None):
    w = scenario.wind
    return Forecast(scenario.name, scenario.bounds, rows or w.rows, cols or w.cols, w.zeta, np.asarray(speeds, float), seq, t_effective)


def test_the_timeline_starts_at_the_planned_wind_and_steps_apart_from_the_database():
    scenario = load_scenario(DYNAMIC)
    timeline, again = WindTimeline(scenario.wind, scenario.regions), WindTimeline(scenario.wind, scenario.regions)
    np.testing.assert_array_equal(timeline.speeds, scenario.current_wind())
    steps = [timeline.advance() for _ in range(5)]
    np.testing.assert_array_equal(steps, [again.advance() for _ in range(5)])  # seeded: a run reproduces
    offline = scenarios(scenario.wind, scenario.regions, 6)
    assert all(not np.array_equal(a, b) for a, b in zip(steps, offline[1:]))  # flights meet fields the database lacks
    noisy = WindTimeline(dataclasses.replace(scenario.wind, forecast_error=0.5), scenario.regions)
    announced = noisy.forecast(noisy.speeds)
    assert 0.2 < np.std(announced - noisy.speeds) < 0.8 and announced.min() >= scenario.wind.w_min


@pytest.mark.parametrize("extra, says", [
    ("update_period_s = -1.0", "update_period_s"),
    ("update_period_s = 10.0\nforecast_lead_s = 20.0", "must be at most update_period_s"),
    ("update_period_s = 10.0\nforecast_error = -0.5", "forecast_error"),
])
def test_dynamic_wind_fields_are_validated(write_scenario, extra, says):
    text = MINIMAL.replace("speeds = [[1.0, 2.0], [3.0, 4.0]]", f"speeds = [[1.0, 2.0], [3.0, 4.0]]\n{extra}")
    with pytest.raises(ScenarioError, match=says):
        load_scenario(write_scenario(text))


def test_the_gate_refuses_another_grid_a_backwards_sequence_and_the_past():
    scenario = load_scenario(DYNAMIC)
    gate = ForecastGate(scenario, last_seq=3)
    wind = scenario.current_wind()
    assert "a 5 x 20 grid" in gate.refusal(forecast_of(scenario, wind, 4, 120.0, rows=5, cols=20), now=100.0)
    assert "does not follow 3" in gate.refusal(forecast_of(scenario, wind, 2, 120.0), now=100.0)
    assert "in the past" in gate.refusal(forecast_of(scenario, wind, 4, 50.0), now=100.0)
    assert gate.refusal(forecast_of(scenario, wind, 4, 120.0), now=100.0) is None and gate.last_seq == 4


def test_a_forged_sequence_number_is_refused_and_costs_nothing():
    """The forecast bomb: sequence 2^31 - 1 once meant 2^31 steps of the wind model in the station's loop."""
    scenario = load_scenario(DYNAMIC)
    gate = ForecastGate(scenario, last_seq=3)
    wind = scenario.current_wind()
    bomb = forecast_of(scenario, wind, 2**31 - 1, 120.0)
    assert "jumps from 3" in gate.refusal(bomb, now=100.0) and gate.last_seq == 3  # the genuine next one still follows
    assert "two update periods ahead" in gate.refusal(forecast_of(scenario, wind, 4, 1e6), now=100.0)
    assert gate.refusal(forecast_of(scenario, wind, 5, 120.0), now=100.0) is None  # one was lost: a small jump is fine
    status = scenario.wind.snap(wind)
    bombed = reachable_statuses(scenario.wind, scenario.regions, status, 2**31 - 1)  # the hull saturates: it stops there
    saturated = reachable_statuses(scenario.wind, scenario.regions, status, 500)
    assert all(np.array_equal(a, b) for a, b in zip(bombed, saturated))
    trusting = ForecastGate(scenario, 0, wind)  # the plausibility check itself, asked for 2^31 steps
    assert not len(trusting.implausible(bomb))


def test_the_gate_flags_what_the_wind_model_cannot_produce_and_only_that():
    scenario = load_scenario(DYNAMIC)
    timeline = WindTimeline(scenario.wind, scenario.regions)
    gate = ForecastGate(scenario, 0, timeline.speeds)
    for seq in range(1, 60):  # the model's own steps are never flagged
        assert not len(gate.implausible(forecast_of(scenario, timeline.advance(), seq, 30.0 * seq)))
    strong = np.flatnonzero(timeline.speeds > scenario.wind.zeta)
    calm = forecast_of(scenario, np.zeros(100), 60, 1800.0)  # calm everywhere, at once
    assert len(strong) and set(strong) <= set(gate.implausible(calm).tolist())
    assert gate.trusted[0] == 59  # a flagged forecast is not the one the next is judged against
    later = forecast_of(scenario, timeline.speeds, 63, 1890.0)  # four steps on, the last trusted field is reachable again
    assert not len(gate.implausible(later)) and gate.trusted[0] == 63


def test_a_flagged_forecast_of_calm_never_calms_a_strong_region(replanner_over):
    wind = np.full(100, 3.0)
    _, _, monitor, replanner = replanner_over(refuse=False, planned_seq=0, wind=wind)
    scenario = replanner.scenario
    region = scenario.regions.region_index(500.0, 500.0)
    wind[region] = 9.0
    replanner.field = wind.copy()
    replanner.gate = ForecastGate(scenario, 0, wind)
    lure = wind.copy()
    lure[region] = 0.0  # 9 -> 0 m/s in one step: eq. (1) moves a region by one status at a time
    believed = replanner.believed(forecast_of(scenario, lure, 1, 30.0))
    assert believed.speeds[region] == 9.0 and np.array_equal(np.delete(believed.speeds, region), np.delete(lure, region))
    assert replanner.flagged[0]["regions"] == [region] and "flagged" in monitor.events[-1]["text"]
    assert replanner.report()["flagged_forecasts"][0]["seq"] == 1


class FakeTransfers:
    """The client's mission transfers: every upload counted, refused when the client refuses."""

    def __init__(self, client) -> None:
        self.client, self.started = client, []

    def start(self, uav_id, job):
        self.client.uploads += 1
        self.started.append(uav_id)

    def wait(self):
        error = "vehicle {}: mission refused (MAV_MISSION_DENIED)" if self.client.refuse else None
        return {u: TransferResult(error and error.format(u), ended=time.perf_counter()) for u in self.started}


class FakeClient:
    """The station's MAVLink client, as far as the replanner uses it; uploads can be refused."""

    def __init__(self, refuse: bool) -> None:
        self.refuse, self.uploads, self.holds, self.repositions = refuse, 0, [], []
        self.vehicles = {i: VehicleState(i, mission_seq=1) for i in (1, 2, 3)}
        self.encoder = types.SimpleNamespace(mission_item_int_encode=lambda *a: types.SimpleNamespace(
            seq=a[2], command=a[4], frame=a[3], x=a[11], y=a[12], z=a[13]))

    def transfers(self):
        return FakeTransfers(self)

    def transfer_missions(self, jobs):
        transfers = self.transfers()
        for uav_id, job in jobs.items():
            transfers.start(uav_id, job)
        return transfers.wait()

    def hold(self, system_id):
        self.holds.append(system_id)

    def reposition(self, system_id, lat, lon):
        self.repositions.append(system_id)


def flying_monitor(scenario, client, wind):
    from utm_protocol.messages import State

    paths = {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}
    monitor = Monitor(scenario, paths, client, wind)
    for t in (0.0, 1.0):  # every UAV 1 m along the straight line to its goal
        for u in scenario.uavs:
            direction = np.subtract(u.goal, u.start) / np.hypot(*np.subtract(u.goal, u.start))
            monitor.on_state(State("vehicle", u.id, t, np.asarray(u.start) + direction * t, np.zeros(2), u.radius, "flying"))
    return monitor


@pytest.fixture
def replanner_over(tmp_path):
    """replanner_over(refuse, planned_seq): a replanner on a calm field, every UAV 1 s into its straight flight."""
    stores = []

    def make(refuse: bool, planned_seq: int, wind=None):
        scenario = load_scenario(DYNAMIC)
        client = FakeClient(refuse)
        monitor = flying_monitor(scenario, client, np.full(100, 1.0) if wind is None else wind)
        stores.append(open_store(tmp_path / "h.sqlite"))
        return scenario, client, monitor, Replanner(scenario, client, monitor, PlanningService(stores[-1]), planned_seq, say=lambda _: None)

    yield make
    for store in stores:
        store.close()


def test_a_refused_replan_is_retried_then_reported_and_the_uav_held(replanner_over):
    scenario, client, monitor, replanner = replanner_over(refuse=True, planned_seq=0)
    wind = np.full(100, 1.0)
    blocked = wind.copy()
    blocked[scenario.regions.region_index(500.0, 500.0)] = 9.0  # across UAV 1's straight line (0,0) -> (980,940)
    replanner.hear(forecast_of(scenario, blocked, 1, 30.0))
    replanner.poll(speedup=50.0)
    assert client.uploads == 2  # tried twice
    failed = [r for r in replanner.records if r.source == "failed"]
    assert [r.uav for r in failed] == [1] and "MAV_MISSION_DENIED" in failed[0].detail
    assert client.holds == [1]  # its old mission crosses the strong region: held where it is (that is free)
    texts = [e["text"] for e in monitor.events]
    assert any("not accepted" in t and "keeps its mission" in t for t in texts)
    assert any(t.startswith("UAV 1 holds where it is") for t in texts)
    assert monitor.uavs[1].holding_since is not None and monitor.uavs[1].replans == 0


def test_bad_forecasts_replan_nothing_and_a_silent_forecast_is_reported(replanner_over):
    scenario, client, monitor, replanner = replanner_over(refuse=False, planned_seq=2)
    strong = np.full(100, 9.0)
    replanner.hear(forecast_of(scenario, strong[:50], 3, 30.0, rows=5, cols=10))
    replanner.hear(forecast_of(scenario, strong, 1, 30.0))  # an old sequence number
    replanner.hear(forecast_of(scenario, strong, 3, -10.0))  # in the past (the monitor is at t = 1 s)
    replanner._last_forecast_at -= 10.0  # ten wall seconds of silence: at 50x, 500 simulated s, past 3 periods
    replanner.poll(speedup=50.0)
    assert client.uploads == 0 and not replanner.records and not client.holds
    assert len(replanner.rejected) == 3
    texts = [e["text"] for e in monitor.events]
    assert sum(t.startswith("rejected forecast") for t in texts) == 3
    assert any(t.startswith("forecast lost") for t in texts)


def test_a_vehicle_flies_on_when_its_mission_is_replaced_in_flight_and_repositions_to_hold():
    from gcs.mission import mission_items
    from pymavlink.dialects.v20 import common as mavlink
    from sim_vehicles.mission import MissionItem
    from sim_vehicles.vehicle import Vehicle
    from utm_protocol import modes

    scenario = load_scenario(SCENARIOS / "small.toml")
    uav = scenario.uavs[0]
    vehicle = Vehicle(scenario, uav, scenario.current_wind(), "straight")
    encoder = mavlink.MAVLink(None)

    def mission(points):
        return [MissionItem.from_message(m) for m in mission_items(encoder, uav.id, np.asarray(points, float), scenario)]

    start = np.asarray(uav.start, float)
    vehicle.set_mission(mission([start, start + (5.0, 0.0)]))
    vehicle.arm()
    vehicle.set_mode(modes.MAIN_AUTO, modes.AUTO_MISSION)
    for k in range(10):
        vehicle.step(k * 0.05, 0.05)
    assert vehicle.body.status.value == "flying"
    sent_from = vehicle.body.position.copy() - (0.3, 0.0)  # the station planned from where the vehicle was a moment ago
    vehicle.set_mission(mission([sent_from, sent_from + (0.0, 4.0)]))
    assert vehicle.body.status.value == "flying" and vehicle.current == 1  # item 0 is behind it: not flown back to
    vehicle.reposition(start)
    assert vehicle.mode == modes.LOITER and vehicle.body.status.value == "armed"
    for k in range(10, 200):
        vehicle.step(k * 0.05, 0.05)
    assert np.hypot(*(vehicle.body.position - start)) <= scenario.vehicles.acceptance_radius + 1e-6  # went there and holds


@pytest.mark.parametrize("lead", [30.0, 0.0])
def test_the_fleet_announces_each_snapshot_ahead_and_puts_it_in_force_on_time(lead, write_scenario):
    from gcs.sitl import free_layout, free_tcp_port
    from sim_vehicles.fleet import Fleet, FleetOptions
    from sim_vehicles.mission import MissionItem
    from utm_protocol.ports import Ports

    text = DYNAMIC.read_text().replace("forecast_lead_s = 30.0", f"forecast_lead_s = {lead}")
    scenario = load_scenario(write_scenario(text))
    fleet = Fleet(scenario, FleetOptions(ports=Ports.from_base(free_layout(3), 3), listen=[f"tcp/127.0.0.1:{free_tcp_port()}"],
                                         obstacles=False))
    try:
        for k in range(10):  # before any take-off the weather's clock stands still
            fleet.step(k * 0.05)
        assert [f.seq for f in fleet.forecast()] == [0]
        vehicle = fleet.vehicles[0]  # one UAV takes off at t = 0 of the schedule below
        start = np.asarray(vehicle.uav.start, float)
        lat0, lon0 = vehicle.frame.to_int(*start)
        lat1, lon1 = vehicle.frame.to_int(*(start + (0.0, 50.0)))
        vehicle.set_mission([MissionItem(i, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, lat, lon, 20.0) for i, (lat, lon) in enumerate([(lat0, lon0), (lat1, lon1)])])
        vehicle.arm()
        vehicle.start_mission()
        seen = {}
        for k in range(0, 1300):  # 65 s at 20 Hz
            t = k * 0.05
            fleet.step(t)
            seen[round(t, 2)] = ([f.seq for f in fleet.forecast()], fleet.in_force.seq, fleet.vehicles[0].wind.copy())
        expect_announced = [0, 1] if lead > 0 else [0]
        assert seen[0.0][0] == expect_announced
        assert seen[29.95][1] == 0 and seen[30.0][1] == 1 and seen[60.0][1] == 2  # in force exactly every 30 s
        assert seen[29.95][0] == ([0, 1] if lead > 0 else [0])
        assert seen[30.0][0] == ([1, 2] if lead > 0 else [1])
        np.testing.assert_array_equal(seen[30.0][2], WindTimeline(scenario.wind, scenario.regions).advance())  # snapshot 1
        assert not np.array_equal(seen[29.95][2], seen[30.0][2])  # the vehicles fly the field in force
    finally:
        fleet.close()


@pytest.mark.parametrize("damage", ["truncated", "overwritten"])
def test_a_store_that_breaks_in_flight_falls_back_to_a_star_and_says_so(replanner_over, tmp_path, damage):
    """Truncating the SQLite file mid-flight once gave SIGBUS (its memory-mapped WAL index) or a traceback, and no report."""
    scenario, client, monitor, replanner = replanner_over(refuse=False, planned_seq=0)
    replanner.service.insert(scenario, np.full(100, 1.0), [], 0.0)  # the store is in use
    with open(tmp_path / "h.sqlite", "r+b") as db:
        if damage == "truncated":
            db.truncate(0)
        else:
            db.write(b"\xff" * 4096)
    blocked = np.full(100, 1.0)
    blocked[scenario.regions.region_index(500.0, 500.0)] = 9.0
    replanner.hear(forecast_of(scenario, blocked, 1, 30.0))
    replanner.poll(speedup=50.0)
    answered = [r for r in replanner.records if r.uav == 1]
    assert answered and answered[0].source == "A*" and "the store failed" in answered[0].detail, replanner.records
    assert any("were not stored" in e["text"] for e in monitor.events)


def test_a_store_made_immutable_in_flight_still_replans_and_says_what_it_could_not_keep(replanner_over, tmp_path):
    import subprocess

    scenario, client, monitor, replanner = replanner_over(refuse=False, planned_seq=0)
    replanner.service.insert(scenario, np.full(100, 1.0), [], 0.0)
    db = tmp_path / "h.sqlite"
    assert subprocess.run(["chattr", "+i", str(db)]).returncode == 0, "this test makes the file immutable as root (chattr)"
    try:
        blocked = np.full(100, 1.0)
        blocked[scenario.regions.region_index(500.0, 500.0)] = 9.0
        replanner.hear(forecast_of(scenario, blocked, 1, 30.0))
        replanner.poll(speedup=50.0)
    finally:
        subprocess.run(["chattr", "-i", str(db)])
    assert [r.source for r in replanner.records if r.uav == 1] in (["A*"], ["database + tuning"])
    assert any("were not stored" in e["text"] for e in monitor.events), monitor.events
