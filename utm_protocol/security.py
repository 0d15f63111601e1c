"""The secure default both command lines share: the user's keys when `gcs keys init` has made them;
without them, open on loopback only (beyond it, signing and TLS are required) and said in one line."""

from __future__ import annotations

from pathlib import Path

from utm_protocol import credentials
from utm_protocol.signing import default_key_path


def user_signing_key() -> Path | None:
    """The fleet key `gcs keys init` wrote for this user, if it is there."""
    path = default_key_path()
    return path if path.is_file() else None


def user_credentials() -> Path | None:
    """The zenoh credentials directory `gcs keys init` wrote for this user, if it is there."""
    directory = credentials.default_directory()
    return directory if (directory / "members.toml").is_file() else None


def chosen_key(given: str | None, refused: bool) -> Path | None:
    """The fleet key a command line signs with: the one it names, else the user's; none when it refuses signing."""
    if refused:
        return None
    return Path(given) if given else user_signing_key()


def chosen_credentials(given: str | None, refused: bool) -> Path | None:
    """The zenoh credentials directory a command line uses: the one it names, else the user's; none when it refuses TLS."""
    if refused:
        return None
    return Path(given) if given else user_credentials()


def open_line(tool: str, signed: bool, tls: bool) -> str | None:
    """The one line a side that runs open prints (None when it is secured both ways)."""
    missing = [what for what, on in (("MAVLink unsigned", not signed), ("zenoh without TLS", not tls)) if on]
    if not missing:
        return None
    return (f"warning: {tool} runs open on loopback ({' and '.join(missing)}): any program on this host can command or "
            "mislead it; `gcs keys init` makes keys that both sides then use (--insecure silences this line)")
