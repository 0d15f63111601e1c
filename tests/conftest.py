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
