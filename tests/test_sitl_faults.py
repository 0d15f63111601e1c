"""Faults on the vehicle side: lossy links, garbage, strong wind, a neighbour that goes silent."""

from __future__ import annotations

import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import LinkError, MavlinkClient
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import Sitl, free_port
from tests.helpers.relay import LossyRelay
from tests.helpers.mavlink import frame_of, items_for, start_mission, wait_for

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"
WINDY = ROOT / "tests" / "data" / "windy.toml"


@pytest.mark.parametrize("loss", [0.2])
def test_mission_upload_through_a_lossy_relay(sitl, loss):
    fleet = sitl(SMALL, "--no-obstacles", "--only", "1")  # the relay carries one vehicle's link
    client_port = free_port()
    relay = LossyRelay(fleet.gcs_port, client_port, loss, seed=7)
    try:
        with MavlinkClient(client_port) as client:
            client.wait_heartbeats([1], timeout=30)
            frame = frame_of(SMALL)
            points = [(-4 + 0.5 * i, -3 + 0.3 * i) for i in range(30)]
            items = items_for(client, 1, frame, points)
            client.upload_mission(1, items, timeout=0.3, retries=15)
            back = client.download_mission(1, timeout=0.3, retries=15)
            assert [(i.x, i.y) for i in back] == [(i.x, i.y) for i in items]
        assert relay.dropped > 0
    finally:
        relay.close()


def test_mission_upload_fails_cleanly_when_everything_is_lost(sitl):
    fleet = sitl(SMALL, "--no-obstacles", "--only", "1")
    client_port = free_port()
    relay = LossyRelay(fleet.gcs_port, client_port, 0.0)
    try:
        with MavlinkClient(client_port) as client:
            client.wait_heartbeats([1], timeout=30)
            relay.loss = 1.0
            items = items_for(client, 1, frame_of(SMALL), [(1.0, 1.0), (2.0, 2.0)])
            began = time.time()
            with pytest.raises(LinkError, match="vehicle 1: mission upload timed out"):
                client.upload_mission(1, items, timeout=0.2, retries=4)
            assert time.time() - began < 5
    finally:
        relay.close()


def test_garbage_floods_and_foreign_messages_do_not_stall_a_vehicle(sitl):
    fleet = sitl(SMALL, "--no-obstacles")
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        target = client.vehicles[1].address
        rng = random.Random(3)
        noise = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        for i in range(3000):
            choice = i % 4
            if choice == 0:
                data = bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300)))
            elif choice == 1:
                data = b"\xfd" + bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 20)))  # truncated v2 frame
            elif choice == 2:
                data = other.command_long_encode(42, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(other)
            else:
                data = other.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(other)[:-3]  # bad length / checksum
            noise.sendto(data, target)
        noise.close()
        assert client.command(1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == mavlink.MAV_RESULT_ACCEPTED
        assert not client.vehicles[1].armed  # the foreign arm command was for system 42


def test_a_vehicle_flown_into_strong_wind_reports_a_crash(sitl):
    fleet = sitl(WINDY, "--avoider", "straight", speedup=20.0)  # the safety filter would refuse to go in
    frame = frame_of(WINDY)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        start_mission(client, 1, frame, [(10.0, 10.0), (30.0, 10.0)])
        wait_for(lambda: client.vehicles[1].system_status == mavlink.MAV_STATE_EMERGENCY, 30, "the crash")
        texts = [t for _, t in tuple(client.vehicles[1].texts)]
        assert any("crashed: wind 9 m/s exceeds zeta 7 m/s" in t for t in texts)
        with pytest.raises(LinkError, match="arming refused"):
            client.arm(1)  # a crashed vehicle stays down


def test_two_processes_see_each_other_over_zenoh_and_drop_a_silent_neighbour(tmp_path):
    import zenoh

    from utm_protocol.bus import make_config
    from utm_protocol.messages import decode_state

    epoch = str(time.time())
    first = Sitl(SMALL, "--only", "1", "--no-obstacles", "--epoch", epoch, speedup=5.0)
    second = Sitl(SMALL, "--only", "2", "--no-obstacles", "--epoch", epoch, "--zenoh-connect", first.zenoh, speedup=5.0)
    seen: dict[int, tuple] = {}
    session = zenoh.open(make_config([], [first.zenoh]))
    sub = session.declare_subscriber("utm/vehicle/*/state", lambda s: seen.__setitem__(decode_state(s.payload.to_bytes()).id, decode_state(s.payload.to_bytes())))
    try:
        wait_for(lambda: 1 in seen and ("vehicle", 2) in seen[1].tracked, 30, "vehicle 1 tracking vehicle 2")
        wait_for(lambda: 2 in seen and ("vehicle", 1) in seen[2].tracked, 30, "vehicle 2 tracking vehicle 1")
        second.stop()
        stopped = time.time()
        wait_for(lambda: ("vehicle", 2) not in seen[1].tracked, 10, "vehicle 1 dropping the silent track")
        assert time.time() - stopped < 10
    finally:
        sub.undeclare()
        session.close()
        first.stop()
        second.stop()


def test_the_safety_filter_will_not_fly_into_strong_wind(sitl):
    fleet = sitl(WINDY, "--avoider", "safe", speedup=20.0)
    frame = frame_of(WINDY)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        start_mission(client, 1, frame, [(10.0, 10.0), (30.0, 10.0)])
        time.sleep(3.0)  # 60 simulated seconds: enough to have crossed into the eastern region
        assert client.vehicles[1].system_status != mavlink.MAV_STATE_EMERGENCY
        x, _, _ = frame.to_local(client.vehicles[1].lat, client.vehicles[1].lon)
        assert 18.0 < x < 20.0  # waiting at the boundary (x = 20) with its radius of clearance


def test_a_vehicle_flown_into_a_building_reports_a_crash(sitl):
    fleet = sitl(SMALL, "--avoider", "straight", "--no-obstacles", "--only", "1", speedup=20.0)
    frame = frame_of(SMALL)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        start_mission(client, 1, frame, [(0.0, 0.0), (5.0, 2.5), (10.0, 5.0)])  # through the circular building at (5, 2.5)
        wait_for(lambda: client.vehicles[1].system_status == mavlink.MAV_STATE_EMERGENCY, 30, "the crash")
        assert any("crashed: flew into a static obstacle" in t for _, t in tuple(client.vehicles[1].texts))


def test_a_spawned_fleet_that_dies_of_an_error_says_why(tmp_path):
    import subprocess
    import sys

    from gcs.sitl import SpawnedFleet

    fleet = SpawnedFleet(SCENARIOS / "small.toml", 1.0, log_dir=tmp_path)
    fleet.logs = {0: tmp_path / "sim-vehicles.log", 2: tmp_path / "sim-vehicles-uav2.log"}
    scripts = {0: "import sys; print('starting'); sys.exit('avoider blew up')", 2: "import time; time.sleep(30)"}
    for uav_id, script in scripts.items():
        with open(fleet.logs[uav_id], "w") as out:  # as `_spawn` does: the output to the process's log file
            fleet.processes[uav_id] = subprocess.Popen([sys.executable, "-c", script], stdout=out, stderr=subprocess.STDOUT)
    fleet.processes[0].wait()
    fleet.processes[2].kill()  # killed on purpose (a test's flight.kill): not an error
    fleet.processes[2].wait()
    assert fleet.failures() == [f"sim-vehicles exited with status 1: starting\navoider blew up (all of it: {fleet.logs[0]})"]
    fleet.stop()
    assert fleet.logs[0].exists()  # a log the user asked for stays
