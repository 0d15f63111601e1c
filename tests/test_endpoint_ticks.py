"""An endpoint's 10 ms tick does work only when something is due (a fleet ticks every endpoint a hundred
times a second): the streams keep their rates, a peer that speaks gets its telemetry at the next tick,
and an event goes out at the next tick even when nothing else is due."""

from __future__ import annotations

import collections
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from gcs.sitl import free_layout
from planner.scenario import load_scenario
from sim_vehicles.clock import SimClock
from sim_vehicles.endpoint import Endpoint
from sim_vehicles.vehicle import Vehicle
from tests.helpers.paths import SCENARIOS
from utm_protocol.ports import Ports

TICK = 0.01


def make_endpoint() -> Endpoint:
    scenario = load_scenario(SCENARIOS / "small.toml")
    ports = Ports.from_base(free_layout(3), 3)
    return Endpoint(Vehicle(scenario, scenario.uavs[0], scenario.current_wind()), 0, SimClock(1.0), ports)


def record_sends(endpoint: Endpoint) -> tuple[collections.Counter, list[int]]:
    """What the endpoint sends per (link, message type), and how many ticks reached the sending code."""
    sent: collections.Counter = collections.Counter()
    worked = [0]
    for link in endpoint.links:
        def send(msg, name=link.name):
            sent[(name, msg.get_type())] += 1
        link.send = send
    send_due = endpoint._send_due

    def counted(wall):
        worked[0] += 1
        send_due(wall)
    endpoint._send_due = counted
    return sent, worked


def speak_to(endpoint: Endpoint, link_index: int = 0) -> None:
    """A station's heartbeat on one of the endpoint's links, as a peer would send it, then the endpoint's poll."""
    link = endpoint.links[link_index]
    station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packet = station.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(station)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(packet, link.sock.getsockname())
    deadline = time.time() + 2.0
    while link.heard_at is None and time.time() < deadline:
        endpoint.poll(time.time())
        time.sleep(0.01)
    assert link.heard_at is not None, "the endpoint never heard the heartbeat"


def test_streams_keep_their_rates_while_idle_ticks_do_nothing():
    endpoint = make_endpoint()
    try:
        speak_to(endpoint)
        sent, worked = record_sends(endpoint)
        start = time.time()
        ticks = 300  # 3 s of 10 ms ticks
        for k in range(ticks):
            endpoint.tick(start + k * TICK)
        station = endpoint.links[0].name
        seconds = ticks * TICK
        for msg_type, rate in (("GLOBAL_POSITION_INT", 5.0), ("ATTITUDE", 5.0), ("SYS_STATUS", 1.0), ("VFR_HUD", 2.0)):
            assert abs(sent[(station, msg_type)] - rate * seconds) <= 1.5, (msg_type, sent[(station, msg_type)])
        assert sent[(station, "HEARTBEAT")] >= 3  # one simulated second at 1x
        assert not any(sent[(name, "GLOBAL_POSITION_INT")] for name, _ in sent if name != station)  # nobody spoke there
        assert worked[0] < ticks / 2, f"{worked[0]} of {ticks} ticks did the sending work"
    finally:
        endpoint.close()


def test_a_peer_that_speaks_and_an_event_are_served_at_the_next_tick():
    endpoint = make_endpoint()
    try:
        speak_to(endpoint)
        sent, _ = record_sends(endpoint)
        wall = time.time()
        endpoint.tick(wall)  # everything due at once
        before = sent.copy()
        endpoint.tick(wall + TICK)  # nothing due
        assert sent == before
        endpoint.vehicle.events.messages.append((mavlink.MAV_SEVERITY_INFO, "UAV 1 something happened"))
        endpoint.tick(wall + 2 * TICK)
        assert sent[(endpoint.links[0].name, "STATUSTEXT")] == before[(endpoint.links[0].name, "STATUSTEXT")] + 1
        api = endpoint.links[1].name
        assert sent[(api, "GLOBAL_POSITION_INT")] == 0
        speak_to(endpoint, 1)  # a MAVSDK on the API link: its streams start at the next tick, not at the next heartbeat
        endpoint.tick(time.time())
        assert sent[(api, "GLOBAL_POSITION_INT")] == 1
    finally:
        endpoint.close()
