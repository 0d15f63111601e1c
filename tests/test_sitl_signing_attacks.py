"""Attacks on MAVLink signing by someone without the fleet key: poisoning a stream's timestamp,
replaying a captured frame on a vehicle's other link, relaying a vehicle's signed heartbeat to
the station. Each once defeated signing (trust, second round)."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.helpers.attacks import poison_station, poison_vehicles
from tests.helpers.mavlink import frame_of, start_mission, wait_for
from tests.helpers.paths import SCENARIOS
from utm_protocol import modes, signing
from utm_protocol.param_encoding import INT32, pack
from utm_protocol.signing import read_key

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"
ROUTE = [(0.0, 0.0), (0.0, 4.0), (-1.0, 4.0)]


@pytest.fixture
def keyed(signed_fleet):
    fleet, station, key = signed_fleet
    return fleet, station, read_key(key)


def test_poisoned_timestamps_lock_nobody_out(keyed):
    fleet, station, _ = keyed
    poison_vehicles([fleet.ports.gcs_local_base + i for i in range(3)])
    poison_station(fleet.gcs_port, [1, 2, 3])
    time.sleep(0.3)
    for uav in (1, 2, 3):  # every genuine command of the station is still believed, and every vehicle still heard
        start_mission(station, uav, frame_of(SMALL), ROUTE)
    wait_for(lambda: all(station.vehicles[u].armed and station.vehicles[u].in_mission_mode for u in (1, 2, 3)), 10, "all flying")
    heard = station.vehicles[1].last_heartbeat
    wait_for(lambda: station.vehicles[1].last_heartbeat > heard, 5, "a heartbeat after the poison")
    assert fleet.process.poll() is None


def test_a_frame_captured_on_one_link_is_refused_on_the_other(keyed):
    fleet, station, secret = keyed
    start_mission(station, 1, frame_of(SMALL), ROUTE)
    wait_for(lambda: station.vehicles[1].in_mission_mode, 10, "mission mode")
    holder = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)  # a second station with the key, whose frame is captured
    signing.sign(holder, secret)
    captured = holder.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          modes.MAIN_AUTO, modes.AUTO_LOITER, 0, 0, 0, 0).pack(holder)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(captured, ("127.0.0.1", fleet.ports.api_local_base))  # as sent, on vehicle 1's API link
        wait_for(lambda: station.vehicles[1].custom_mode == modes.LOITER, 5, "the genuine frame obeyed")
        station.set_mission_mode(1)
        wait_for(lambda: station.vehicles[1].in_mission_mode, 5, "mission mode again")
        s.sendto(captured, ("127.0.0.1", fleet.ports.gcs_local_base))  # replayed on its station link
        time.sleep(1.5)
    assert station.vehicles[1].in_mission_mode  # the replay changed nothing


def test_a_relayed_heartbeat_does_not_draw_the_station_s_traffic(keyed):
    fleet, station, _ = keyed
    address = station.vehicles[1].address
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as relay:
        relay.bind(("127.0.0.1", fleet.api_port(0)))  # where vehicle 1's API link sends its signed heartbeats
        relay.settimeout(0.2)
        from_station = relayed = 0
        deadline = time.time() + 4.0
        while time.time() < deadline:
            try:
                data, sender = relay.recvfrom(65535)
            except TimeoutError:
                continue
            if sender[1] == fleet.gcs_port:
                from_station += 1
            else:
                relay.sendto(data, ("127.0.0.1", fleet.gcs_port))
                relayed += 1
    assert relayed >= 2
    assert station.vehicles[1].address == address and from_station == 0
    assert station.command(1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED


def test_unsigned_reads_are_answered_aside_and_change_nothing_the_station_hears(keyed):
    """Exempt means exempt from changing anything: once an unsigned SET_MESSAGE_INTERVAL(WIND_COV, -1) sent to the
    station's port silenced a vehicle's measured wind, and PARAM_REQUEST_LIST filled the station's report with
    false "parameter set" events."""
    fleet, station, _ = keyed
    positions: list[float] = []
    station.on_message(lambda uav, msg: positions.append(time.time()) if uav == 1 and msg.get_type() == "GLOBAL_POSITION_INT" else None)
    stranger = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.5)
        for msg in (stranger.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_WIND_COV, -1, 0, 0, 0, 0, 0),
                    stranger.request_data_stream_encode(1, 1, 0, 50, 1), stranger.param_request_list_encode(1, 1)):
            s.sendto(msg.pack(stranger), ("127.0.0.1", fleet.ports.gcs_local_base))  # vehicle 1's station link
        answers = []
        deadline = time.time() + 2.0
        while time.time() < deadline:
            try:
                answers += stranger.parse_buffer(s.recv(65535)) or []
            except TimeoutError:
                pass
    kinds = [m.get_type() for m in answers]
    assert kinds.count("PARAM_VALUE") >= 5 and "COMMAND_ACK" in kinds  # the one who asked is answered
    assert next(m for m in answers if m.get_type() == "COMMAND_ACK").result == mavlink.MAV_RESULT_DENIED
    positions.clear()
    heard = len(station.vehicles[1].wind_reports)
    time.sleep(3.0)
    assert len(station.vehicles[1].wind_reports) > heard  # its measured wind still comes (2 Hz)
    assert len(positions) <= 3.0 * 5 * 1.5  # GLOBAL_POSITION_INT at its 5 Hz, not at the 50 asked for
    assert not list(station.vehicles[1].param_values)  # no parameter values the station did not ask for
    station.send(1, station.encoder.param_set_encode(1, 1, b"UTM_AVOIDER", pack(INT32, 1), INT32))
    wait_for(lambda: list(station.vehicles[1].param_values), 5, "the announced change")
    assert list(station.vehicles[1].param_values)[-1] == ("UTM_AVOIDER", 1)  # INT32 read as one, not as 1.4e-45
