"""Zenoh with credentials (`--zenoh-tls`): mutual TLS keeps out whoever holds no certificate of the
fleet's CA, and access control holds each member to its role, at a fleet and at a router."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from planner.scenario import load_scenario
from tests.helpers.bus import forged, member_bus
from tests.helpers.mavlink import wait_for
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import free_port, stop_process
from utm_protocol import credentials
from utm_protocol.bus import Bus, make_config
from utm_protocol.messages import Forecast, State

SMALL = SCENARIOS / "small.toml"
FAKE_SEQ = 999_999  # the forecast an impostor would answer with


def calm_forecast() -> Forecast:
    """What an impostor would answer utm/wind/forecast with: calm everywhere."""
    scenario = load_scenario(SMALL)
    w = scenario.wind
    return Forecast(scenario.name, scenario.bounds, w.rows, w.cols, w.zeta, np.zeros(w.rows * w.cols), FAKE_SEQ, 0.0)


def start_of_uav_1() -> np.ndarray:
    return np.array(load_scenario(SMALL).uav(1).start, float)


def tracked_by_uav_1(heard: list[State], count: int = 10) -> set[int]:
    return {ident for s in [s for s in heard if s.id == 1][-count:] for kind, ident in s.tracked if kind == "vehicle"}


def put_phantoms(sessions: dict[int, Bus], heard: list[State], rounds: int = 40) -> None:
    """Each session claims, every 50 ms, a plausible UAV of its own id 2 m beside UAV 1."""
    near = start_of_uav_1()
    for n in range(rounds):
        now = max(s.t for s in heard if s.id in (1, 2, 3))
        for ident, bus in sessions.items():
            bus.session.put(f"utm/vehicle/{ident}/state", forged(ident, now, near + (2.0 * np.cos(ident), 2.0 * np.sin(ident))))
        time.sleep(0.05)


@pytest.fixture
def roster(tmp_path):
    directory = tmp_path / "zenoh"
    credentials.init(directory)
    credentials.issue(directory, "fleet-b", "fleet", [4])  # another host's fleet: UAV 4 only
    credentials.issue(directory, "fleet-c", "fleet", [79])  # a fleet that does fly UAV 79: the control
    return directory


@pytest.mark.fleet
def test_without_credentials_of_the_fleet_ca_nobody_joins(sitl, roster, tmp_path):
    fleet = sitl(SMALL, "--stats", speedup=2.0, zenoh_tls=roster)
    station = member_bus(roster, "station", fleet.zenoh)
    heard: list[State] = []
    station.on_states(heard.append)
    other_ca = tmp_path / "other"
    credentials.init(other_ca)
    attackers = {
        77: Bus(make_config([], [fleet.zenoh])),  # TLS, no certificate
        78: Bus(make_config([], [fleet.zenoh.replace("tls/", "tcp/")])),  # plain TCP at the TLS port
        79: Bus(make_config([], [fleet.zenoh], credentials=credentials.load(other_ca, "fleet"))),  # a certificate of another CA
    }
    overheard: list[State] = []
    for bus in attackers.values():
        bus.on_states(overheard.append)
        bus.serve_wind_forecast(lambda: [calm_forecast()])
    try:
        wait_for(lambda: any(s.id == 1 for s in heard), 20, "vehicle 1's state at the station's member session")
        time.sleep(1.0)
        put_phantoms(attackers, heard)
        answers = station.get_wind(timeout=2.0)
        assert not [s for s in overheard if s.id not in attackers]  # they hear nothing (but their own puts)...
        assert not tracked_by_uav_1(heard) & set(attackers)  # ...make no vehicle swerve...
        assert answers and all(f.seq != FAKE_SEQ for f in answers)  # ...and answer no forecast query
    finally:
        for bus in [station, *attackers.values()]:
            bus.close()
    fleet.stop()


@pytest.fixture
def router(roster):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    process = subprocess.Popen([sys.executable, "-m", "sim_vehicles", "router", "--listen", endpoint, "--zenoh-tls", str(roster)],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    assert "TLS as member 'router' with access control" in line, line + process.stderr.read() if process.poll() is not None else line
    yield endpoint
    stop_process(process)
    process.communicate()


@pytest.mark.fleet
def test_each_member_speaks_only_as_its_role_allows(sitl, roster, router):
    fleet = sitl(SMALL, "--stats", "--zenoh-connect", router, speedup=2.0, zenoh_tls=roster)
    # clients: everything they say and hear goes through the router (peers might also meet the fleet directly)
    station = member_bus(roster, "station", router, "client")
    heard: list[State] = []
    station.on_states(heard.append)
    station_keys: list[bytes] = []
    station.session.declare_subscriber("utm/station/**", lambda sample: station_keys.append(sample.payload.to_bytes()))
    impostors = {80: member_bus(roster, "station", router, "client"), 81: member_bus(roster, "fleet-b", router, "client")}
    control = member_bus(roster, "fleet-c", router, "client")
    impostors[80].serve_wind_forecast(lambda: [calm_forecast()])  # a station is no weather service
    try:
        wait_for(lambda: any(s.id == 1 for s in heard), 20, "vehicle 1's state through the router")
        time.sleep(1.0)
        put_phantoms({**impostors, 79: control}, heard)
        impostors[81].session.put("utm/station/notice", b"from a fleet")
        impostors[80].session.put("utm/station/notice", b"from the station")
        answers = station.get_wind(timeout=2.0)
        wait_for(lambda: 79 in tracked_by_uav_1(heard, 40), 5, "UAV 1 tracking UAV 79, which fleet-c may speak for")
        assert not tracked_by_uav_1(heard, 40) & set(impostors)  # a station or another UAV's fleet cannot make it swerve
        assert {s.id for s in heard} & {80, 81} == set() and 79 in {s.id for s in heard}
        assert answers and all(f.seq != FAKE_SEQ for f in answers)  # only the fleet answers utm/wind/forecast
        assert station_keys == [b"from the station"]  # only the station publishes station keys
    finally:
        for bus in [station, control, *impostors.values()]:
            bus.close()
    fleet.stop()
