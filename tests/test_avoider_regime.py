"""The avoider in the UAV regime: the regime of a scenario, speed-normalised observations, cases
with movers and static rectangles, the settings that travel with the weights."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from planner.scenario import load_scenario
from sim_vehicles.avoider import weights
from sim_vehicles.avoider.base import Neighbour, Observation
from sim_vehicles.avoider.drl import GA3C_WEIGHTS, DrlPolicy, load_policy
from sim_vehicles.avoider.env import MultiAgentEnv
from sim_vehicles.avoider.evaluate import case_from_json, case_to_json, load_cases, run_case
from sim_vehicles.avoider.inference import ACTIONS
from sim_vehicles.avoider.network import PolicyNetwork, load_parameters, network_for
from sim_vehicles.avoider.observation import build, build_batch, in_seconds
from sim_vehicles.avoider.regime import GA3C, LEARNER, NONCOOPERATIVE, STATIC, Case, uav_regime
from tests.helpers.paths import ROOT


def test_the_uav_regime_is_the_scenarios_vehicles():
    scenario = load_scenario(ROOT / "scenarios" / "paper.toml")
    regime = uav_regime(scenario)
    assert regime.sensing_range == scenario.vehicles.sensing_range
    assert regime.decision_period == pytest.approx(1.0 / scenario.vehicles.control_rate_hz)
    assert regime.speed == (1.0, max(u.max_speed for u in scenario.uavs))
    assert regime.radius == (min(u.radius for u in scenario.uavs), max(u.radius for u in scenario.uavs))
    assert regime.mover_speed[1] == max(o.speed for o in scenario.dynamic_obstacles)
    assert regime.speed_normalised and not GA3C.speed_normalised


def test_in_seconds_makes_a_fast_encounter_look_like_a_slow_one():
    """Eq. 2's kinematics at a fixed decision period are the same under x -> x / v: the observations must be too."""
    rng = np.random.default_rng(3)
    others_p, others_v, others_r = rng.uniform(-6, 6, (4, 2)), rng.normal(0, 3, (4, 2)), np.full(4, 0.6)
    fast = in_seconds(*build(np.zeros(2), 0.4, np.array([20.0, 5.0]), 5.0, 0.6, others_p, others_v, others_r, 8.0), 5.0)
    slow = build(np.zeros(2), 0.4, np.array([4.0, 1.0]), 1.0, 0.12, others_p / 5, others_v / 5, others_r / 5, 8.0 / 5)
    np.testing.assert_allclose(fast[0], slow[0], atol=1e-12)
    np.testing.assert_allclose(fast[1], slow[1], atol=1e-12)


def test_batch_observation_sees_static_points_as_the_single_one_does():
    rng = np.random.default_rng(5)
    E, N, R = 2, 4, 3
    position, goal = rng.uniform(-4, 4, (E, N, 2)), rng.uniform(-4, 4, (E, N, 2))
    heading, speed, radius, velocity = rng.uniform(-3, 3, (E, N)), np.full((E, N), 3.0), np.full((E, N), 0.6), rng.normal(0, 2, (E, N, 2))
    points = rng.uniform(-6, 6, (E, N, R, 2))
    points[0, :, 2] = np.nan  # no third shape in environment 0
    host, others, counts = build_batch(position, heading, goal, speed, radius, velocity, np.ones((E, N), bool), 5.0, points)
    for e in range(E):
        for i in range(N):
            mask = np.arange(N) != i
            statics = points[e, i][np.isfinite(points[e, i, :, 0])]
            h, o = build(position[e, i], heading[e, i], goal[e, i], speed[e, i], radius[e, i],
                         np.concatenate([position[e, mask], statics]), np.concatenate([velocity[e, mask], np.zeros_like(statics)]),
                         np.concatenate([radius[e, mask], np.zeros(len(statics))]), 5.0)
            assert counts[e, i] == len(o)
            np.testing.assert_allclose(others[e, i, :len(o)], o, atol=1e-9)


def test_an_agent_that_flies_into_a_rectangle_collides_in_training():
    env = MultiAgentEnv(1, 2, np.random.default_rng(0), uav_regime())
    env.kind[0], env.active[0], env.speed[0], env.radius[0] = LEARNER, True, 5.0, 0.6
    env.position[0], env.goal[0], env.heading[0] = [[0.0, 0.0], [0.0, 30.0]], [[10.0, 0.0], [0.0, 40.0]], [0.0, 0.0]
    env.rects[0] = np.nan
    env.rects[0, 0] = [0.8, -2.0, 3.0, 2.0]  # 0.2 m ahead of agent 0's disc
    host, others, counts = env.observe(speed_normalised=True)
    assert counts[0, 0] == 1 and others[0, 0, 0, 0] == pytest.approx(0.8 / 5.0)  # the rectangle's closest point, in seconds
    ahead = ACTIONS.index((1.0, 0.0))
    reward, done, _ = env.step(np.full((1, 2), ahead))
    assert done[0, 0] and not done[0, 1] and reward[0, 0] < -0.2


