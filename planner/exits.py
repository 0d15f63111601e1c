"""Exit statuses shared by the three commands (`planner`, `gcs`, `sim-vehicles`), and the one
place that turns an error into its message and status.

  0  done (for `gcs fly`: every UAV reached its target without a loss of separation)
  1  flown, but a UAV did not reach its target (crashed, lost, unfinished) or lost separation
  2  bad input: a scenario, wind or case file, an argument, an output path, or vehicles that fly
     another scenario; the message names what is wrong
  3  no feasible path (the message names the UAV and why)
  4  database problem (cannot connect, another schema version, no such database)
  5  no vehicles answered (no heartbeat, or no state on the zenoh bus, within the wait)
  6  the flight could not go on: a vehicle refused or did not answer an upload, arming or a mode change
  130 interrupted (Ctrl-C)

Every error is one line on stderr, ``error: ...``, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from planner.astar import NoPathError
from planner.database import StoreError
from planner.scenario import ScenarioError

OK = 0
MISSION_FAILED = 1
BAD_INPUT = 2
NO_PATH = 3
DATABASE = 4
NO_VEHICLES = 5
LINK = 6
INTERRUPTED = 130


class CliError(Exception):
    """A user-facing error: printed without a traceback, with its exit status."""

    status = BAD_INPUT

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        if status is not None:
            self.status = status


def status_of(exc: BaseException) -> int | None:
    """The exit status of an error a command reports as a message, or None for a bug (left to raise)."""
    if isinstance(exc, CliError):
        return exc.status
    if isinstance(exc, ScenarioError):
        return BAD_INPUT
    if isinstance(exc, NoPathError):
        return NO_PATH
    if isinstance(exc, StoreError):
        return DATABASE
    if isinstance(exc, KeyboardInterrupt):
        return INTERRUPTED
    return None


def run(command: Callable[[], int]) -> int:
    """Run a command's body: its status, or the status and one-line message of the error it raised."""
    try:
        return command()
    except (CliError, ScenarioError, NoPathError, StoreError) as exc:
        prefix = "database " if isinstance(exc, StoreError) else ""
        print(f"error: {prefix}{exc}", file=sys.stderr)
        return status_of(exc)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return INTERRUPTED


def dispatch(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse the arguments and run the chosen subcommand (``func``) under `run`."""
    args = parser.parse_args(argv)
    return run(lambda: args.func(args))


# argument types of the three commands: a bad value is an argparse error (exit 2, one line)
def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def port_number(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number, 1 to 65535, got {value}")
    return value


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value
