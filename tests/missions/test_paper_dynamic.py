"""The dynamic-wind experiment (scenarios/paper-dynamic.toml): the wind changes every 30 s in flight.

With replanning the station answers each forecast; without it (the baseline, `--no-replan`) a
UAV meets a region that turned strong under its plan. The fleet's truth and the station's
forecasts are different processes that talk only over zenoh.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import pytest

from tests.helpers.attacks import poison_station, poison_vehicles

pytestmark = pytest.mark.fleet

DYNAMIC = Path(__file__).resolve().parents[2] / "scenarios" / "paper-dynamic.toml"


def test_with_replanning_every_uav_arrives_clear_of_strong_wind(sitl_fleet, tmp_path):
    """With, in flight, the attack that once left the station unable to replan or hold: timestamps
    poisoned on every stream between the station and the vehicles, by someone without the key."""
    flight = sitl_fleet(DYNAMIC, speedup=50, db=str(tmp_path / "history.sqlite"))
    poisoned = []

    def poison(monitor):
        if len(poisoned) < 3 and monitor.flight_time() > 20.0 * (len(poisoned) + 1):
            poisoned.append(monitor.flight_time())
            poison_vehicles([flight.fleet.ports.gcs_local_base + i for i in range(3)])
            poison_station(flight.fleet.gcs_port, [1, 2, 3])

    report = flight.fly(on_tick=poison)
    assert len(poisoned) == 3
    assert report["all_reached"], (report["uavs"], report["replanning"], [e for e in report["events"] if "no UAV affected" not in e["text"]])
    for uav in report["uavs"]:
        assert not uav["entered_strong_wind"] and uav["separation_violations"] == 0
        assert uav["min_clearance_to_strong_wind_m"] > 0
    replans = report["replanning"]["replans"]
    accepted = [r for r in replans if r["source"] in ("database + tuning", "A*")]
    assert accepted and report["uavs"][0]["replans"] >= 1  # UAV 1's path was crossed by strong wind
    assert any(r["source"] == "database + tuning" for r in accepted)  # the database is reused in flight
    assert all(r["latency_s"] < 2.0 and "turning strong" in r["cause"] for r in accepted)
    assert len(flight.station.monitor.uavs[1].superseded) == report["uavs"][0]["replans"]


def test_without_replanning_a_uav_meets_the_strong_wind(sitl_fleet, tmp_path):
    flight = sitl_fleet(DYNAMIC, speedup=50, db=str(tmp_path / "history.sqlite"))
    flight.station.options.replan = False
    report = flight.fly()
    assert not report["all_reached"]
    failed = [u for u in report["uavs"] if u["outcome"] != "completed"]
    assert any(u["outcome"] == "crashed" and "exceeds zeta" in u["crash_reason"] or u["min_clearance_to_strong_wind_m"] < 1.0
               for u in failed), failed
    assert all(r["source"] == "not replanned (--no-replan)" for r in report["replanning"]["replans"])
    assert all(u["replans"] == 0 for u in report["uavs"])


def test_mavsdk_attached_to_a_vehicle_sees_the_mission_replaced_in_flight(sitl_fleet, tmp_path):
    from tests.helpers.mavlink import mavsdk_mission

    flight = sitl_fleet(DYNAMIC, speedup=25, db=str(tmp_path / "history.sqlite"))
    outcome: dict = {}
    flying = threading.Thread(target=lambda: outcome.setdefault("report", flight.fly()))

    async def watch() -> list:
        async with mavsdk_mission(flight.fleet.ports.api_port(0)) as mission:  # vehicle 1's API port
            flying.start()
            while not flight.station.monitor or not flight.station.monitor.uavs[1].superseded:
                await asyncio.sleep(0.1)
            return await mission.download_mission()

    items = asyncio.run(asyncio.wait_for(watch(), timeout=200))
    flying.join(timeout=200)
    record = flight.station.monitor.uavs[1]
    replanned = (record.superseded + [record.planned])[1]  # the first plan made in flight
    from gcs.mission import frame_of

    frame = frame_of(flight.scenario)
    downloaded = [frame.from_int(i.x, i.y) for i in items]
    assert len(downloaded) == len(replanned)
    assert max(abs(a - b) for p, q in zip(downloaded, replanned) for a, b in zip(p, q)) < 0.05  # the new mission, in WGS84
    assert outcome["report"]["all_reached"]
