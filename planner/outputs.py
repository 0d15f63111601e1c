"""Output paths checked before any work starts, so that a bad one costs nothing but a message."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from planner.database import Store
from planner.exits import BAD_INPUT, CliError


def writable_directory(path: str | Path, option: str = "--out") -> Path:
    """Make `path` (and its parents) if needed and prove a file can be written there."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot write there ({exc.strerror or exc.__class__.__name__})", BAD_INPUT) from None
    return out


def plot_file(path: str | Path, option: str = "--plot") -> Path:
    """A picture path with a format matplotlib can write, in a directory that can be written."""
    from matplotlib.figure import Figure

    out = Path(path)
    formats = Figure().canvas.get_supported_filetypes()
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in formats:
        known = ", ".join(f".{f}" for f in sorted(formats))
        raise CliError(f"{option} {path}: unsupported picture format {out.suffix or '(none)'!r}; use one of {known}", BAD_INPUT)
    writable_directory(out.parent if str(out.parent) else ".", option=f"{option} {path}: its directory")
    return out


def say_created(store: Store, say=lambda text: print(text, file=sys.stderr)) -> None:
    """Commands that write may make a new database; they say so."""
    if store.created:
        say(f"created a new planner database at {store.url}")
