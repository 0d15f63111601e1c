"""A pymavlink ground-station client against real `sim-vehicles` processes."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import LinkError, MavlinkClient
from planner.scenario import load_scenario
from tests.helpers.mavlink import frame_of, items_for, wait_for
from tests.helpers.paths import SCENARIOS

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"




@pytest.fixture
def small():
    return load_scenario(SMALL)


def test_upload_download_arm_fly_a_mission(sitl, small):
    fleet = sitl(SMALL, "--no-obstacles")
    frame = frame_of(small)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1, 2, 3], timeout=20)
        hb = client.vehicles[1]
        assert not hb.armed
        wait_for(lambda: len(client.vehicles[1].wind_reports) > 0, 5, "a WIND_COV from vehicle 1")
        t, speed = client.vehicles[1].wind_reports[-1]
        wind = small.current_wind()[small.regions.region_index(*small.uav(1).start)]
        assert speed == pytest.approx(wind) and t >= 0  # the true wind where it stands, on its clock
        points = [(0.0, 0.0), (2.0, 1.0), (4.0, 3.0)]
        items = items_for(client, 1, frame, points)
        client.upload_mission(1, items)
        back = client.download_mission(1)
        assert [(i.x, i.y, i.command, i.frame) for i in back] == [(i.x, i.y, i.command, i.frame) for i in items]
        client.arm(1)
        client.set_mission_mode(1)
        wait_for(lambda: client.vehicles[1].mission_state == mavlink.MISSION_STATE_COMPLETE, 30, "mission complete")
        assert client.vehicles[1].reached == [0, 1, 2]
        state = client.vehicles[1]
        done_at = time.time()
        wait_for(lambda: state.position_time > done_at, 5, "a position after the mission")
        x, y, _ = frame.to_local(state.lat, state.lon)
        assert math.dist((x, y), points[-1]) <= small.vehicles.acceptance_radius + 0.05
        assert state.armed and state.in_mission_mode


def test_a_200_item_mission_round_trips_unchanged(sitl, small):
    fleet = sitl(SMALL, "--no-obstacles")
    frame = frame_of(small)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([2], timeout=20)
        points = [(-4 + 18 * (i % 20) / 19, -4 + 18 * (i // 20) / 9) for i in range(200)]
        items = items_for(client, 2, frame, points)
        client.upload_mission(2, items)
        back = client.download_mission(2)
        assert len(back) == 200
        assert [(i.seq, i.x, i.y, i.z) for i in back] == [(i.seq, i.x, i.y, i.z) for i in items]


def test_invalid_item_is_refused_and_the_old_mission_kept(sitl, small):
    fleet = sitl(SMALL, "--no-obstacles")
    frame = frame_of(small)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        good = items_for(client, 1, frame, [(1.0, 1.0), (2.0, 2.0)])
        client.upload_mission(1, good)
        far = items_for(client, 1, frame, [(1.0, 1.0), (500.0, 2.0)])  # outside the 20 m world
        with pytest.raises(LinkError, match="MAV_MISSION_INVALID_PARAM6_Y"):
            client.upload_mission(1, far)
        odd = items_for(client, 1, frame, [(1.0, 1.0)])
        odd[0].command = mavlink.MAV_CMD_DO_DIGICAM_CONTROL
        with pytest.raises(LinkError, match="MAV_MISSION_UNSUPPORTED"):
            client.upload_mission(1, odd)
        back = client.download_mission(1)
        assert [(i.x, i.y) for i in back] == [(i.x, i.y) for i in good]
        assert client.clear_mission(1) == mavlink.MAV_MISSION_ACCEPTED
        assert client.download_mission(1) == []


def test_every_command_is_acknowledged(sitl):
    fleet = sitl(SMALL, "--no-obstacles")
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        assert client.command(1, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_UNSUPPORTED
        assert client.command(1, 31999) == mavlink.MAV_RESULT_UNSUPPORTED
        assert client.command(1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
        assert client.command(1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50_000) == mavlink.MAV_RESULT_ACCEPTED
        assert client.command(1, mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_DENIED  # no mission yet
