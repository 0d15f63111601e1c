"""Messages a third party can send a vehicle over MAVLink: crafted, fuzzed or just unkind.
Each is refused with the protocol's own error, none takes a vehicle down, and the vehicle keeps
flying for its station."""

from __future__ import annotations

import math
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import LinkError, MavlinkClient
from tests.helpers.attacks import fuzzed_frames
from tests.helpers.mavlink import frame_of, start_mission, wait_for
from tests.helpers.processes import resident_mb
from tests.helpers.paths import SCENARIOS
from utm_protocol import modes
from utm_protocol.liveness import heartbeat_period

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"
NAN, INF = float("nan"), float("inf")


def ack_of(client: MavlinkClient, command: int, *params: float) -> int:
    return client.command(1, command, *params, retries=2)


def test_non_finite_and_out_of_range_commands_are_refused_and_the_vehicle_lives(sitl):
    fleet = sitl(SMALL, speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1, 2, 3], timeout=20)
        denied = mavlink.MAV_RESULT_DENIED
        crafted = [
            (mavlink.MAV_CMD_REQUEST_MESSAGE, NAN),
            (mavlink.MAV_CMD_REQUEST_MESSAGE, INF),
            (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, NAN, 4),
            (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1e12, 4),
            (mavlink.MAV_CMD_MISSION_START, INF),
            (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, -INF),
            (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 1000),
            (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, NAN),
            (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, NAN),
        ]
        for command, *params in crafted:
            assert ack_of(client, command, *params) == denied, (command, params)
        # a float MISSION_ITEM whose latitude is NaN ends the upload with MAV_MISSION_INVALID
        acks = []
        client.on_message(lambda sysid, msg: acks.append(msg.type) if msg.get_type() == "MISSION_ACK" and sysid == 1 else None)
        client.send(1, client.encoder.mission_count_encode(1, 1, 1, 0))
        time.sleep(0.3)
        client.send(1, client.encoder.mission_item_encode(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                          mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, NAN, 8.5, 5.0, 0))
        wait_for(lambda: mavlink.MAV_MISSION_INVALID in acks, 5, "MISSION_ACK INVALID")
        beat = client.vehicles[1].last_heartbeat
        wait_for(lambda: client.vehicles[1].last_heartbeat > beat, 5, "the next heartbeat")
        start_mission(client, 1, frame_of(SMALL), [(0.0, 0.0), (0.0, 3.0)])  # and it still flies
        wait_for(lambda: 1 in client.vehicles[1].reached or client.vehicles[1].mission_seq >= 1, 30, "the mission flown")
    assert fleet.process.poll() is None


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_frame_cut_short_does_not_deafen_the_vehicle(sitl, tmp_path, signed):
    """Two bytes from anyone, the start of a MAVLink 2 frame that promises 255 payload bytes: the
    station's next command is still answered at its first try (each datagram is parsed on its own;
    before, the vehicle took the next 13 packets it heard as the rest of that frame, signed or not)."""
    from utm_protocol.signing import new_key, read_key

    key = tmp_path / "fleet.key"
    new_key(key)
    fleet = sitl(SMALL, *(["--signing-key", str(key)] if signed else []), speedup=5.0)
    with MavlinkClient(fleet.gcs_port, secret=read_key(key) if signed else None) as client:
        client.wait_heartbeats([1], timeout=60)  # a clean checkout compiles the avoider's kernels first
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.sendto(b"\xfd\xff", client.vehicles[1].address)
        time.sleep(0.2)
        result = client.command(1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT, timeout=2.0, retries=0)
        assert result == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_fuzzed_frames_take_no_vehicle_down(sitl, tmp_path, signed, fuzz_count):
    """Random bytes, truncated and corrupted frames, and valid frames of every message a vehicle
    handles with random, extreme and non-finite fields. Unsigned, the handlers themselves meet
    them (and the link follows its last sender until the station's next heartbeat wins it back);
    signed, the fleet refuses what would change anything, and the station keeps the link."""
    from utm_protocol.signing import new_key, read_key

    key = tmp_path / "fleet.key"
    new_key(key)
    fleet = sitl(SMALL, *(["--signing-key", str(key)] if signed else []), speedup=5.0)
    frames = fuzzed_frames(random.Random(16), fuzz_count)
    with MavlinkClient(fleet.gcs_port, secret=read_key(key) if signed else None) as client:
        client.wait_heartbeats([1], timeout=20)
        vehicle = client.vehicles[1].address
        before = resident_mb(fleet.process.pid)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            for k, frame in enumerate(frames):
                attacker.sendto(frame, vehicle)
                if k % 500 == 499:
                    time.sleep(0.05)  # let the fleet drain its socket: a flood beyond its buffer is only dropped
        time.sleep(1.0)
        assert fleet.process.poll() is None, fleet.process.communicate()[1][-3000:]
        grown = resident_mb(fleet.process.pid) - before
        print(f"fleet resident memory grew {grown:.1f} MB over {fuzz_count} fuzzed inputs")
        assert grown < 100.0
        beat = client.vehicles[1].last_heartbeat
        wait_for(lambda: client.vehicles[1].last_heartbeat > beat, 15, "heartbeats after the fuzzing")
        # missions still work once an upload the fuzzer left half done has timed out (4 s; without signing,
        # any sender may start an upload)
        item = client.waypoint_item(1, 0, *frame_of(SMALL).to_geodetic(0.0, 0.0)[:2], 5.0)
        deadline = time.time() + 10
        while True:
            try:
                client.upload_mission(1, [item])
                break
            except LinkError:
                if time.time() > deadline:
                    raise
                time.sleep(0.5)


