"""Before a shared epoch (workers and hosts start on one clock a few seconds ahead) simulated time is
negative: every telemetry message must still encode, its unsigned time fields held at 0."""

from __future__ import annotations

import time

from gcs.sitl import free_layout
from planner.scenario import load_scenario
from sim_vehicles.clock import SimClock
from sim_vehicles.endpoint import DEFAULT_RATES_HZ, Endpoint
from sim_vehicles.vehicle import Vehicle
from tests.helpers.paths import SCENARIOS
from utm_protocol.ports import Ports


def test_every_stream_encodes_before_the_epoch():
    scenario = load_scenario(SCENARIOS / "small.toml")
    clock = SimClock(20.0, time.time() + 5.0)  # t = 0 five wall seconds from now
    assert clock.now() < 0 and clock.usec() == 0 and clock.boot_ms() == 0
    endpoint = Endpoint(Vehicle(scenario, scenario.uavs[0], scenario.current_wind()), 0, clock, Ports.from_base(free_layout(3), 3))
    try:
        for msg_id in DEFAULT_RATES_HZ:
            msg = endpoint._message(msg_id)
            assert msg is not None and len(msg.pack(endpoint.mav)) > 0
    finally:
        endpoint.close()


def test_positions_converted_for_all_vehicles_at_once_are_each_ones_own():
    from sim_vehicles.endpoint import convert_positions

    scenario = load_scenario(SCENARIOS / "small.toml")
    clock = SimClock(1.0)
    ports = Ports.from_base(free_layout(3), 3)
    endpoints = [Endpoint(Vehicle(scenario, uav, scenario.current_wind()), i, clock, ports) for i, uav in enumerate(scenario.uavs)]
    try:
        wall = time.time()
        for e in endpoints:
            e.links[0].heard_at = wall  # a station on the line: positions are due
        assert all(e.geodetic_due(wall) for e in endpoints)
        convert_positions(endpoints, wall)
        for e in endpoints:
            assert not e.geodetic_due(wall)  # converted already...
            lat, lon, _ = e.vehicle.frame.to_geodetic(*e.geodetic_key())
            assert e._geodetic()[:2] == (lat, lon)  # ...to what converting its own position gives
    finally:
        for e in endpoints:
            e.close()
