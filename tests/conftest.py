"""Shared fixtures: paths to the shipped scenarios and a helper that writes scenario files."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def paper_scenario_path() -> Path:
    return SCENARIOS / "paper.toml"


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario TOML (dedented) into tmp_path and return its path."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return write


MINIMAL = """
[world]
bounds = [0.0, 100.0, 0.0, 100.0]

[wind]
rows = 2
cols = 2
speeds = [[1.0, 2.0], [3.0, 4.0]]

[[uav]]
id = 1
start = [5.0, 5.0]
goal = [95.0, 95.0]
"""


POSTGRES_BASE = "postgresql://postgres@127.0.0.1:5432/test"


@pytest.fixture
def postgres_url():
    """A PostgreSQL URL whose search_path is a fresh schema, dropped afterwards."""
    import uuid

    import psycopg

    schema = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(POSTGRES_BASE, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    yield f"{POSTGRES_BASE}?options=-csearch_path%3D{schema}"
    with psycopg.connect(POSTGRES_BASE, autocommit=True) as conn:
        conn.execute(f"DROP SCHEMA {schema} CASCADE")


@pytest.fixture(params=["sqlite", "postgresql"])
def store_url(request, tmp_path):
    """Each store test runs against both backends."""
    if request.param == "sqlite":
        return str(tmp_path / "history.sqlite")
    return request.getfixturevalue("postgres_url")


def free_port() -> int:
    from gcs.sitl import free_tcp_port

    return free_tcp_port()


def free_base_port(count: int = 3) -> int:
    """A base port P whose whole SITL layout (see sim_vehicles.link.Ports.from_base) is free."""
    from gcs.sitl import free_layout

    return free_layout(count)


def stop_process(process, timeout: float = 10.0) -> None:
    """SIGTERM a process a test started, SIGKILL it if it has not exited within `timeout` s."""
    import subprocess

    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


class Sitl:
    """A `sim-vehicles` process on free ports; `gcs_port` and `api_port(i)` are where it sends."""

    def __init__(self, scenario: Path, *extra: str, speedup: float = 20.0) -> None:
        import subprocess
        import sys

        self.base = free_base_port()
        self.zenoh = f"tcp/127.0.0.1:{free_port()}"
        self.gcs_port = self.base + 10
        args = [sys.executable, "-m", "sim_vehicles", str(scenario), "--speedup", str(speedup), "--base-port", str(self.base),
                "--zenoh-listen", self.zenoh, "--quiet", *extra]
        self.process = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def api_port(self, instance: int) -> int:
        return self.base + instance

    def stop(self) -> tuple[str, str]:
        stop_process(self.process)
        out, err = self.process.communicate()
        return out, err


@pytest.fixture
def sitl():
    """Factory: sitl(scenario_path, *args) starts a fleet; every fleet started is stopped afterwards."""
    started: list[Sitl] = []

    def start(scenario: Path, *extra: str, speedup: float = 20.0) -> Sitl:
        fleet = Sitl(scenario, *extra, speedup=speedup)
        started.append(fleet)
        return fleet

    yield start
    for fleet in started:
        fleet.stop()
