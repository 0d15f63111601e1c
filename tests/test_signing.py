"""``utm_protocol.signing``: the signature is checked before any timestamp state changes, one replay
state serves a whole side, and outgoing timestamps follow the wall clock."""

from __future__ import annotations

import os
import secrets

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from utm_protocol import signing  # noqa: E402

KEY = signing.secret_of("fleet passphrase")
MAX_TIMESTAMP = 2**48 - 1


def signed_frames(secret: bytes, count: int, system: int = 255, component: int = 190, link_id: int = 0,
                  timestamp: int | None = None) -> list[bytes]:
    sender = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    signing.sign(sender, secret, link_id)
    if timestamp is not None:  # a sender whose clock says so (pymavlink's plain signing state)
        sender.signing = mavlink.MAVLinkSigning()
        sender.signing.secret_key, sender.signing.link_id, sender.signing.sign_outgoing = secret, link_id, True
        sender.signing.timestamp = timestamp
    return [sender.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(sender) for _ in range(count)]


def pymavlink_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.signing.secret_key, parser.signing.timestamp = KEY, signing.timestamp_now()
    parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    return parser


def our_parser(guard: signing.ReplayGuard | None = None) -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    signing.sign(parser, KEY, guard=guard)
    return parser


def verdicts(parser: mavlink.MAVLink, frames: list[bytes]) -> list[bool]:
    return [parser.parse_char(frame)._signed for frame in frames]


def test_it_agrees_with_pymavlink_on_valid_traffic_and_replays():
    streams = [signed_frames(KEY, 5, system=s, link_id=k) for s, k in ((255, 0), (1, 0), (1, 1), (2, 3))]
    traffic = [frame for batch in zip(*streams) for frame in batch]
    traffic += [streams[0][1], streams[2][4], streams[3][0]]  # replays of each kind of stream
    traffic += signed_frames(secrets.token_bytes(32), 2)  # another key
    ours, theirs = verdicts(our_parser(), traffic), verdicts(pymavlink_parser(), traffic)
    assert ours == theirs
    assert ours.count(True) == 20 and ours[-5:] == [False] * 5


def test_a_garbage_signature_far_in_the_future_does_not_poison_the_stream():
    poison = signed_frames(secrets.token_bytes(32), 6, timestamp=MAX_TIMESTAMP - 10)  # no key: the station's stream, 2^48 - 1
    genuine = signed_frames(KEY, 3)
    plain = pymavlink_parser()
    verdicts(plain, poison)
    assert verdicts(plain, genuine) == [False] * 3  # pymavlink recorded the forged timestamp first: every genuine frame a "replay"
    guarded = our_parser()
    assert verdicts(guarded, poison) == [False] * 6
    assert verdicts(guarded, genuine) == [True] * 3


def test_one_guard_makes_a_frame_heard_on_one_link_a_replay_on_every_other():
    guard = signing.ReplayGuard()
    first_link, second_link = our_parser(guard), our_parser(guard)
    frames = signed_frames(KEY, 2)
    assert verdicts(first_link, frames[:1]) == [True]
    assert verdicts(second_link, frames[:1]) == [False]  # captured on the first link, replayed on the second
    assert verdicts(second_link, frames[1:]) == [True]  # the sender's next frame is fresh on either
    assert guard.replays == 1


def test_a_new_stream_older_than_a_minute_is_a_replay():
    stale = signed_frames(KEY, 1, timestamp=signing.timestamp_now() - 2 * signing.NEW_STREAM_WINDOW)
    assert verdicts(our_parser(), stale) == [False]


def test_outgoing_timestamps_follow_the_wall_clock_and_never_go_back():
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signing.sign(sender, KEY)
    sender.signing.timestamp = 5  # as if it had been set long ago: pymavlink would count on from there
    stamps = []
    for frame in [sender.heartbeat_encode(0, 0, 0, 0, 0).pack(sender) for _ in range(50)]:
        low, high = signing._TIMESTAMP.unpack(frame[-12:-6])
        stamps.append(low + (high << 32))
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[0] - signing.timestamp_now()) < 100_000  # within a second of now
