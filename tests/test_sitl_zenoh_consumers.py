"""What a third party can put on the zenoh bus without credentials: states stamped far in the
future, phantoms at impossible speeds, a forged crash. Consumers check what they hear (time,
speed), and the station takes a crash only from the vehicle's own MAVLink."""

from __future__ import annotations

import re
import time
import types

import numpy as np
import pytest

from gcs.link import VehicleState
from gcs.monitor import Monitor
from planner.scenario import load_scenario
from tests.helpers.bus import forged
from tests.helpers.mavlink import wait_for
from tests.helpers.paths import SCENARIOS
from utm_protocol.bus import Bus, make_config
from utm_protocol.messages import State

SMALL = SCENARIOS / "small.toml"


@pytest.mark.fleet
def test_vehicles_do_not_track_states_from_the_future_or_at_impossible_speeds(sitl):
    fleet = sitl(SMALL, "--stats", speedup=2.0)
    attacker = Bus(make_config([], [fleet.zenoh]))
    heard: list[State] = []
    attacker.on_states(heard.append)
    try:
        wait_for(lambda: any(s.id == 1 for s in heard), 20, "vehicle 1's state")
        time.sleep(1.0)  # the fleet's subscription reaches the new session
        start = np.array(load_scenario(SMALL).uav(1).start)
        for _ in range(40):
            now = max(s.t for s in heard if s.id in (1, 2, 3))  # the fleet's clock (this session hears its own puts too)
            attacker.session.put("utm/vehicle/77/state", forged(77, 1e12, start + (2.0, 0.0)))  # once tracked forever
            attacker.session.put("utm/vehicle/78/state", forged(78, now, start + (0.0, 2.0), vel=(500.0, 0.0)))
            attacker.session.put("utm/vehicle/79/state", forged(79, now, start + (-2.0, 0.0)))  # plausible: a control
            time.sleep(0.05)
        latest = [s for s in heard if s.id == 1][-5:]
        assert any(("vehicle", 79) in s.tracked for s in latest)  # the forged states do reach the vehicle...
        assert not any(("vehicle", k) in s.tracked for s in latest for k in (77, 78))  # ...and these are not believed
    finally:
        attacker.close()
    out, _ = fleet.stop()
    disbelieved = int(re.search(r"disbelieved (\d+) states", out).group(1))
    assert disbelieved >= 40, out[-500:]


def monitor_of(client) -> Monitor:
    scenario = load_scenario(SMALL)
    paths = {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}
    return Monitor(scenario, paths, client, scenario.current_wind(), speedup=10.0)


def test_the_station_disbelieves_a_state_from_the_future_and_a_crash_only_the_bus_reports():
    client = types.SimpleNamespace(vehicles={i: VehicleState(i, last_heartbeat=time.time()) for i in (1, 2, 3)})
    monitor = monitor_of(client)
    for t in (5.0, 5.05):
        for uav_id in (1, 2, 3):
            monitor.on_state(State("vehicle", uav_id, t, np.zeros(2) + uav_id, np.zeros(2), 0.6, "flying"))
    monitor.on_state(State("vehicle", 2, 1e12, np.zeros(2), np.zeros(2), 0.6, "crashed"))  # would end the flight at once
    assert monitor.disbelieved == 1 and monitor.sim_time < 10.0
    monitor.on_state(State("vehicle", 3, 5.1, np.zeros(2) + 3, np.zeros(2), 0.6, "crashed"))  # a plausible forged crash
    monitor.check_links()
    assert monitor.uavs[3].outcome == "unfinished"  # the vehicle's MAVLink says nothing of a crash
    client.vehicles[3].system_status = 6  # MAV_STATE_EMERGENCY in its heartbeat: now it is one
    monitor.check_links()
    assert monitor.uavs[3].outcome == "crashed"


def test_a_lost_vehicle_whose_heartbeat_comes_back_is_no_longer_lost():
    client = types.SimpleNamespace(vehicles={i: VehicleState(i, last_heartbeat=time.time()) for i in (1, 2, 3)})
    monitor = monitor_of(client)
    monitor.lost_after = 0.2
    monitor.on_state(State("vehicle", 1, 5.0, np.zeros(2), np.zeros(2), 0.6, "flying"))
    client.vehicles[1].last_heartbeat = time.time() - 1.0
    monitor.check_links()
    assert monitor.uavs[1].outcome == "lost"
    client.vehicles[1].last_heartbeat = time.time()
    monitor.check_links()
    assert monitor.uavs[1].outcome == "unfinished"
    assert [e["text"].split(":")[0] for e in monitor.events if e["text"].startswith("UAV 1")] == ["UAV 1 lost", "UAV 1 back"]
