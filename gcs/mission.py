"""Planned paths -> MAVLink missions and QGroundControl .plan files.

Local metres become WGS84 from the scenario's geodetic origin (pymap3d); every waypoint is a
MAV_CMD_NAV_WAYPOINT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT at the scenario's flight altitude,
with the scenario's acceptance radius in param2.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from planner.geodesy import LocalFrame
from planner.scenario import Scenario


def frame_of(scenario: Scenario) -> LocalFrame:
    return LocalFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)


def mission_items(encoder: Any, system_id: int, waypoints: np.ndarray, scenario: Scenario) -> list[Any]:
    """MISSION_ITEM_INT messages for one UAV's path (its start included, so progress counts from 0)."""
    frame = frame_of(scenario)
    v = scenario.vehicles
    points = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    items = []
    for seq, (lat, lon) in enumerate(zip(*frame.to_int_many(points[:, 0], points[:, 1]))):
        items.append(encoder.mission_item_int_encode(
            system_id, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
            0.0, v.acceptance_radius, 0.0, float("nan"), lat, lon, v.altitude, mavlink.MAV_MISSION_TYPE_MISSION,
        ))
    return items


def same_mission(sent: list[Any], received: list[Any]) -> bool:
    """A read-back mission equals the uploaded one (position, command, frame, altitude)."""
    key = lambda m: (m.seq, m.command, m.frame, m.x, m.y, round(m.z, 3))  # noqa: E731
    return [key(m) for m in sent] == [key(m) for m in received]


def qgc_plan(waypoints: np.ndarray, scenario: Scenario, max_speed: float) -> dict:
    """A QGroundControl plan file (fileType Plan, version 1) for one UAV's path."""
    frame = frame_of(scenario)
    alt = scenario.vehicles.altitude
    home = frame.to_geodetic(*waypoints[0])
    items = []
    for i, (x, y) in enumerate(np.asarray(waypoints, dtype=float)):
        lat, lon, _ = frame.to_geodetic(x, y)
        items.append({
            "type": "SimpleItem", "autoContinue": True, "command": mavlink.MAV_CMD_NAV_WAYPOINT, "doJumpId": i + 1,
            "frame": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "params": [0, scenario.vehicles.acceptance_radius, 0, None, round(lat, 8), round(lon, 8), alt],
            "AMSLAltAboveTerrain": None, "Altitude": alt, "AltitudeMode": 1,
        })
    return {
        "fileType": "Plan", "version": 1, "groundStation": "utm-groundstation",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2, "firmwareType": mavlink.MAV_AUTOPILOT_PX4, "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": max_speed, "hoverSpeed": max_speed,
            "plannedHomePosition": [round(home[0], 8), round(home[1], 8), round(scenario.origin.alt, 3)],
            "items": items,
        },
    }


def write_plans(out: Path, scenario: Scenario, paths: dict[int, np.ndarray]) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for uav in scenario.uavs:
        if uav.id in paths:
            path = out / f"uav{uav.id}.plan"
            path.write_text(json.dumps(qgc_plan(paths[uav.id], scenario, uav.max_speed), indent=2))
            written.append(path)
    return written
