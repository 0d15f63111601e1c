"""Frames an attacker without the fleet key can send: forged signatures, captured frames, relays."""

from __future__ import annotations

import os
import random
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


EXTREME = [0.0, -1.0, 1e38, -1e38, float("nan"), float("inf"), -float("inf"), 65535.0, 0.5]
FUZZED_COMMANDS = [mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_MISSION_START,
                   mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                   mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_DO_REPOSITION]


def _fuzzed_message(rng: random.Random, encoder: mavlink.MAVLink):
    c = rng.choice([*FUZZED_COMMANDS, rng.randrange(65536)])
    p = [rng.choice(EXTREME) for _ in range(7)]
    kind = rng.randrange(6)
    if kind == 0:
        return encoder.command_long_encode(rng.choice([0, 1]), 1, c, 0, *p)
    if kind == 1:
        return encoder.command_int_encode(1, 1, 0, c, 0, 0, *p[:4], rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31), p[6])
    if kind == 2:
        return encoder.mission_item_encode(1, 1, rng.randrange(3), rng.randrange(20), rng.randrange(300), 0, 1, *p, rng.randrange(3))
    if kind == 3:
        return encoder.mission_count_encode(1, 1, rng.choice([0, 1, 3, 65535]), rng.randrange(3))
    if kind == 4:
        return encoder.param_set_encode(1, 1, rng.choice([b"UTM_SENS_RANGE", b"UTM_AVOIDER", b"NAV_ACC_RAD", b"NOPE"]), rng.choice(EXTREME),
                                        rng.choice([mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32]))
    return encoder.request_data_stream_encode(1, 1, rng.randrange(256), rng.randrange(65536), 1)


def fuzzed_frames(rng: random.Random, count: int, source: int = 200) -> list[bytes]:
    """`count` datagrams: three fifths valid frames (from system `source`) of every message a vehicle handles, with
    random, extreme and non-finite fields, some cut short or with a flipped byte; two fifths random bytes."""
    encoder = mavlink.MAVLink(None, srcSystem=source, srcComponent=1)
    frames = []
    for _ in range(count * 3 // 5):
        frame = bytearray(_fuzzed_message(rng, encoder).pack(encoder))
        mangle = rng.randrange(4)
        if mangle == 1:
            frame = frame[:rng.randrange(1, len(frame))]
        elif mangle == 2:
            frame[rng.randrange(len(frame))] ^= 0xFF
        frames.append(bytes(frame))
    return frames + [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(count * 2 // 5)]
