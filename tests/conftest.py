"""Fixtures only; the helpers they use live in tests/helpers/."""

from __future__ import annotations

import os
import tempfile
import textwrap
import uuid
from pathlib import Path

import pytest

from tests.helpers.paths import POSTGRES_BASE, SCENARIOS
from tests.helpers.processes import Sitl


# The suite never reads or writes the user's own configuration or data (their fleet key would sign the
# test fleets, their history database would fill): every process it starts inherits these instead.
_USER_DIRECTORIES = Path(tempfile.mkdtemp(prefix="utm-tests-home-"))
for _name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_STATE_HOME", "XDG_CACHE_HOME"):
    os.environ[_name] = str(_USER_DIRECTORIES / _name.lower())


@pytest.fixture
def user_home(tmp_path, monkeypatch) -> Path:
    """A user of their own for one test: XDG directories under tmp_path (for this process and what it starts)."""
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME"):
        monkeypatch.setenv(name, str(tmp_path / "home" / name.lower()))
    return tmp_path / "home"


def pytest_addoption(parser):
    parser.addoption("--fuzz-count", type=int, default=1000,
                     help="frames and payloads each fuzzing test sends (default 1000; the full run: 100000)")


@pytest.fixture
def fuzz_count(request) -> int:
    return request.config.getoption("--fuzz-count")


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


@pytest.fixture
def postgres_url():
    """A PostgreSQL URL whose search_path is a fresh schema, dropped afterwards."""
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


@pytest.fixture
def signed_fleet(sitl, tmp_path):
    """A fleet of scenarios/small.toml signing with a new key, and the station's signed client once every
    vehicle is heard: (fleet, station, key file)."""
    from gcs.link import MavlinkClient
    from utm_protocol.signing import new_key, read_key

    key = tmp_path / "fleet.key"
    new_key(key)
    fleet = sitl(SCENARIOS / "small.toml", "--signing-key", str(key), speedup=2.0)
    station = MavlinkClient(fleet.gcs_port, secret=read_key(key))
    station.wait_heartbeats([1, 2, 3], timeout=20)
    yield fleet, station, key
    station.close()


@pytest.fixture
def sitl():
    """Factory: sitl(scenario_path, *args, zenoh_tls=DIR) starts a fleet; every fleet started is stopped afterwards."""
    started: list[Sitl] = []

    def start(scenario: Path, *extra: str, speedup: float = 20.0, zenoh_tls: Path | None = None) -> Sitl:
        fleet = Sitl(scenario, *extra, speedup=speedup, zenoh_tls=zenoh_tls)
        started.append(fleet)
        return fleet

    yield start
    for fleet in started:
        fleet.stop()


def pytest_unconfigure(config):
    import shutil

    shutil.rmtree(_USER_DIRECTORIES, ignore_errors=True)
