"""Thirty extreme scenario files (``tests.helpers.extremes``): each refused in one clear line, none
built first (11 of them once gave a traceback, and a radius of 1e308 killed `sim-vehicles` in flight)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from planner.scenario import ScenarioError, load_scenario
from tests.helpers.extremes import EXTREMES
from tests.helpers.paths import ROOT


@pytest.mark.parametrize("name", list(EXTREMES))
def test_an_extreme_scenario_is_refused_naming_the_file(name, tmp_path):
    path = tmp_path / "extreme.toml"
    path.write_text(EXTREMES[name])
    with pytest.raises(ScenarioError) as refused:
        load_scenario(path)
    assert str(path) in str(refused.value) and len(str(refused.value)) < 400


@pytest.mark.parametrize("tool", [("gcs", "fly"), ("sim_vehicles", "fly"), ("planner", "plan")])
def test_every_tool_refuses_it_in_one_line_with_exit_2(tool, tmp_path):
    path = tmp_path / "extreme.toml"
    path.write_text(EXTREMES["a UAV radius of 1e308"])
    result = subprocess.run([sys.executable, "-m", *tool, str(path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "uav[0].radius" in result.stderr, result.stderr
