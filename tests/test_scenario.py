"""Scenario files: the shipped ones load, bad ones get one clear message naming file and field."""

from __future__ import annotations

import subprocess
import sys

import pytest

from planner.scenario import ScenarioError, load_scenario
from tests.helpers.paths import MINIMAL, SCENARIOS


@pytest.mark.parametrize("name", ["paper.toml", "small.toml", "city.toml"])
def test_shipped_scenarios_load(name):
    scenario = load_scenario(SCENARIOS / name)
    assert scenario.uavs


def test_paper_scenario_is_section_iv():
    s = load_scenario(SCENARIOS / "paper.toml")
    assert s.bounds == (0.0, 1000.0, 0.0, 1000.0)
    assert (s.wind.rows, s.wind.cols, s.wind.statuses, s.wind.zeta) == (10, 10, 10, 7.0)
    assert [u.start for u in s.uavs] == [(0, 0), (860, 5), (0, 900)]
    assert [u.goal for u in s.uavs] == [(980, 940), (10, 950), (850, 830)]
    assert all(u.radius == 0.6 for u in s.uavs)
    assert (s.vehicles.sensing_range, s.vehicles.control_rate_hz) == (8.0, 20.0)
    (mover,) = s.dynamic_obstacles
    assert mover.reverse_of_uav == 1 and mover.radius == 0.6


BAD = [
    ("unknown key", MINIMAL + "\n[planning]\nbeta = 1.0\nbetta = 2.0\n", "planning.betta", "not a known field"),
    ("missing bounds", MINIMAL.replace("bounds = [0.0, 100.0, 0.0, 100.0]", ""), "world.bounds", "is missing"),
    ("missing uav", MINIMAL[: MINIMAL.index("[[uav]]")], "uav", "at least one"),
    ("wrong type", MINIMAL.replace("id = 1", 'id = "one"'), "uav[0].id", "must be an integer"),
    ("start outside", MINIMAL.replace("start = [5.0, 5.0]", "start = [-5.0, 5.0]"), "uav[0].start", "outside the world"),
    ("negative radius", MINIMAL + "radius = -1.0\n", "uav[0].radius", "must be > 0"),
    ("negative speed", MINIMAL + "max_speed = 0\n", "uav[0].max_speed", "must be > 0"),
    ("K = 0", MINIMAL.replace("rows = 2", "rows = 2\nw_min = 3.0\nw_max = 3.0\nzeta = 3.0"), "wind.w_max", "K >= 1"),
    ("zeta out of range", MINIMAL.replace("rows = 2", "rows = 2\nzeta = 12.0"), "wind.zeta", "wind range"),
    ("strong-wind start", MINIMAL.replace("[[1.0, 2.0], [3.0, 4.0]]", "[[8.0, 2.0], [3.0, 4.0]]"), "uav[0].start", "exceeds zeta"),
    ("bad speeds shape", MINIMAL.replace("[[1.0, 2.0], [3.0, 4.0]]", "[[1.0, 2.0]]"), "wind.speeds", "2 rows of 2"),
    ("start in obstacle", MINIMAL + '\n[[obstacle]]\nkind = "circle"\ncenter = [5.0, 5.0]\nradius = 2.0\n', "uav[0].start", "inside a static obstacle"),
    ("bad obstacle kind", MINIMAL + '\n[[obstacle]]\nkind = "blob"\n', "obstacle[0].kind", "must be one of"),
    ("duplicate id", MINIMAL + "\n[[uav]]\nid = 1\nstart = [1.0, 1.0]\ngoal = [2.0, 2.0]\n", "uav[1].id", "used twice"),
    ("epsilon < 1", MINIMAL + "\n[planning]\nepsilon = 0.5\n", "planning.epsilon", ">= 1"),
    ("mover of no uav", MINIMAL + "\n[[dynamic_obstacle]]\nid = 1\nradius = 0.5\nspeed = 1.0\nreverse_of_uav = 9\n", "dynamic_obstacle[0].reverse_of_uav", "id of a [[uav]]"),
    ("raster missing", MINIMAL + '\n[[obstacle]]\nkind = "raster"\nfile = "nope.npy"\nbounds = [0.0, 1.0, 0.0, 1.0]\n', "obstacle[0].file", "cannot read raster"),
]


@pytest.mark.parametrize(("label", "text", "field", "problem"), BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_names_file_field_and_problem(write_scenario, label, text, field, problem):
    path = write_scenario(text)
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    message = str(caught.value)
    assert str(path) in message
    assert f"'{field}'" in message
    assert problem in message


def test_not_toml_and_missing_file(write_scenario, tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write_scenario("[world\n"))
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "absent.toml")


def test_cli_reports_bad_scenario_with_status_2_and_no_traceback(write_scenario):
    path = write_scenario(MINIMAL.replace("id = 1", "id = -3"))
    result = subprocess.run([sys.executable, "-m", "planner", "plan", str(path)], capture_output=True, text=True)
    assert result.returncode == 2
    assert "uav[0].id" in result.stderr and "must be >= 1" in result.stderr
    assert "Traceback" not in result.stderr