def test_cases_with_kinds_and_rectangles_round_trip_and_bad_ones_are_refused():
    case = Case(np.array([[0.0, 0.0], [10.0, 0.5]]), np.array([[10.0, 0.0], [-10.0, 0.5]]), np.array([5.0, 5.0]), np.array([0.6, 0.6]),
                np.array([LEARNER, NONCOOPERATIVE]), np.array([[4.0, 3.0, 6.0, 5.0]]))
    back = case_from_json(json.loads(json.dumps(case_to_json(case))))
    np.testing.assert_allclose(back.rows(), case.rows())
    assert back.kind.tolist() == [LEARNER, NONCOOPERATIVE] and back.rects.tolist() == case.rects.tolist()
    with pytest.raises(ValueError, match="rects"):
        case_from_json({"agents": case_to_json(case)["agents"], "rects": [[1.0, 1.0, 0.0, 2.0]]})
    with pytest.raises(ValueError, match="kinds"):
        case_from_json([[0, 0, 1, 1, 1, 0.5, 7]])


def test_a_mover_is_scripted_straight_and_only_the_policys_collisions_count():
    head_on = Case(np.array([[0.0, 0.0], [12.0, 0.0]]), np.array([[10.0, 0.0], [-12.0, 0.0]]), np.array([5.0, 5.0]), np.array([0.6, 0.6]),
                   np.array([LEARNER, NONCOOPERATIVE]))
    assert run_case(head_on, "straight", 0.05)["outcome"] == "collision"  # flown straight, the learner meets the mover
    assert run_case(head_on, "drl", 0.05)["outcome"] == "success"  # it gets out of the way; the mover does not
    parked = Case(np.array([[0.0, 0.0], [10.0, 3.0], [12.0, 0.0]]), np.array([[0.0, 3.0], [10.0, 3.0], [-12.0, 0.0]]),
                  np.array([5.0, 5.0, 5.0]), np.array([0.6, 0.6, 0.6]), np.array([LEARNER, STATIC, NONCOOPERATIVE]))
    # the mover flies through where the learner has parked after arriving, and nothing else: no failure of the policy
    assert run_case(parked, "straight", 0.05)["outcome"] == "success"
    wall = Case(np.array([[0.0, 0.0]]), np.array([[10.0, 0.0]]), np.array([5.0]), np.array([0.6]), np.array([LEARNER]),
                np.array([[4.0, -2.0, 6.0, 2.0]]))
    assert run_case(wall, "straight", 0.05)["outcome"] == "collision"
    assert run_case(wall, "drl", 0.05)["outcome"] == "success"


def test_the_settings_travel_with_the_weights_and_set_how_the_vehicle_flies_them(tmp_path):
    net = PolicyNetwork(speed_normalised=True, decision_period=0.05)
    path = tmp_path / "uav.pt"
    torch.save(net.state_dict(), path)
    weights.save_numpy({k: v.numpy() for k, v in net.state_dict().items()}, path)
    for stored in (path, path.with_suffix(".npz")):
        policy = load_policy(stored)
        assert policy.speed_normalised and policy.decision_period == pytest.approx(0.05)
    shipped = load_policy(GA3C_WEIGHTS)  # trained before the settings existed: GA3C-CADRL's regime
    assert not shipped.speed_normalised and shipped.decision_period == pytest.approx(0.1)
    flown = load_policy()  # what the vehicles fly: the UAV regime's
    assert flown.speed_normalised and flown.decision_period == pytest.approx(0.05)
    again = PolicyNetwork()
    load_parameters(again, torch.load(path, weights_only=True))  # the learned parameters, its own settings
    assert float(again.speed_normalised) == 0.0
    for key in ("lstm.weight_ih_l0", "policy.bias"):
        assert torch.equal(again.state_dict()[key], net.state_dict()[key])
    with pytest.raises(ValueError, match="not the avoider network"):
        load_parameters(again, {"speed_normalised": torch.tensor([1.0])})

    def decisions(policy) -> int:
        avoider = DrlPolicy(policy, seed=1)
        obs = Observation(np.zeros(2), np.zeros(2), 0.6, 5.0, 0.0, np.array([30.0, 0.0]), True, 0.05,
                          (Neighbour(np.array([6.0, 0.5]), np.array([-5.0, 0.0]), 0.6),))
        for _ in range(20):
            avoider.decide(obs)
        return avoider.decisions
    assert decisions(load_policy(path)) == 20 and decisions(shipped) == 10  # every control step, or every 0.1 s


def test_cases_command_writes_uav_regime_cases(tmp_path):
    out = tmp_path / "uav.json"
    made = subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "cases", "--regime", "uav", "--agents", "4", "--count", "12",
                           "--seed", "3", "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert made.returncode == 0, made.stderr
    cases = load_cases(out)
    assert len(cases) == 12 and json.loads(out.read_text())["regime"] == "uav"
    assert all(run_case(c, "straight", 0.05)["outcome"] == "collision" for c in cases)
    assert all((c.radius == 0.6).all() and c.speed.max() <= 5.0 for c in cases)
    assert any(len(c.rects) for c in cases) and any((c.kind == NONCOOPERATIVE).any() for c in cases)
    bad = subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "cases", "--regime", "uav", "--agents", "4", "--scenario",
                          str(tmp_path / "none.toml"), "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert bad.returncode != 0 and "none.toml" in bad.stderr and "Traceback" not in bad.stderr
    assert len(load_cases(out)) == 12  # the cases already written are still there


