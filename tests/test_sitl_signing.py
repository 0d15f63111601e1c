"""MAVLink 2 signing with the fleet key: a third party on the same host, without the key, can no
longer command a vehicle or mislead the station; MAVSDK (watching, unsigned) and MAVProxy (with
the key) still work."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import LinkError, MavlinkClient
from tests.helpers.mavlink import frame_of, items_for, start_mission, wait_for
from planner.scenario import load_scenario
from tests.helpers.paths import SCENARIOS
from utm_protocol import modes
from utm_protocol.signing import new_key, read_key

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"


@pytest.fixture
def keyed(signed_fleet):
    """A fleet signing with a new key, the station's signed client, and an attacker's unsigned one on the API port."""
    fleet, station, key = signed_fleet
    attacker = MavlinkClient(fleet.api_port(0), system_id=200)  # no key
    attacker.wait_heartbeats([1], timeout=20)
    yield fleet, station, attacker, key
    attacker.close()


def test_without_the_key_nobody_commands_a_vehicle(keyed):
    fleet, station, attacker, _ = keyed
    frame = frame_of(SMALL)
    start_mission(station, 1, frame, [(0.0, 0.0), (0.0, 4.0), (-1.0, 4.0)])
    wait_for(lambda: station.vehicles[1].armed and station.vehicles[1].in_mission_mode, 10, "flying for the station")
    with pytest.raises(LinkError, match="timed out"):  # its own mission: dropped unanswered, as PX4 drops it
        attacker.upload_mission(1, items_for(attacker, 1, frame, [(5.0, 5.0), (10.0, 10.0)]), retries=1)
    for command, *params in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196),
                             (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO, modes.AUTO_LOITER)):
        with pytest.raises(LinkError, match="no answer"):
            attacker.command(1, command, *params, retries=1)
    attacker.send(1, attacker.encoder.param_set_encode(1, 1, b"UTM_AVOIDER", 0.0, mavlink.MAV_PARAM_TYPE_INT32))
    for _ in range(5):  # MISSION_COUNT 65535 again and again once locked the station out of uploads
        attacker.send(1, attacker.encoder.mission_count_encode(1, 1, 65535, 0))
    time.sleep(0.5)
    assert station.vehicles[1].armed and station.vehicles[1].in_mission_mode  # not disarmed, not switched to LOITER
    back = station.download_mission(1)
    assert len(back) == 3  # still the station's mission
    station.upload_mission(1, items_for(station, 1, frame, [(0.0, 4.0), (-1.0, 4.0)]))  # and the station can still upload
    texts = [t for _, t in tuple(station.vehicles[1].texts)]
    assert sum("unsigned" in t and "from 200/190" in t for t in texts) == 1, texts  # said once per source
    assert fleet.process.poll() is None


def test_a_forged_status_text_does_not_fool_the_station(keyed):
    fleet, station, attacker, _ = keyed
    forger = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)  # pretends to be vehicle 3
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for msg in (forger.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_EMERGENCY),
                    forger.statustext_encode(mavlink.MAV_SEVERITY_CRITICAL, b"UAV 3 crashed: wind 9 m/s exceeds zeta 7 m/s")):
            s.sendto(msg.pack(forger), ("127.0.0.1", fleet.gcs_port))
    time.sleep(0.5)
    assert not any("crashed" in t for _, t in tuple(station.vehicles[3].texts))
    assert station.unsigned_dropped >= 2


def test_a_wrong_key_is_no_key(keyed, tmp_path):
    fleet, station, attacker, _ = keyed
    other = tmp_path / "other.key"
    new_key(other)
    impostor = MavlinkClient(fleet.api_port(1), system_id=201, secret=read_key(other))
    try:
        impostor.wait_heartbeats([2], timeout=20)  # it hears the vehicle (but does not believe it: signed with another key)
    except LinkError:
        pass
    with pytest.raises(LinkError):
        impostor.command(2, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, retries=1)
    impostor.close()
    assert not station.vehicles[2].armed


def test_read_only_traffic_stays_open_for_tools_that_cannot_sign(keyed):
    fleet, station, attacker, _ = keyed
    start_mission(station, 1, frame_of(SMALL), [(0.0, 0.0), (0.0, 4.0)])
    assert len(attacker.download_mission(1)) == 2  # mission reads
    assert attacker.command(1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED


def test_the_station_reports_mode_mission_and_parameter_changes_it_did_not_make(sitl_fleet):
    """Another holder of the key (a second ground station) meddles during a flight: each change is an event."""
    flight = sitl_fleet(SMALL, speedup=5, avoider="safe")
    other = MavlinkClient(flight.fleet.ports.api_port(0), system_id=201, secret=read_key(flight.fleet.signing_key))
    done = {}

    def meddle(monitor):
        if done or monitor.flight_time() < 1.0:
            return
        done["at"] = True
        other.wait_heartbeats([1], timeout=5)
        other.command(1, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO, modes.AUTO_LOITER)
        other.send(1, other.encoder.param_set_encode(1, 1, b"NAV_ACC_RAD", 0.8, mavlink.MAV_PARAM_TYPE_REAL32))
        goal = load_scenario(SMALL).uav(1).goal
        other.upload_mission(1, items_for(other, 1, frame_of(SMALL), [monitor.position(1), goal]))
        other.command(1, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO, modes.AUTO_MISSION)

    try:
        report = flight.fly(on_tick=meddle)
    finally:
        other.close()
    texts = [e["text"] for e in report["events"]]
    assert any("UAV 1 switched to PX4 mode 4.3, which this station did not ask for" in t for t in texts), texts
    assert any("UAV 1: parameter NAV_ACC_RAD was set to 0.8" in t for t in texts), texts
    assert any("UAV 1 flies a mission this station did not upload (2 waypoints)" in t for t in texts), texts
    assert not any("UAV 2" in t and "not" in t and "station" in t for t in texts)  # nothing false about the others
