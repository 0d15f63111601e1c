"""A fleet hears its own vehicles' states as it hears another process's: decoded from the payload it put on
zenoh (for the other sessions only), so stepping a fleet in dense traffic is reproducible, and what a vehicle
tracks of a neighbour of its own process is what a listener of another session hears."""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np

from gcs.sitl import free_layout, free_tcp_port
from planner.scenario import parse_scenario
from sim_vehicles.fleet import Fleet, FleetOptions
from sim_vehicles.mission import MissionItem
from utm_protocol.bus import Bus, make_config
from utm_protocol.ports import Ports


def crossing(count: int = 8):
    """Two groups 4 m apart crossing at right angles in a 120 m square: every vehicle meets the other group."""
    half, uavs = count // 2, []
    for n in range(count):
        group, k = divmod(n, half)
        if group == 0:
            start, goal = (40.0, 100.0 + 4.0 * k), (160.0, 100.0 + 4.0 * k)
        else:
            start, goal = (100.0 + 4.0 * k, 40.0), (100.0 + 4.0 * k, 160.0)
        uavs.append({"id": n + 1, "start": list(start), "goal": list(goal), "radius": 0.6, "max_speed": 5.0})
    data = {"name": "crossing", "world": {"bounds": [0.0, 200.0, 0.0, 200.0]}, "wind": {"rows": 1, "cols": 1, "speeds": [[2.0]]},
            "uav": uavs}
    return parse_scenario(data, Path("crossing.toml"))


def start(fleet: Fleet) -> None:
    """Every vehicle's mission, start to goal, armed and started (what a station does over MAVLink)."""
    for v in fleet.vehicles:
        items = [MissionItem(seq, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, *v.frame.to_int(*point), 20.0)
                 for seq, point in enumerate((v.uav.start, v.uav.goal))]
        v.set_mission(items)
        v.arm()
        v.start_mission()


def fly(steps: int, listen: str):
    scenario = crossing()
    fleet = Fleet(scenario, FleetOptions(speedup=1000.0, ports=Ports.from_base(free_layout(len(scenario.uavs)), len(scenario.uavs)),
                                         listen=[listen], obstacles=False, serve_forecast=False))
    try:
        start(fleet)
        tracked_somewhere = 0
        for k in range(steps):
            fleet.step(k * fleet.dt)
            tracked_somewhere += sum(len(v.tracks) for v in fleet.vehicles)
        positions = np.array([(v.body.x, v.body.y, v.body.vx, v.body.vy) for v in fleet.vehicles])
        return positions, tracked_somewhere, fleet.bus.rejected_total
    finally:
        fleet.close()


def test_stepping_a_fleet_in_dense_traffic_is_reproducible():
    first, tracked, rejected = fly(400, f"tcp/127.0.0.1:{free_tcp_port()}")
    second, _, _ = fly(400, f"tcp/127.0.0.1:{free_tcp_port()}")
    assert tracked > 100  # the vehicles did see each other
    assert rejected == 0
    assert np.array_equal(first, second)


def test_a_vehicle_hears_its_own_process_neighbours_as_another_session_does():
    port = free_tcp_port()
    scenario = crossing()
    fleet = Fleet(scenario, FleetOptions(speedup=1000.0, ports=Ports.from_base(free_layout(len(scenario.uavs)), len(scenario.uavs)),
                                         listen=[f"tcp/127.0.0.1:{port}"], obstacles=False, serve_forecast=False))
    heard = collections.defaultdict(list)
    listener = Bus(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    listener.on_states(lambda s: heard[(s.kind, s.id)].append(s))
    delivered = []
    own = fleet.vehicles[0]
    observe = own.observe_many
    own.observe_many = lambda states, now, believable=None: (delivered.extend(states), observe(states, now, believable))
    try:
        time.sleep(1.0)  # the listener's session joins
        start(fleet)
        for k in range(60):
            fleet.step(k * fleet.dt)
        time.sleep(0.5)
        by_time = {(s.kind, s.id, s.t): s for states in heard.values() for s in states}
        others = [s for s in delivered if (s.kind, s.id) != ("vehicle", own.id)]
        assert len(others) > 20, "vehicle 1 heard nobody of its own process"
        for s in others:
            remote = by_time[(s.kind, s.id, s.t)]  # the same state as another session heard it
            assert s.position.tolist() == remote.position.tolist() and s.velocity.tolist() == remote.velocity.tolist()
        assert all(len(heard[("vehicle", v.id)]) >= 59 for v in fleet.vehicles)
    finally:
        listener.close()
        fleet.close()
