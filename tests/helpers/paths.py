"""Where the shipped files are, and small scenario texts that tests build on."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
POSTGRES_BASE = "postgresql://postgres@127.0.0.1:5432/test"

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
