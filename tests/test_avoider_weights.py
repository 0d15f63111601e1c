"""The shipped policy weights: they load, they match their provenance, and they fly a small evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sim_vehicles.avoider.drl import ALONE_WEIGHTS, GA3C_ALONE_WEIGHTS, GA3C_WEIGHTS, WEIGHTS, load_policy
from sim_vehicles.avoider.evaluate import evaluate, load_cases
from sim_vehicles.avoider.inference import NumpyPolicy, stored_setting
from sim_vehicles.avoider.network import PolicyNetwork, grown, load_parameters, network_for, sizes
from tests.helpers.paths import ROOT

CASES = ROOT / "tests" / "data" / "two_agent_cases.json"  # 20 cases of our own generator (env.sample_case, seed 123)


SHIPPED = [WEIGHTS, ALONE_WEIGHTS, GA3C_WEIGHTS, GA3C_ALONE_WEIGHTS]
SHIPPED_IDS = ["drl", "drl-raw", "ga3c-drl", "ga3c-drl-raw"]


@pytest.mark.parametrize("weights", SHIPPED, ids=SHIPPED_IDS)
def test_weights_load_into_the_network_and_say_how_they_were_made(weights):
    state = torch.load(weights.with_suffix(".pt"), weights_only=True)
    load_parameters(PolicyNetwork(nearness=stored_setting(state, "nearness")), state)  # every tensor, every shape right
    net = network_for(state)
    provenance = json.loads(weights.with_suffix(".json").read_text())
    assert provenance["command"].startswith(("sim-vehicles avoider train", "sim-vehicles avoider distill", "sim-vehicles avoider soup"))
    assert len(provenance["commit"]) == 40
    assert provenance["command"] == provenance["stages"][-1]["command"]
    assert weights.stat().st_size < 5_000_000
    policy = load_policy(weights)
    host, others = np.array([5.0, 0.2, 1.0, 0.5]), np.array([[3.0, 0.5, -1.0, 0.0, 0.5, 1.0, 2.0]])
    with torch.no_grad():
        logits, _ = net(torch.tensor(host[None], dtype=torch.float32), torch.tensor(others[None], dtype=torch.float32), torch.tensor([1]))
    np.testing.assert_allclose(policy.logits(host, others), logits[0].numpy(), rtol=1e-4, atol=1e-5)


def test_drl_flies_the_weights_trained_behind_the_course_and_drl_raw_those_trained_alone():
    from sim_vehicles.avoider import make_avoider

    drl, raw = make_avoider("drl").inner, make_avoider("drl-raw")
    assert drl.course is not None and raw.course is None
    np.testing.assert_array_equal(drl.policy.w_pi, load_policy(WEIGHTS).w_pi)
    np.testing.assert_array_equal(raw.policy.w_pi, load_policy(ALONE_WEIGHTS).w_pi)
    assert not np.array_equal(drl.policy.w_pi, raw.policy.w_pi)
    stages = json.loads(GA3C_WEIGHTS.with_suffix(".json").read_text())["stages"]
    assert stages[:-1] == json.loads(GA3C_ALONE_WEIGHTS.with_suffix(".json").read_text())["stages"]  # one more stage, behind the course
    assert "--course" in stages[-1]["command"]
    for uav, ga3c in ((WEIGHTS, GA3C_WEIGHTS), (ALONE_WEIGHTS, GA3C_ALONE_WEIGHTS)):  # each UAV pair's history: its GA3C twin's, then its own
        history, before = (json.loads(w.with_suffix(".json").read_text())["stages"] for w in (uav, ga3c))
        assert history[: len(before)] == before and len(history) > len(before)
        # a soup stage averages distill runs: they carry the regime
        assert all("--regime uav" in " ".join([stage["command"], *stage.get("distill_commands", [])]) for stage in history[len(before):])
        assert load_policy(uav).speed_normalised and not load_policy(ga3c).speed_normalised


def test_the_filtered_policy_solves_most_two_agent_cases():
    cases = load_cases(CASES)
    drl = evaluate(cases, "drl", 0.05)
    assert drl["success_pct"] >= 95.0 and drl["collision_pct"] == 0.0  # shipped weights: 100 / 0
    assert 0.0 < drl["filter_override_pct"] < 100.0  # the filter steps in, but it is not doing all the flying
    assert 1.0 < drl["policy_pct"] < 90.0  # clear courses are flown straight, encounters go to the policy (9% here)
    raw = evaluate(cases, "drl-raw", 0.05)
    assert raw["policy_pct"] == 100.0
    assert raw["success_pct"] >= 80.0  # the bare policy: 100; an untrained network: 0 (with or without the filter)


@pytest.mark.parametrize("weights", SHIPPED, ids=SHIPPED_IDS)
def test_the_numpy_weights_vehicles_fly_are_the_torch_ones_exactly(weights):
    state = torch.load(weights.with_suffix(".pt"), weights_only=True)
    with np.load(weights, allow_pickle=False) as flown:
        assert set(flown.files) == set(state)
        for name, tensor in state.items():
            np.testing.assert_array_equal(flown[name], tensor.numpy(), err_msg=name)


def test_the_flight_code_loads_no_torch():
    import subprocess
    import sys

    code = ("import sys, sim_vehicles.fleet, sim_vehicles.avoider.drl as d; from sim_vehicles.avoider import make_avoider; "
            "make_avoider('drl'); make_avoider('drl-raw'); print('torch' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_a_scenario_with_a_20_m_sensing_range_shows_the_avoider_a_neighbour_at_15_m(write_scenario):
    """The sensing range comes from [vehicles], for the tracks and for what the policy is shown."""
    from planner.scenario import load_scenario
    from sim_vehicles.avoider.base import Neighbour, Observation
    from sim_vehicles.vehicle import Vehicle
    from tests.helpers.paths import MINIMAL

    seen = {}
    for sensing in (8.0, 20.0):
        scenario = load_scenario(write_scenario(MINIMAL + f"\n[vehicles]\nsensing_range = {sensing}\n", name=f"s{sensing:g}.toml"))
        vehicle = Vehicle(scenario, scenario.uavs[0], scenario.current_wind(), "drl")
        policy = vehicle.avoider.inner
        far = Neighbour(np.array([20.0, 5.0]), np.array([-1.0, 0.0]), 0.6)
        obs = Observation(np.array([5.0, 5.0]), np.zeros(2), 0.6, 5.0, 0.0, np.array([50.0, 5.0]), True, 0.05, (far,))
        _, others = policy.observe(obs, obs.waypoint)
        seen[sensing] = (vehicle.tracks.sensing_range, policy.sensing_range, len(others))
    assert seen == {8.0: (8.0, 8.0, 0), 20.0: (20.0, 20.0, 1)}


def test_the_onboard_pass_is_compiled_when_the_policy_is_loaded():
    """Not at the first conflict in flight (a cold cache compiles for seconds, a fleet at 50x then falls silent)."""
    import subprocess
    import sys

    code = ("from sim_vehicles.avoider.drl import load_policy; from sim_vehicles.avoider.inference import _forward; "
            "load_policy(); print(len(_forward.signatures))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.split()[-1]) >= 1


def test_a_grown_network_decides_exactly_as_the_one_it_grew_from_on_board_and_in_torch():
    state = torch.load(ALONE_WEIGHTS.with_suffix(".pt"), weights_only=True)
    small = network_for(state)
    big = network_for(grown(state, hidden=96, width=320))
    assert sizes(big.state_dict()) == (96, 320) != sizes(state)
    torch.manual_seed(3)
    host, others, counts = torch.randn(64, 4), 4 * torch.randn(64, 9, 7), torch.randint(0, 10, (64,))
    (small_logits, small_value), (big_logits, big_value) = small(host, others, counts), big(host, others, counts)
    assert torch.allclose(small_logits, big_logits, atol=1e-4) and torch.allclose(small_value, big_value, atol=1e-4)
    onboard = NumpyPolicy({k: v.numpy() for k, v in big.state_dict().items()})
    n = int(counts[0])
    assert np.allclose(onboard.logits(host[0].numpy(), others[0, :n].numpy()), big_logits[0].detach().numpy(), atol=1e-4)


def test_the_new_units_of_a_grown_network_learn():
    state = torch.load(ALONE_WEIGHTS.with_suffix(".pt"), weights_only=True)
    big = network_for(grown(state, hidden=96, width=320))
    logits, _ = big(torch.randn(8, 4), torch.randn(8, 3, 7), torch.full((8,), 3))
    torch.nn.functional.cross_entropy(logits, torch.zeros(8, dtype=torch.long)).backward()
    assert big.policy.weight.grad[:, 256:].abs().sum() > 0  # the heads' new columns get a gradient: they start at zero, not stay there
    assert big.body[0].weight.grad[:256, 64:96].abs().sum() > 0  # and so do the columns the old features read the new LSTM units by


def test_a_network_is_only_grown_never_cut():
    state = torch.load(ALONE_WEIGHTS.with_suffix(".pt"), weights_only=True)
    with pytest.raises(ValueError, match="only larger"):
        grown(state, hidden=32, width=256)


def test_growing_a_network_leaves_the_callers_random_stream_as_it_was():
    state = torch.load(ALONE_WEIGHTS.with_suffix(".pt"), weights_only=True)
    torch.manual_seed(11)
    expected = torch.rand(3)
    torch.manual_seed(11)
    grown(state, hidden=72, width=256)
    assert torch.equal(torch.rand(3), expected)
