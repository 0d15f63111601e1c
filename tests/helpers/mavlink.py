"""Small pymavlink-side steps shared by the SITL tests."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from gcs.link import MavlinkClient
from gcs.mission import frame_of as scenario_frame
from planner.geodesy import LocalFrame
from planner.scenario import Scenario, load_scenario


def frame_of(scenario: Scenario | str | Path) -> LocalFrame:
    """The local frame of a scenario, or of the scenario file at a path."""
    return scenario_frame(scenario if isinstance(scenario, Scenario) else load_scenario(scenario))


def items_for(client: MavlinkClient, sysid: int, frame: LocalFrame, points, alt: float = 5.0):
    return [client.waypoint_item(sysid, i, *frame.to_geodetic(x, y)[:2], alt) for i, (x, y) in enumerate(points)]


def start_mission(client: MavlinkClient, sysid: int, frame: LocalFrame, points) -> None:
    """Upload a waypoint mission, arm and switch to PX4's mission mode."""
    client.upload_mission(sysid, items_for(client, sysid, frame, points))
    client.arm(sysid)
    client.set_mission_mode(sysid)


def wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@contextlib.asynccontextmanager
async def mavsdk_mission(port: int):
    """MAVSDK as a ground station on a vehicle's API port: its MissionRaw plugin for the first autopilot."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        yield MissionRawAsync(system)
