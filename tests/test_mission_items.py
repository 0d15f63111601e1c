"""Commands inside missions get the checks commands outside them get: speeds in MPC_XY_CRUISE's bounds,
finite acceptance radii, finite altitudes; and a mission's speed does not outlive it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.mission import mission_items
from planner.scenario import load_scenario
from sim_vehicles.mission import MissionItem
from sim_vehicles.vehicle import Vehicle
from tests.helpers.paths import SCENARIOS
from utm_protocol import modes

SCENARIO = load_scenario(SCENARIOS / "small.toml")
UAV = SCENARIO.uavs[0]


def waypoints(points) -> list[MissionItem]:
    return [MissionItem.from_message(m) for m in mission_items(mavlink.MAVLink(None), UAV.id, np.asarray(points, float), SCENARIO)]


def speed_item(speed: float) -> MissionItem:
    return dataclasses.replace(waypoints([UAV.start])[0], command=mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=speed)


@pytest.mark.parametrize("item, error", [
    (speed_item(1e-6), mavlink.MAV_MISSION_INVALID_PARAM2),  # once stopped a UAV, and the crawl carried into its next mission
    (speed_item(math.nan), mavlink.MAV_MISSION_INVALID_PARAM2),
    (speed_item(1e9), mavlink.MAV_MISSION_INVALID_PARAM2),
    (dataclasses.replace(waypoints([UAV.start])[0], param2=math.inf), mavlink.MAV_MISSION_INVALID_PARAM2),  # completed at once
    (dataclasses.replace(waypoints([UAV.start])[0], param2=-3.0), mavlink.MAV_MISSION_INVALID_PARAM2),
    (dataclasses.replace(waypoints([UAV.start])[0], z=math.nan), mavlink.MAV_MISSION_INVALID_PARAM7),
    (dataclasses.replace(waypoints([UAV.start])[0], z=1e12), mavlink.MAV_MISSION_INVALID_PARAM7),
])
def test_a_mission_item_outside_the_bounds_is_refused(item, error):
    assert Vehicle(SCENARIO, UAV, SCENARIO.current_wind(), "straight").validate(item) == error


def test_good_items_pass_and_a_missions_speed_goes_with_it():
    vehicle = Vehicle(SCENARIO, UAV, SCENARIO.current_wind(), "straight")
    start = np.asarray(UAV.start, float)
    first = [speed_item(0.5), *waypoints([start, start + (6.0, 0.0)])]
    assert all(vehicle.validate(item) is None for item in [*first, speed_item(-1.0), speed_item(2.0)])
    vehicle.set_mission(first)
    vehicle.arm()
    vehicle.set_mode(modes.MAIN_AUTO, modes.AUTO_MISSION)
    for k in range(20):
        vehicle.step(k * 0.05, 0.05)
    assert vehicle.mission_speed == 0.5 and float(np.hypot(vehicle.body.vx, vehicle.body.vy)) <= 0.5 + 1e-6
    vehicle.set_mission(waypoints([vehicle.body.position, start + (6.0, 4.0)]))
    assert vehicle.mission_speed is None  # the next mission flies at the cruise speed again
