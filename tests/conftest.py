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
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
