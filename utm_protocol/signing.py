"""MAVLink 2 message signing with a fleet key (mavlink.io "Message signing"), as PX4 and MAVProxy do it.

The key file holds a passphrase; the 32-byte secret is its SHA-256, which is how MAVProxy's
`signing` module turns a passphrase into a key, so `signing key PASSPHRASE` at MAVProxy's prompt
signs with the fleet's key. With a key, a vehicle accepts commands, missions and parameter writes
only when they are signed with it; what only reads (``read_only``) stays open, so that MAVSDK,
which cannot sign, can still attach and watch. Every message a keyed side sends is signed.

A signature is verified before any timestamp state changes (``verify``): pymavlink's own check
records a stream's timestamp first, so one frame with a garbage signature and a timestamp of
2^48 - 1 made every later genuine frame of that stream a "replay". The newest timestamp of each
stream (link id, system, component) is kept once for a whole side (``ReplayGuard``): a vehicle's
links and a station's senders share it, so a frame captured on one link is a replay on every
other, as the signing spec intends. Outgoing timestamps follow the wall clock (10 us since
2015), never behind the last one sent.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import struct
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MAVLINK_EPOCH = 1420070400  # 2015-01-01 00:00:00 UTC: signing timestamps count 10 us from it
# messages anyone may send a keyed vehicle, signed or not: they change nothing it flies
READ_ONLY_MESSAGES = frozenset({
    "HEARTBEAT", "REQUEST_DATA_STREAM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "FILE_TRANSFER_PROTOCOL", "SYSTEM_TIME", "TIMESYNC",
})
READ_ONLY_COMMANDS = frozenset({512, 511, 510, 520})  # REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES
NEW_STREAM_WINDOW = 60 * 100_000  # a stream never heard before may start at most a minute in the past (mavlink.io)
_TIMESTAMP = struct.Struct("<IH")


def default_key_path() -> Path:
    import platformdirs

    return Path(platformdirs.user_config_dir("utm-groundstation")) / "fleet.key"


def secret_of(passphrase: str) -> bytes:
    """The 32-byte signing secret of a passphrase (MAVProxy's rule)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def private_directory(path: Path) -> None:
    """`path` (and its missing parents) made, and `path` itself mode 0700: keys live there."""
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, 0o700)


def write_private(path: Path, data: bytes) -> None:
    """Write `data` to `path` readable by its owner alone (0600), also when the file was there with another mode."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(data)


def new_key(path: Path, force: bool = False) -> str:
    """Write a new random passphrase to `path` (mode 0600, its directory 0700) and return it; an existing file is
    kept unless `force`."""
    if path.exists() and not force:
        raise FileExistsError(f"{path}: a fleet key exists already (use --force to replace it)")
    private_directory(path.parent)
    passphrase = secrets.token_hex(16)
    write_private(path, (passphrase + "\n").encode())
    return passphrase


def exposed(path: Path) -> str | None:
    """Why a secret's file cannot be trusted to be secret (group or others may read or write it), or None."""
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        return f"{path}: readable by others (mode {mode:04o}); `chmod 600 {path}` keeps the key yours"
    return None


def read_key(path: str | Path) -> bytes:
    """The signing secret of a key file; ValueError naming the file when it cannot serve as one (a file
    others may read included)."""
    path = Path(path)
    try:
        if (why := exposed(path)) is not None:
            raise ValueError(why)
        passphrase = path.read_text().strip()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such key file (`gcs keys init` makes one)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the key ({exc.__class__.__name__})") from None
    if not passphrase or not passphrase.isascii() or len(passphrase) > 200:
        raise ValueError(f"{path}: not a fleet key (one line of ASCII, the passphrase)")
    return secret_of(passphrase)


def timestamp_now() -> int:
    return int((time.time() - MAVLINK_EPOCH) * 100_000)


class ReplayGuard:
    """The newest signing timestamp of every stream (link id, system, component) one side has
    verified, shared by all of that side's parsers (threads included)."""

    def __init__(self) -> None:
        self._newest: dict[tuple[int, int, int], int] = {}
        self._lock = threading.Lock()
        self.replays = 0  # frames with a good signature and a timestamp not newer than their stream's

    def admit(self, stream: tuple[int, int, int], timestamp: int) -> bool:
        """Whether a verified frame of `stream` stamped `timestamp` is fresh; if so, it becomes the stream's newest."""
        with self._lock:
            last = self._newest.get(stream)
            fresh = timestamp > last if last is not None else timestamp + NEW_STREAM_WINDOW >= timestamp_now()
            if fresh:
                self._newest[stream] = timestamp
            else:
                self.replays += 1
            return fresh


class _WallClockSigning(mavlink.MAVLinkSigning):
    """pymavlink's signing state, whose outgoing timestamp never falls behind the wall clock (pymavlink
    counts up from where it was set, so a side that sent little stamped its frames in the past)."""

    @property
    def timestamp(self) -> int:
        return max(self._timestamp, timestamp_now())

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._timestamp = value


def verify(mav: Any, guard: ReplayGuard, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """MAVLink 2 signature check (mavlink.io "Message signing"), the signature first: only a frame
    signed with the key can move its stream's timestamp. Then the timestamp must be newer than the
    stream's newest (or, for a new stream, at most a minute old)."""
    signature = hashlib.sha256(mav.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(signature, bytes(msgbuf[-6:])):
        return False
    low, high = _TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
    timestamp = low + (high << 32)
    if not guard.admit((msgbuf[-13], src_system, src_component), timestamp):
        return False
    mav.signing.timestamp = max(mav.signing.timestamp, timestamp)
    return True


def sign(mav: Any, secret: bytes, link_id: int = 0, guard: ReplayGuard | None = None) -> ReplayGuard:
    """Make a pymavlink MAVLink object sign what it sends and check what it parses with ``verify``
    against `guard` (the side's shared one; a new one if None), which it returns. Unsigned and
    wrongly signed messages still parse (with ``_signed`` false) so that the receiver can apply
    its policy (``read_only``) and count them."""
    guard = guard if guard is not None else ReplayGuard()
    mav.signing = _WallClockSigning()
    mav.signing.secret_key = secret
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    mav.signing.timestamp = timestamp_now()
    mav.check_signature = lambda msgbuf, src_system, src_component: verify(mav, guard, msgbuf, src_system, src_component)
    return guard


def read_only(msg: Any) -> bool:
    """Whether a keyed vehicle takes `msg` unsigned: it only reads state (or asks for telemetry)."""
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        return msg.command in READ_ONLY_COMMANDS
    return kind in READ_ONLY_MESSAGES
