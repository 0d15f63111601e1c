"""Frames an attacker without the fleet key can send: forged signatures, captured frames, relays."""

from __future__ import annotations

import os
import secrets
import socket

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

MAX_TIMESTAMP = 2**48 - 1


def poison_frame(system: int, component: int, link_id: int = 0) -> bytes:
    """A heartbeat claiming the stream (link id, system, component), stamped 2^48 - 1, its signature garbage."""
    forger = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    forger.signing.secret_key, forger.signing.link_id, forger.signing.sign_outgoing = secrets.token_bytes(32), link_id, True
    forger.signing.timestamp = MAX_TIMESTAMP - 1
    kind = mavlink.MAV_TYPE_GCS if system > 250 else mavlink.MAV_TYPE_QUADROTOR
    return forger.heartbeat_encode(kind, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE).pack(forger)


def send_datagrams(frames: list[bytes], port: int, host: str = "127.0.0.1") -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for frame in frames:
            s.sendto(frame, (host, port))


def poison_vehicles(gcs_local_ports: list[int], count: int = 6) -> None:
    """What made `gcs fly` exit 6: the station's stream (link 0, 255/190) poisoned at every vehicle's station link."""
    for port in gcs_local_ports:
        send_datagrams([poison_frame(255, 190) for _ in range(count)], port)


def poison_station(station_port: int, system_ids: list[int], count: int = 2) -> None:
    """Every vehicle's stream (link 0 and 1, system, 1) poisoned at the station."""
    send_datagrams([poison_frame(s, 1, k) for s in system_ids for k in (0, 1) for _ in range(count)], station_port)
