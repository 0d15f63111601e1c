"""Processes a test starts: free loopback ports, a `sim-vehicles` fleet, and stopping them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from gcs.sitl import free_layout, free_tcp_port
from tests.helpers.paths import ROOT
from utm_protocol.ports import Ports


def free_port() -> int:
    return free_tcp_port()


def free_base_port(count: int = 3) -> int:
    """A base port P whose whole SITL layout (``utm_protocol.ports.Ports.from_base``) is free."""
    return free_layout(count)


def stop_process(process: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGTERM a process a test started, SIGKILL it if it has not exited within `timeout` s."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


class Sitl:
    """A `sim-vehicles` process on free ports; `gcs_port` and `api_port(i)` are where it sends."""

    def __init__(self, scenario: Path, *extra: str, speedup: float = 20.0, zenoh_tls: Path | None = None) -> None:
        self.base = free_base_port()
        self.ports = Ports.from_base(self.base, 3)
        self.zenoh = f"{'tls' if zenoh_tls else 'tcp'}/127.0.0.1:{free_port()}"
        self.gcs_port = self.ports.gcs_remote
        args = [sys.executable, "-m", "sim_vehicles", str(scenario), "--speedup", str(speedup), "--base-port", str(self.base),
                "--zenoh-listen", self.zenoh, "--quiet", *(["--zenoh-tls", str(zenoh_tls)] if zenoh_tls else []), *extra]
        self.process = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def api_port(self, instance: int) -> int:
        return self.ports.api_port(instance)

    def stop(self) -> tuple[str, str]:
        stop_process(self.process)
        out, err = self.process.communicate()
        return out, err


def resident_mb(pid: int) -> float:
    """A process's resident memory (Linux /proc), in MB."""
    with open(f"/proc/{pid}/status") as status:
        kb = next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))
    return kb / 1024.0
