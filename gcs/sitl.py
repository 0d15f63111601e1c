"""Spawning a local SITL fleet (`sim-vehicles`) on free loopback ports for the ground station."""

from __future__ import annotations

import fcntl
import os
import random
import shutil
import socket
import tempfile
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from utm_protocol.ports import Ports


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


REGISTRY = Path(tempfile.gettempdir()) / "utm-groundstation-fleets"  # one locked file per live fleet layout on this host
_HELD: list = []  # reservations this process keeps until it exits


def _live_layouts() -> dict[Path, set[int]]:
    """The ports of every fleet layout reserved by a process still alive (its file's lock is held)."""
    layouts = {}
    for path in REGISTRY.glob("*.ports"):
        try:
            with open(path) as f:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    layouts[path] = {int(p) for p in f.read().split()}  # held: a live fleet
                    continue
                path.unlink(missing_ok=True)  # nobody holds it: its fleet is gone
        except (OSError, ValueError):
            continue
    return layouts


def free_layout(count: int, keep=_HELD.append, networks: int = 1) -> int:
    """A base port whose whole vehicle layout (``Ports.from_base``) is free: no port of it bound by anyone, and
    none among the ports of another live fleet's layout (a port a fleet only sends to is not bound, so
    binding alone cannot tell). The reservation is a locked file in ``REGISTRY``, held by this process
    (`keep` receives it; by default until the process exits)."""
    REGISTRY.mkdir(exist_ok=True)
    rng = random.Random()
    for _ in range(500):
        base = rng.randrange(20000, 45000, 10)
        ports = Ports.from_base(base, count).all_ports(count, networks)
        if any(ports & taken for taken in _live_layouts().values()) or not all(_udp_free(p) for p in ports):
            continue
        mine = REGISTRY / f"{base}-{os.getpid()}-{rng.randrange(10**9)}.ports"
        handle = open(mine, "w")
        fcntl.flock(handle, fcntl.LOCK_EX)
        handle.write(" ".join(map(str, sorted(ports))))
        handle.flush()
        if any(ports & taken for path, taken in _live_layouts().items() if path != mine):  # reserved meanwhile by another
            handle.close()
            mine.unlink(missing_ok=True)
            continue
        keep(handle)
        return base
    raise RuntimeError("no free range of UDP ports on 127.0.0.1")


def _die_with_parent() -> None:
    """Linux: the child gets SIGTERM if the ground station dies without stopping it."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@dataclass
class SpawnedFleet:
    """`sim-vehicles` for a scenario: one process, or one per UAV (`separate`) so a vehicle can be killed."""

    scenario: Path
    speedup: float
    count: int = 3
    uav_ids: list[int] = field(default_factory=list)
    separate: bool = False
    extra: list[str] = field(default_factory=list)
    avoider: str = "drl"
    signing_key: Path | None = None  # the fleet key the vehicles sign with (None: unsigned)
    zenoh_tls: Path | None = None  # credentials directory: zenoh over TLS as member "fleet" (None: plain TCP)
    processes: dict[int, subprocess.Popen] = field(default_factory=dict)  # UAV id (0: the whole fleet) -> process
    base: int = 0
    zenoh: str = ""
    networks: int = 1  # MAVLink networks of 250 UAV ids the fleet spans (``utm_protocol.ports``)
    log_dir: Path | None = None  # where each process writes its output (None: a temporary directory, removed at stop)
    logs: dict[int, Path] = field(default_factory=dict)  # UAV id (0: the whole fleet) -> its output
    temporary_logs: bool = False  # log_dir was made for this fleet (and goes with it)

    @property
    def ports(self) -> Ports:
        return Ports.from_base(self.base, self.count)

    @property
    def gcs_port(self) -> int:
        return self.ports.gcs_remote

    def _spawn(self, *args: str, listen: str, uav_id: int = 0) -> subprocess.Popen:
        """One `sim-vehicles fly`, its output (and its workers') to a file: a pipe nobody reads during the
        flight would stop the fleet once its buffer filled."""
        if self.log_dir is None:
            self.log_dir, self.temporary_logs = Path(tempfile.mkdtemp(prefix="sim-vehicles-")), True
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.logs[uav_id] = self.log_dir / ("sim-vehicles.log" if uav_id == 0 else f"sim-vehicles-uav{uav_id}.log")
        command = [sys.executable, "-m", "sim_vehicles", "fly", str(self.scenario), "--speedup", str(self.speedup),
                   "--base-port", str(self.base), "--zenoh-listen", listen, "--avoider", self.avoider, "--quiet",
                   *(["--signing-key", str(self.signing_key)] if self.signing_key else ["--no-signing"]),
                   *(["--zenoh-tls", str(self.zenoh_tls)] if self.zenoh_tls else ["--no-zenoh-tls"]),
                   "--insecure", *self.extra, *args]  # the station chose the keys and said what is open
        with open(log, "w") as out:
            return subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, preexec_fn=_die_with_parent,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def output(self, uav_id: int = 0, tail: int = 800) -> str:
        """The last `tail` characters a spawned process (and its workers) wrote."""
        try:
            return self.logs[uav_id].read_text(errors="replace")[-tail:].strip()
        except (KeyError, OSError):
            return ""

    def start(self) -> "SpawnedFleet":
        self.base = free_layout(self.count, networks=self.networks)
        scheme = "tls" if self.zenoh_tls else "tcp"
        self.zenoh = f"{scheme}/127.0.0.1:{free_tcp_port()}"
        if not self.separate:
            self.processes[0] = self._spawn(listen=self.zenoh)
        else:
            epoch = f"{time.time() + 0.5:.6f}"
            for n, uav_id in enumerate(self.uav_ids):
                listen = self.zenoh if n == 0 else f"{scheme}/127.0.0.1:{free_tcp_port()}"
                join = [] if n == 0 else ["--zenoh-connect", self.zenoh, "--no-obstacles"]
                self.processes[uav_id] = self._spawn("--only", str(uav_id), "--epoch", epoch, *join, listen=listen, uav_id=uav_id)
        time.sleep(0.2)
        for uav_id, process in self.processes.items():
            if process.poll() is not None:
                said = self.output(uav_id)
                self.stop()
                raise RuntimeError(f"sim-vehicles exited at once: {said}")
        return self

    def failures(self) -> list[str]:
        """The last words (stderr tail) of every spawned process that has exited with an error."""
        out = []
        for uav_id, process in self.processes.items():
            if process.poll() is not None and process.returncode > 0:
                who = "sim-vehicles" if uav_id == 0 else f"sim-vehicles for UAV {uav_id}"
                out.append(f"{who} exited with status {process.returncode}: {self.output(uav_id)} (all of it: {self.logs[uav_id]})")
        return out

    def kill(self, uav_id: int) -> None:
        """SIGKILL the process of one UAV (separate mode): a vehicle dying without a word."""
        self.processes[uav_id].kill()
        self.processes[uav_id].wait()

    def stop(self) -> None:
        for process in self.processes.values():
            if process.poll() is None:
                process.terminate()
        for process in self.processes.values():
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self.temporary_logs and self.log_dir is not None:
            shutil.rmtree(self.log_dir, ignore_errors=True)
