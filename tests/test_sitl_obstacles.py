"""Dynamic obstacles and the fleet's life cycle, with real processes."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
import zenoh
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import MavlinkClient
from utm_protocol.bus import make_config
from utm_protocol.messages import decode_state
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.mavlink import frame_of
from tests.helpers.mavlink import items_for, start_mission, wait_for

pytestmark = pytest.mark.fleet

HEADON = ROOT / "tests" / "data" / "headon.toml"


def test_obstacle_flies_uav_1s_mission_backwards_and_the_straight_avoider_loses_separation(sitl):
    fleet = sitl(HEADON, "--avoider", "straight", speedup=10.0)
    frame = frame_of(HEADON)
    obstacle: list = []
    session = zenoh.open(make_config([], [fleet.zenoh]))
    sub = session.declare_subscriber("utm/obstacle/1/state", lambda s: obstacle.append(decode_state(s.payload.to_bytes())))
    try:
        with MavlinkClient(fleet.gcs_port) as client:
            client.wait_heartbeats([1], timeout=20)
            wait_for(lambda: len(obstacle) > 0, 20, "the obstacle's state")
            assert obstacle[-1].status == "waiting" and tuple(obstacle[-1].position) == (35.0, 10.0)
            client.upload_mission(1, items_for(client, 1, frame, [(5.0, 10.0), (20.0, 14.0), (35.0, 10.0)]))
            client.arm(1)
            client.set_mission_mode(1)
            wait_for(lambda: obstacle[-1].status == "moving", 20, "the obstacle to set off")
            wait_for(lambda: any("lost separation with obstacle 1" in t for _, t in tuple(client.vehicles[1].texts)), 40,
                     "the head-on loss of separation")
            moving = [o for o in obstacle if o.status == "moving"]
            assert any(abs(o.position[1] - 10.0) > 1.0 for o in moving)  # it follows the mission's dog-leg, not a line
    finally:
        sub.undeclare()
        session.close()


def test_the_safety_filter_dodges_the_head_on_obstacle_and_still_arrives(sitl):
    fleet = sitl(HEADON, "--avoider", "safe", speedup=10.0)
    frame = frame_of(HEADON)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        start_mission(client, 1, frame, [(5.0, 10.0), (35.0, 10.0)])
        wait_for(lambda: client.vehicles[1].mission_state == mavlink.MISSION_STATE_COMPLETE, 60, "the mission to complete")
        assert not any("lost separation" in t for _, t in tuple(client.vehicles[1].texts))


def test_ctrl_c_stops_the_fleet_cleanly(sitl):
    fleet = sitl(SCENARIOS / "small.toml", speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1, 2, 3], timeout=20)
    fleet.process.send_signal(signal.SIGINT)
    try:
        out, err = fleet.process.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        fleet.process.send_signal(signal.SIGUSR1)  # every thread's stack to stderr
        time.sleep(1.0)
        fleet.process.kill()
        _, err = fleet.process.communicate(timeout=10)
        pytest.fail(f"the fleet did not stop within 20 s of SIGINT; its threads:\n{err}")
    assert fleet.process.returncode == 0, err
    assert "stopped after" in out and "Traceback" not in err


def test_bad_scenario_exits_2_without_a_traceback(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text("[world]\nbounds = [0, 1]\n")
    result = subprocess.run([sys.executable, "-m", "sim_vehicles", str(bad)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "world.bounds" in result.stderr and "Traceback" not in result.stderr
    unknown = subprocess.run([sys.executable, "-m", "sim_vehicles", str(SCENARIOS / "small.toml"), "--only", "9"],
                             capture_output=True, text=True, timeout=60)
    assert unknown.returncode == 2 and "UAV ids [9]" in unknown.stderr


def test_mode_and_heartbeat_follow_px4_encoding(sitl):
    fleet = sitl(SCENARIOS / "small.toml", "--no-obstacles", speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([3], timeout=20)
        assert client.command(3, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4) == mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: client.vehicles[3].in_mission_mode, 5, "the AUTO.MISSION custom mode in the heartbeat")
        assert client.command(3, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 8, 0) == mavlink.MAV_RESULT_DENIED