def test_movers_are_never_faster_than_the_learners_can_escape():
    """Seen where it starts (or at the sensing range), a mover leaves every learner time to step aside."""
    from sim_vehicles.avoider.regime import MIN_MOVER_SPEED, escapable_speed, sample_case

    regime, rng = uav_regime(), np.random.default_rng(11)
    assert escapable_speed(1.0, regime) < 2.5 < 5.0 <= escapable_speed(2.2, regime)
    assert escapable_speed(5.0, regime, distance=1.0) == 0.0  # already within both radii and the margin: it may not move
    movers = 0
    for _ in range(300):
        case = sample_case(rng, 6, regime)
        for j in np.flatnonzero(case.kind == NONCOOPERATIVE):
            movers += 1
            for i in np.flatnonzero(case.kind == LEARNER):
                limit = max(escapable_speed(case.speed[i], regime, float(np.hypot(*(case.start[j] - case.start[i])))), MIN_MOVER_SPEED)
                assert case.speed[j] <= limit + 1e-9
    assert movers > 50


def test_no_agent_stands_still_on_a_goal_even_one_of_an_agent_made_to_fly():
    """Agent 2 stands on agent 0's goal, so it flies; agent 1 stands on agent 2's goal, so it must fly too
    (validation case 771 of seed 9960 had a learner's goal 0.49 m from a still agent: nobody could solve it)."""
    from sim_vehicles.avoider.regime import _free_goals, sample_case

    start = np.array([[0.0, 0.0], [5.0, 5.0], [10.0, 0.0], [-8.0, 3.0]])
    goal = np.array([[10.2, 0.0], [0.0, 9.0], [5.3, 5.0], [-8.0, -3.0]])
    kind = np.array([LEARNER, STATIC, STATIC, STATIC])
    freed = _free_goals(start, goal, np.full(4, 0.6), kind)
    assert freed.tolist() == [LEARNER, LEARNER, LEARNER, STATIC]  # agent 3 stands on nobody's goal
    regime, rng = uav_regime(), np.random.default_rng(5)
    for _ in range(400):
        case = sample_case(rng, 10, regime)
        on_goal = np.hypot(*(case.start[:, None] - case.goal[None]).transpose(2, 0, 1)) < case.radius[:, None] + case.radius[None]
        np.fill_diagonal(on_goal, False)
        assert not (on_goal & (case.kind == STATIC)[:, None] & (case.kind != STATIC)[None, :]).any()


def test_a_network_that_reads_nearness_starts_as_the_weights_it_came_from_and_flies_as_trained(tmp_path):
    """``--nearness``: weights without the input load into a network that reads it with its weights zero (the same
    logits), vehicles fly the torch network's numbers without torch, and the input tells near gaps apart."""
    plain = PolicyNetwork(speed_normalised=True, decision_period=0.05)
    near = PolicyNetwork(speed_normalised=True, decision_period=0.05, nearness=0.25)
    load_parameters(near, plain.state_dict())
    host = torch.tensor([[2.0, 0.1, 1.0, 0.1]])
    others = torch.tensor([[[1.0, -0.2, 0.1, 0.0, 0.1, 0.2, 0.9], [0.3, 0.1, 0.0, 0.0, 0.0, 0.12, 0.01]]])
    with torch.no_grad():
        assert torch.equal(near(host, others, torch.tensor([2]))[0], plain(host, others, torch.tensor([2]))[0])
        near.lstm.weight_ih_l0[:, -1] = torch.linspace(-3.0, 3.0, near.lstm.weight_ih_l0.shape[0])  # as if it had learned to use it
        logits = near(host, others, torch.tensor([2]))[0][0].numpy()
    path = tmp_path / "near.pt"
    torch.save(near.state_dict(), path)
    weights.save_numpy({k: v.numpy() for k, v in near.state_dict().items()}, path)
    for stored in (path, path.with_suffix(".npz")):
        flown = load_policy(stored)
        assert flown.nearness == pytest.approx(0.25)
        np.testing.assert_allclose(flown.logits(host[0].numpy(), others[0].numpy()), logits, rtol=1e-4, atol=1e-5)
    again = network_for(torch.load(path, weights_only=True))
    assert float(again.nearness) == pytest.approx(0.25) and torch.equal(again.lstm.weight_ih_l0, near.lstm.weight_ih_l0)
    touching, farther = others.clone(), others.clone()
    touching[0, 1, 6], farther[0, 1, 6] = 0.004, 0.04  # a block 0.02 m and 0.2 m away at 5 m/s
    with torch.no_grad():
        moved = lambda net: float((net(host, touching, torch.tensor([2]))[0] - net(host, farther, torch.tensor([2]))[0]).abs().max())  # noqa: E731
        assert moved(near) > 10 * moved(plain)  # the gap column alone barely tells them apart
    with pytest.raises(ValueError, match="network_for"):
        load_parameters(PolicyNetwork(), near.state_dict())
