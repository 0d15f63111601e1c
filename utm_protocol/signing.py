"""MAVLink 2 message signing with a fleet key (mavlink.io "Message signing"), as PX4 and MAVProxy do it.

The key file holds a passphrase; the 32-byte secret is its SHA-256, which is how MAVProxy's
`signing` module turns a passphrase into a key, so `signing key PASSPHRASE` at MAVProxy's prompt
signs with the fleet's key. With a key, a vehicle accepts commands, missions and parameter writes
only when they are signed with it; what only reads (``read_only``) stays open, so that MAVSDK,
which cannot sign, can still attach and watch. Every message a keyed side sends is signed.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import time
from pathlib import Path
from typing import Any

MAVLINK_EPOCH = 1420070400  # 2015-01-01 00:00:00 UTC: signing timestamps count 10 us from it
# messages anyone may send a keyed vehicle, signed or not: they change nothing it flies
READ_ONLY_MESSAGES = frozenset({
    "HEARTBEAT", "REQUEST_DATA_STREAM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "FILE_TRANSFER_PROTOCOL", "SYSTEM_TIME", "TIMESYNC",
})
READ_ONLY_COMMANDS = frozenset({512, 511, 510, 520})  # REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES


def default_key_path() -> Path:
    import platformdirs

    return Path(platformdirs.user_config_dir("utm-groundstation")) / "fleet.key"


def secret_of(passphrase: str) -> bytes:
    """The 32-byte signing secret of a passphrase (MAVProxy's rule)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def new_key(path: Path, force: bool = False) -> str:
    """Write a new random passphrase to `path` (mode 0600) and return it; an existing file is kept unless `force`."""
    if path.exists() and not force:
        raise FileExistsError(f"{path}: a fleet key exists already (use --force to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    passphrase = secrets.token_hex(16)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(passphrase + "\n")
    return passphrase


def read_key(path: str | Path) -> bytes:
    """The signing secret of a key file; ValueError naming the file when it cannot serve as one."""
    path = Path(path)
    try:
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


def sign(mav: Any, secret: bytes, link_id: int = 0) -> None:
    """Make a pymavlink MAVLink object sign what it sends and check what it parses. Unsigned and
    wrongly signed messages still parse (with ``_signed`` false) so that the receiver can apply
    its policy (``read_only``) and count them."""
    mav.signing.secret_key = secret
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    mav.signing.timestamp = timestamp_now()


def read_only(msg: Any) -> bool:
    """Whether a keyed vehicle takes `msg` unsigned: it only reads state (or asks for telemetry)."""
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        return msg.command in READ_ONLY_COMMANDS
    return kind in READ_ONLY_MESSAGES
