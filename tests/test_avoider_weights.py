"""The shipped policy weights: they load, they match their provenance, and they fly a small evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sim_vehicles.avoider.drl import ALONE_WEIGHTS, WEIGHTS, load_policy
from sim_vehicles.avoider.evaluate import evaluate, load_cases
from sim_vehicles.avoider.network import PolicyNetwork
from tests.helpers.paths import ROOT

CASES = ROOT / "tests" / "data" / "two_agent_cases.json"  # 20 cases of our own generator (env.sample_case, seed 123)


@pytest.mark.parametrize("weights", [WEIGHTS, ALONE_WEIGHTS], ids=["drl", "drl-raw"])
def test_weights_load_into_the_network_and_say_how_they_were_made(weights):
    net = PolicyNetwork()
    net.load_state_dict(torch.load(weights, weights_only=True))  # every tensor present, every shape right
    provenance = json.loads(weights.with_suffix(".json").read_text())
    assert provenance["command"].startswith("sim-vehicles avoider train") and len(provenance["commit"]) == 40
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
    stages = json.loads(WEIGHTS.with_suffix(".json").read_text())["stages"]
    assert stages[:-1] == json.loads(ALONE_WEIGHTS.with_suffix(".json").read_text())["stages"]  # one more stage, behind the course
    assert "--course" in stages[-1]["command"]


def test_the_filtered_policy_solves_most_two_agent_cases():
    cases = load_cases(CASES)
    drl = evaluate(cases, "drl", 0.05)
    assert drl["success_pct"] >= 95.0 and drl["collision_pct"] == 0.0  # shipped weights: 100 / 0
    assert 0.0 < drl["filter_override_pct"] < 100.0  # the filter steps in, but it is not doing all the flying
    assert 1.0 < drl["policy_pct"] < 90.0  # clear courses are flown straight, encounters go to the policy (9% here)
    raw = evaluate(cases, "drl-raw", 0.05)
    assert raw["policy_pct"] == 100.0
    assert raw["success_pct"] >= 80.0  # the bare policy: 100; an untrained network: 0 (with or without the filter)
