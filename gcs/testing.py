"""Scripted mission tests: a pytest plugin (entry point `utm_gcs`) with a SITL fleet fixture.

    def test_small_case(sitl_fleet):
        flight = sitl_fleet("scenarios/small.toml", speedup=20)
        report = flight.fly()
        assert report["all_reached"]

``sitl_fleet(scenario, speedup=20, separate=False, db=None, avoider="drl")`` starts `sim-vehicles` for the
scenario on free loopback ports (each fleet its own ports and zenoh endpoint, so tests may run in
parallel; signed MAVLink and zenoh over mutual TLS with access control, keys of its own), connects a ground station to it and returns a ``Flight``. ``flight.fly()`` plans
(database query -> tuning -> insert, or fresh A*), uploads, flies and returns the report dict;
``fly(on_tick=...)`` calls back with the monitor during the flight, ``fly(direct=True)`` skips
planning (each mission is its goal alone), ``fly(time_limit=S)`` stops after S simulated seconds; with ``separate=True``
``flight.kill(uav_id)`` kills one vehicle's process mid-flight. Everything is stopped after the
test; outputs go to the test's tmp_path.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from gcs.monitor import Monitor
from gcs.sitl import SpawnedFleet
from gcs.station import GroundStation, StationOptions
from planner.scenario import load_scenario
from utm_protocol import credentials
from utm_protocol.liveness import SPAWNED_FIRST_HEARTBEAT_S
from utm_protocol.signing import new_key


class Flight:
    def __init__(self, scenario_path: str | Path, speedup: float, out: Path, separate: bool, db: str | None, avoider: str = "drl") -> None:
        self.scenario = load_scenario(scenario_path)
        out.mkdir(parents=True, exist_ok=True)
        key = out / "fleet.key"  # signed MAVLink and mutual-TLS zenoh, as `gcs fly --spawn-sitl` flies
        new_key(key, force=True)
        credentials.init(out / "zenoh", force=True)
        self.fleet = SpawnedFleet(self.scenario.path, speedup, len(self.scenario.uavs), [u.id for u in self.scenario.uavs], separate,
                                  avoider=avoider, signing_key=key, zenoh_tls=out / "zenoh").start()
        options = StationOptions(db=db or str(out / "history.sqlite"), gcs_port=self.fleet.gcs_port,
                                 zenoh_connect=[self.fleet.zenoh], out=out, live=False, speedup=speedup, signing_key=key,
                                 zenoh_credentials=credentials.load(out / "zenoh", "station"),
                                 heartbeat_timeout=SPAWNED_FIRST_HEARTBEAT_S, spawned_failures=self.fleet.failures)
        self.messages: list[str] = []
        self.station = GroundStation(self.scenario, options, self.messages.append)
        self.speedup = speedup
        try:
            self.station.connect()
        except BaseException:
            self.close()  # the fixture never saw this flight: stop its fleet here, or it flies on beside the next tests
            raise

    @property
    def client(self):
        return self.station.client

    def kill(self, uav_id: int) -> None:
        self.fleet.kill(uav_id)

    def fly(self, on_tick: Callable[[Monitor], None] | None = None, direct: bool = False, time_limit: float | None = None) -> dict:
        return self.station.run(direct, time_limit, on_tick)

    def close(self) -> None:
        try:
            self.station.close()
        finally:
            self.fleet.stop()


@pytest.fixture
def sitl_fleet(tmp_path):
    flights: list[Flight] = []

    def start(scenario: str | Path, speedup: float = 20.0, separate: bool = False, db: str | None = None, avoider: str = "drl") -> Flight:
        flight = Flight(scenario, speedup, tmp_path / f"flight{len(flights)}", separate, db, avoider)
        flights.append(flight)
        return flight

    yield start
    errors = []
    for flight in flights:  # every fleet is stopped, even when closing an earlier flight fails
        try:
            flight.close()
        except Exception as exc:  # raised below, once the others are stopped
            errors.append(exc)
    if errors:
        raise errors[0]
