"""Example scripted mission tests, written the way a user of the plugin would (see docs/mission-tests.md)."""

from pathlib import Path

import pytest

pytestmark = pytest.mark.fleet

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_three_uavs_reach_their_targets_around_the_buildings(sitl_fleet):
    flight = sitl_fleet(SCENARIOS / "small.toml", speedup=20, avoider="safe")
    report = flight.fly()
    assert report["all_reached"]
    for uav in report["uavs"]:
        assert uav["separation_violations"] == 0
        assert not uav["entered_strong_wind"]
        assert uav["max_cross_track_m"] < 0.5  # the straight avoider follows its A* path
        assert uav["min_clearance_to_static_obstacles_m"] >= 0  # A* keeps the radius clear of the building


def test_a_vehicle_killed_mid_flight_is_marked_lost_and_the_others_finish(sitl_fleet):
    import time

    flight = sitl_fleet(SCENARIOS / "small.toml", speedup=10, separate=True)
    killed = {}

    def kill_uav_2_midway(monitor):
        record = monitor.uavs[2]
        if not killed and len(record.trajectory) > 20:
            flight.kill(2)
            killed["at"] = time.time()

    report = flight.fly(on_tick=kill_uav_2_midway)
    outcomes = {u["id"]: u["outcome"] for u in report["uavs"]}
    assert outcomes == {1: "completed", 2: "lost", 3: "completed"}
    lost_at = flight.station.monitor.uavs[2].lost_at
    assert lost_at - killed["at"] <= 3.5
    texts = [e["text"] for e in report["events"]]
    assert "UAV 2 left the zenoh bus (liveliness token gone)" in texts, texts
    assert all(e["flight_time_s"] is not None and e["flight_time_s"] >= 0 for e in report["events"])
