"""`planner db build | query | stats` as a user runs them, on SQLite and PostgreSQL."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from tests.helpers.paths import SCENARIOS
from tests.helpers.processes import free_port

PAPER = str(SCENARIOS / "paper.toml")


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planner", *args], capture_output=True, text=True, timeout=300)


def test_build_query_stats_round_trip(store_url, tmp_path):
    built = run("db", "build", PAPER, "--count", "6", "--db", store_url, "--workers", "2", "--quiet")
    assert built.returncode == 0, built.stderr
    assert "stored 6 of 6 wind scenarios" in built.stdout
    stats = json.loads(run("db", "stats", "--db", store_url, "--json").stdout)
    assert stats["plans"] == 6 and stats["plans_by_method"]["astar"] == 6

    run("wind", PAPER, "--count", "3", "--out", str(tmp_path / "w"), "--wind-seed", "229")
    picture = tmp_path / "query.png"
    queried = run("db", "query", PAPER, "--db", store_url, "--wind", str(tmp_path / "w" / "wind.npy"), "--wind-index", "2",
                  "--json", "--plot", str(picture))
    assert queried.returncode == 0, queried.stderr
    answer = json.loads(queried.stdout)
    assert answer["retrieved"]["plan_id"] == 3 and answer["retrieved"]["distance"] == 0  # snapshot 2 is stored as plan 3
    assert all(u["method"] == "tuned" and u["repaired_segments"] == 0 for u in answer["uavs"])
    assert set(answer["timings"]) == {"query_s", "tuning_s", "fresh_s", "uavs_s", "insert_s", "total_s"}
    assert picture.stat().st_size > 30_000
    after = json.loads(run("db", "stats", "--db", store_url, "--json").stdout)
    assert after["plans"] == 7 and after["plans_by_method"]["tuned"] == 1

    text = run("db", "query", PAPER, "--db", store_url, "--wind-seed", "6", "--no-insert")
    assert text.returncode == 0 and "retrieved plan" in text.stdout and "stored as plan" not in text.stdout


def test_query_of_an_unseen_mission_plans_fresh(tmp_path):
    db = str(tmp_path / "h.sqlite")
    result = run("db", "query", PAPER, "--db", db, "--json")
    assert result.returncode == 0, result.stderr
    answer = json.loads(result.stdout)
    assert answer["retrieved"] is None and all(u["method"] == "astar" for u in answer["uavs"])


def test_database_that_does_not_answer_is_a_clear_error_with_status_4():
    result = run("db", "build", PAPER, "--count", "2", "--db", f"postgresql://postgres@127.0.0.1:{free_port()}/test", "--quiet")
    assert result.returncode == 4
    assert "cannot connect to the PostgreSQL server" in result.stderr and "Traceback" not in result.stderr


def test_bad_wind_file_is_refused_and_the_store_untouched(tmp_path):
    db = str(tmp_path / "h.sqlite")
    assert run("db", "build", PAPER, "--count", "2", "--db", db, "--workers", "1", "--quiet").returncode == 0
    for name, speeds in (("seven.npy", np.zeros(7)), ("flat.npy", np.zeros(200)), ("grid.npy", np.zeros((5, 20)))):
        np.save(tmp_path / name, speeds)  # 200 speeds or a 5 x 20 grid used to be silently reshaped
        result = run("db", "query", PAPER, "--db", db, "--wind", str(tmp_path / name))
        assert result.returncode == 2 and "does not match the scenario's 10 x 10 regions" in result.stderr, result.stderr
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"rows": 4, "cols": 25, "speeds": [0.0] * 100}))
    result = run("db", "query", PAPER, "--db", db, "--wind", str(other))
    assert result.returncode == 2 and "4 x 25 grid" in result.stderr
    np.save(tmp_path / "two.npy", np.full((2, 10, 10), 1.0))
    assert run("db", "query", PAPER, "--db", db, "--wind", str(tmp_path / "two.npy"), "--wind-index", "1", "--no-insert").returncode == 0
    missing = run("db", "query", PAPER, "--db", db, "--wind", str(tmp_path / "none.json"))
    assert missing.returncode == 2 and "no such wind file" in missing.stderr
    assert json.loads(run("db", "stats", "--db", db, "--json").stdout)["plans"] == 2


def test_building_twice_skips_what_is_stored_unless_forced(tmp_path):
    db = str(tmp_path / "h.sqlite")
    first = run("db", "build", PAPER, "--count", "3", "--db", db, "--workers", "1", "--quiet")
    assert first.returncode == 0 and "created a new planner database" in first.stderr
    again = run("db", "build", PAPER, "--count", "3", "--db", db, "--workers", "1", "--quiet")
    assert again.returncode == 0 and "stored 0 of 3" in again.stdout and "skipped 3 scenarios already stored" in again.stdout
    assert "created" not in again.stderr
    assert json.loads(run("db", "stats", "--db", db, "--json").stdout)["plans"] == 3
    forced = run("db", "build", PAPER, "--count", "3", "--db", db, "--workers", "1", "--quiet", "--force")
    assert forced.returncode == 0 and "stored 3 of 3" in forced.stdout
    assert json.loads(run("db", "stats", "--db", db, "--json").stdout)["plans"] == 6


def test_read_only_commands_do_not_create_a_database(tmp_path):
    missing = tmp_path / "nowhere" / "h.sqlite"
    for command in (["db", "stats", "--db", str(missing)], ["db", "query", PAPER, "--db", str(missing), "--no-insert"]):
        result = run(*command)
        assert result.returncode == 4 and "no such database file" in result.stderr and "Traceback" not in result.stderr
    assert not missing.parent.exists()


def test_bad_plot_paths_are_refused_before_planning(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for plot, says in ((tmp_path / "plan.xyz", "unsupported picture format '.xyz'"), (blocker / "plan.png", "cannot write there")):
        result = run("plan", PAPER, "--plot", str(plot))
        assert result.returncode == 2 and says in result.stderr and "Traceback" not in result.stderr, result.stderr
        assert "planned in" not in result.stdout
