"""A fleet split over processes (`sim-vehicles fly --workers N`), as vehicles on different hosts would be.

The first worker is the process that was started: it keeps the first block of UAVs and the dynamic
obstacles, listens where it was told to and prints the status. Each other worker is a
`sim-vehicles fly` child for its own block (``--only``), on the same port layout (a vehicle's ports
follow its place in the scenario, whichever process runs it), the same simulated clock (one
``--epoch``), its own zenoh session listening on a free port of the first worker's host and joining
the first worker and whatever the first worker joins. The workers share nothing but zenoh: a
vehicle sees the vehicles of other workers exactly as its own, through the bus.

By default a scenario gets one worker per core, but never more than one per ``VEHICLES_PER_WORKER``
UAVs: a worker costs a process and a zenoh session, which a handful of vehicles do not repay.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

VEHICLES_PER_WORKER = 25
START_MARGIN_S = 3.0  # wall seconds from the shared epoch's choice to simulated t = 0: the children import and bind


def default_workers(vehicles: int) -> int:
    return max(1, min(os.cpu_count() or 1, vehicles // VEHICLES_PER_WORKER))


def blocks(ids: Sequence[int], workers: int) -> list[list[int]]:
    """`ids` in `workers` contiguous blocks of nearly equal size (none empty)."""
    workers = max(1, min(workers, len(ids)))
    size = math.ceil(len(ids) / workers)
    return [list(ids[k:k + size]) for k in range(0, len(ids), size)]


def free_endpoint(like: str) -> str:
    """A zenoh endpoint on the host of `like` (scheme/host:port) at a free TCP port."""
    scheme, _, address = like.partition("/")
    host = address.rpartition(":")[0]
    with socket.socket(socket.AF_INET6 if host.startswith("[") else socket.AF_INET) as s:
        s.bind((host.strip("[]"), 0))
        return f"{scheme}/{host}:{s.getsockname()[1]}"


def _die_with_parent() -> None:
    """Linux: a worker gets SIGTERM if the first worker dies without stopping it."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start(common: list[str], others: list[list[int]], epoch: float, first_listen: str, connect: Sequence[str]) -> list[subprocess.Popen]:
    """The workers after the first, each for one block of UAV ids."""
    children = []
    for ids in others:
        command = [sys.executable, "-m", "sim_vehicles", "fly", *common, "--workers", "1", "--only", *map(str, ids),
                   "--no-obstacles", "--epoch", f"{epoch:.6f}", "--quiet", "--zenoh-listen", free_endpoint(first_listen),
                   "--zenoh-connect", first_listen, *[arg for e in connect for arg in ("--zenoh-connect", e)]]
        children.append(subprocess.Popen(command, preexec_fn=_die_with_parent))
    return children


def stop(children: list[subprocess.Popen], timeout: float = 10.0) -> None:
    for child in children:
        if child.poll() is None:
            child.terminate()
    deadline = time.time() + timeout
    for child in children:
        try:
            child.wait(timeout=max(deadline - time.time(), 0.1))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
