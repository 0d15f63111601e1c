"""`planner plan` and `planner wind` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from planner.scenario import load_scenario
from tests.helpers.paths import MINIMAL, SCENARIOS


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planner", *args], capture_output=True, text=True, timeout=120)


def test_plan_json_gives_free_paths_from_start_to_goal(tmp_path):
    picture = tmp_path / "plan.png"
    result = run("plan", str(SCENARIOS / "paper.toml"), "--json", "--plot", str(picture))
    assert result.returncode == 0, result.stderr
    plan = json.loads(result.stdout)
    scenario = load_scenario(SCENARIOS / "paper.toml")
    wind = scenario.current_wind()
    assert [u["id"] for u in plan["uavs"]] == [1, 2, 3]
    for entry, uav in zip(plan["uavs"], scenario.uavs):
        points = np.asarray(entry["waypoints"])
        assert np.allclose(points[0], uav.start) and np.allclose(points[-1], uav.goal)
        assert scenario.world.free_space(wind, uav.radius).path_is_free(points)
        straight = np.hypot(*(np.asarray(uav.goal) - uav.start))
        assert straight - 1e-3 <= entry["length_m"] <= entry["grid_length_m"] + 1e-3
    assert plan["seconds"] > 0
    assert picture.stat().st_size > 10_000


def test_wind_seed_changes_the_plan():
    a = json.loads(run("plan", str(SCENARIOS / "paper.toml"), "--json", "--wind-seed", "6").stdout)
    b = json.loads(run("plan", str(SCENARIOS / "paper.toml"), "--json").stdout)
    assert [u["grid_length_m"] for u in a["uavs"]] != [u["grid_length_m"] for u in b["uavs"]]


def test_unreachable_goal_is_a_clear_error(write_scenario):
    walled = MINIMAL + '\n[[obstacle]]\nkind = "rectangle"\nmin = [40.0, 0.0]\nmax = [45.0, 100.0]\n'
    result = run("plan", str(write_scenario(walled)))
    assert result.returncode == 3
    assert "no feasible path for UAV 1" in result.stderr and "cannot be reached" in result.stderr
    assert "Traceback" not in result.stderr


def test_wind_writes_snapshots_and_a_picture(tmp_path):
    out = tmp_path / "wind"
    result = run("wind", str(SCENARIOS / "paper.toml"), "--count", "7", "--out", str(out))
    assert result.returncode == 0, result.stderr
    speeds = np.load(out / "wind.npy")
    assert speeds.shape == (7, 100)
    assert json.loads((out / "wind.json").read_text())["speeds"] == speeds.tolist()
    assert (out / "wind_0.png").stat().st_size > 5_000


def test_bad_arguments_exit_2():
    result = run("wind", str(SCENARIOS / "paper.toml"), "--count", "0", "--out", "x")
    assert result.returncode == 2
    assert "--count" in result.stderr


def test_scenario_generate_writes_a_reproducible_city_with_missions_in_free_space(tmp_path):
    first, again, other = tmp_path / "a.toml", tmp_path / "b.toml", tmp_path / "c.toml"
    for path, seed in ((first, "4"), (again, "4"), (other, "5")):
        made = run("scenario", "generate", "--out", str(path), "--size", "500", "--regions", "5", "--uavs", "12", "--seed", seed)
        assert made.returncode == 0, made.stderr
    assert first.read_text() == again.read_text() and first.read_text() != other.read_text()
    scenario = load_scenario(first)
    assert len(scenario.uavs) == 12 and scenario.wind.rows == 5 and len(scenario.obstacles) > 5
    space = scenario.world.free_space(scenario.current_wind(), 0.6)
    assert all(space.point_is_free(*u.start) and space.point_is_free(*u.goal) for u in scenario.uavs)
    crowded = run("scenario", "generate", "--out", str(tmp_path / "d.toml"), "--size", "150", "--uavs", "400")
    assert crowded.returncode == 2 and "free points for only" in crowded.stderr and not (tmp_path / "d.toml").exists()
    short = tmp_path / "e.toml"
    assert run("scenario", "generate", "--out", str(short), "--size", "500", "--regions", "5", "--uavs", "12", "--max-trip", "80").returncode == 0
    trips = [float(np.hypot(*np.subtract(u.goal, u.start))) for u in load_scenario(short).uavs]
    assert all(40.0 <= t <= 80.0 for t in trips)
    bad = run("scenario", "generate", "--out", str(tmp_path / "f.toml"), "--max-trip", "30")
    assert bad.returncode == 2 and "max trip" in bad.stderr