def test_one_stray_datagram_does_not_take_the_telemetry(sitl):
    fleet = sitl(SMALL, speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.heartbeat_period = heartbeat_period(5.0)  # as the station does: once a second of the vehicles' clock
        client.wait_heartbeats([1], timeout=20)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stray:
            stray.bind(("127.0.0.1", 0))
            stray.sendto(b"\x00", client.vehicles[1].address)  # once enough to redirect the link to the sender
            stray.settimeout(0.5)
            beat = client.vehicles[1].last_heartbeat
            wait_for(lambda: client.vehicles[1].last_heartbeat > beat + 0.5, 5, "heartbeats still coming to the station")
            with pytest.raises(TimeoutError):
                stray.recvfrom(1000)


def test_in_air_disarm_needs_the_force_value_and_streams_are_capped(sitl):
    fleet = sitl(SMALL, speedup=2.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        start_mission(client, 1, frame_of(SMALL), [(0.0, 0.0), (0.0, 4.0), (-1.0, 4.0)])
        wait_for(lambda: client.vehicles[1].armed and client.vehicles[1].mission_state == mavlink.MISSION_STATE_ACTIVE, 20, "flying")
        assert ack_of(client, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED
        assert client.vehicles[1].armed
        positions = []
        client.on_message(lambda sysid, msg: positions.append(time.time()) if sysid == 1 and msg.get_type() == "GLOBAL_POSITION_INT" else None)
        client.send(1, client.encoder.request_data_stream_encode(1, 1, 0, 1000, 1))  # 1000 Hz asked
        time.sleep(0.5)
        positions.clear()
        time.sleep(2.0)
        assert len(positions) <= 2 * 50 * 1.2  # at most 50 Hz on the station link
        assert ack_of(client, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED


def test_a_vehicle_that_loses_its_station_holds_and_says_so(sitl):
    fleet = sitl(SMALL, speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.heartbeat_period = heartbeat_period(5.0)  # as the station does: once a second of the vehicles' clock
        client.wait_heartbeats([1], timeout=20)
        from utm_protocol.messages import SCHEMA_VERSION  # noqa: F401  (the contract is importable from tests)
        from sim_vehicles.params import INT32, REAL32, pack

        for name, kind, value in (("NAV_DLL_ACT", INT32, 1), ("COM_DL_LOSS_T", REAL32, 2.0)):
            client.send(1, client.encoder.param_set_encode(1, 1, name.encode(), pack(kind, value), kind))
        time.sleep(0.3)
        start_mission(client, 1, frame_of(SMALL), [(0.0, 0.0), (0.0, 10.0), (-3.0, 10.0), (-3.0, 0.0), (0.0, 0.0)])
        wait_for(lambda: client.vehicles[1].in_mission_mode and client.vehicles[1].armed, 10, "in mission mode")
        time.sleep(1.0)
        assert client.vehicles[1].custom_mode != modes.LOITER  # heartbeats once a simulated second: no false loss
        client.heartbeating = False  # the station goes silent
        wait_for(lambda: client.vehicles[1].custom_mode == modes.LOITER, 10, "AUTO.LOITER after the datalink loss")
        assert any("datalink lost: holding" in t for _, t in tuple(client.vehicles[1].texts))
        client.heartbeating = True
        wait_for(lambda: any("datalink regained" in t for _, t in tuple(client.vehicles[1].texts)), 10, "the datalink regained")
    assert math.isfinite(fleet.base)


def test_a_stream_turned_off_on_the_station_link_still_flows_to_the_api_link(sitl):
    fleet = sitl(SMALL, speedup=2.0)
    with MavlinkClient(fleet.gcs_port) as station, MavlinkClient(fleet.api_port(0)) as tool:
        for client in (station, tool):
            client.wait_heartbeats([1], timeout=20)
        counts = {"station": 0, "tool": 0}
        for name, client in (("station", station), ("tool", tool)):
            client.on_message(lambda sysid, msg, name=name: counts.__setitem__(name, counts[name] + 1)
                              if sysid == 1 and msg.get_type() == "ATTITUDE" else None)
        assert station.command(1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1) == mavlink.MAV_RESULT_ACCEPTED
        time.sleep(0.5)
        counts.update(station=0, tool=0)
        time.sleep(2.0)
        assert counts["station"] == 0 and counts["tool"] >= 6  # 5 Hz on the API link, as before
        answer = []
        tool.on_message(lambda sysid, msg: answer.append(msg.interval_us) if msg.get_type() == "MESSAGE_INTERVAL" else None)
        assert tool.command(1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE) == mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: answer, 5, "MESSAGE_INTERVAL")
        assert answer[0] == 200000
