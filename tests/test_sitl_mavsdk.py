"""MAVSDK-Python (4.x) flies a mission on a `sim-vehicles` vehicle, as a user of that tool would."""

from __future__ import annotations

import pytest

import asyncio
import math

from pymavlink.dialects.v20 import common as mavlink

from planner.geodesy import LocalFrame
from planner.scenario import load_scenario
from tests.helpers.paths import SCENARIOS

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"


def mission_items(frame: LocalFrame, points, alt: float = 5.0) -> list[MissionItem]:
    items = []
    for seq, (x, y) in enumerate(points):
        lat, lon, _ = frame.to_geodetic(x, y)
        items.append(MissionItem(seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
                                 0.0, 0.3, 0.0, float("nan"), int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0))
    return items


async def fly(port: int, items: list[MissionItem]) -> dict:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK saw no autopilot"
        mission, action, telemetry = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
        await mission.upload_mission(items)
        downloaded = await mission.download_mission()
        await action.arm()
        await mission.start_mission()
        progress = []
        async for p in mission.subscribe_mission_progress():
            progress.append((p.current, p.total))
            if p.total and p.current == p.total:
                break
        finished = await mission.is_mission_finished()
        for _ in range(50):  # the progress stream and this query travel separately: give it the next message
            if finished:
                break
            await asyncio.sleep(0.1)
            finished = await mission.is_mission_finished()
        async for position in telemetry.subscribe_position():
            last = (position.latitude_deg, position.longitude_deg)
            break
        return {"downloaded": downloaded, "progress": progress, "finished": finished, "position": last}


def test_mavsdk_uploads_reads_back_arms_starts_and_sees_the_mission_finish(sitl):
    scenario = load_scenario(SMALL)
    frame = LocalFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
    fleet = sitl(SMALL, "--no-obstacles", speedup=10.0)
    points = [(0.5, 0.5), (3.0, 1.0), (5.0, 0.0)]
    items = mission_items(frame, points)
    result = asyncio.run(asyncio.wait_for(fly(fleet.api_port(0), items), timeout=90))
    assert [(i.x, i.y, i.command) for i in result["downloaded"]] == [(i.x, i.y, i.command) for i in items]
    assert result["finished"] is True, result["progress"]
    assert result["progress"][-1] == (3, 3)
    x, y, _ = frame.to_local(*result["position"])
    assert math.dist((x, y), points[-1]) < 0.5
