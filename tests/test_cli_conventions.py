"""The command-line conventions shared by `planner`, `gcs` and `sim-vehicles`."""

from __future__ import annotations

import json
import math
import subprocess
import sys

from tests.helpers.paths import ROOT, SCENARIOS


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def test_sim_vehicles_has_real_subcommands_and_keeps_the_short_form():
    helped = run("-m", "sim_vehicles", "--help")
    assert helped.returncode == 0
    for command in ("fly", "router", "avoider"):
        assert command in helped.stdout
    fly_help = run("-m", "sim_vehicles", "fly", "--help")
    assert fly_help.returncode == 0 and "--stats" in fly_help.stdout and "--zenoh-listen" in fly_help.stdout
    for form in (["fly", "nope.toml"], ["nope.toml"]):  # the short form is still `fly`
        result = run("-m", "sim_vehicles", *form)
        assert result.returncode == 2 and "nope.toml" in result.stderr and "Traceback" not in result.stderr


def test_avoider_eval_shows_progress_and_says_how_to_get_pyrvo(tmp_path):
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"cases": [[[0, 0, 2, 0, 1.0, 0.3], [2, 0, 0, 0, 1.0, 0.3]]] * 3}))
    shown = run("-m", "sim_vehicles", "avoider", "eval", "--cases", str(cases), "--policy", "straight", "--baselines", "safe")
    assert shown.returncode == 0 and "3/3" in shown.stderr  # tqdm's bar, on stderr
    without = run("-c", "import sys; sys.modules['pyrvo'] = None; from sim_vehicles.cli import main; "
                  f"sys.exit(main(['avoider', 'eval', '--cases', {str(cases)!r}, '--policy', 'straight']))")
    assert without.returncode == 2, without.stderr
    assert "needs pyrvo (pip install pyrvo)" in without.stderr and "Traceback" not in without.stderr


def test_avoider_eval_flies_the_sensing_range_of_a_scenario(tmp_path, write_scenario):
    """Two agents start 12 m apart on a head-on line: within 20 m they see each other from the start."""
    from sim_vehicles.avoider.evaluate import run_case
    import numpy as np

    case = np.array([[0.0, 0.0, 24.0, 0.0, 1.0, 0.5], [12.0, 0.0, -12.0, 0.0, 1.0, 0.5]])
    near, far = run_case(case, "drl-raw", 0.05, sensing_range=8.0), run_case(case, "drl-raw", 0.05, sensing_range=20.0)
    assert near != far  # what the policy is shown changes what it does
    scenario = write_scenario((SCENARIOS / "small.toml").read_text().replace("sensing_range = 8.0", "sensing_range = 20.0"))
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"cases": [case.tolist()]}))
    result = run("-m", "sim_vehicles", "avoider", "eval", "--cases", str(cases), "--policy", "straight", "--baselines", "",
                 "--scenario", str(scenario), "--json", "--quiet")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["sensing_range"] == 20.0 and result.stderr == ""


def test_avoider_eval_draws_again_with_another_draw_seed(tmp_path):
    """``--draw-seed``: the same cases flown with other random draws of the policy; 0 is the default's."""
    from sim_vehicles.avoider.evaluate import run_case
    import numpy as np

    case = np.array([[0.0, 0.0, 12.0, 0.0, 1.0, 0.5], [12.0, 0.0, 0.0, 0.0, 1.0, 0.5]])
    default = run_case(case, "drl-raw", 0.05)
    zero, other = (run_case(case, "drl-raw", 0.05, draw_seed=seed) for seed in (0, 1))
    assert default["extra"] == zero["extra"] and other["extra"] != zero["extra"]
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"cases": [case.tolist()]}))
    flown = run("-m", "sim_vehicles", "avoider", "eval", "--cases", str(cases), "--policy", "drl-raw", "--baselines", "",
                "--draw-seed", "1", "--json", "--quiet")
    assert flown.returncode == 0 and json.loads(flown.stdout)["draw_seed"] == 1, flown.stderr
    bad = run("-m", "sim_vehicles", "avoider", "eval", "--cases", str(cases), "--draw-seed", "-1")
    assert bad.returncode != 0 and "--draw-seed -1" in bad.stderr and "Traceback" not in bad.stderr


def test_the_report_is_strict_json(tmp_path):
    from gcs.report import write_report

    out = write_report(tmp_path / "report.json", {"a": math.nan, "b": [math.inf, 1.5], "c": {"d": -math.inf}})
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": {"d": None}}
