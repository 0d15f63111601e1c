"""The DRL avoider's pieces: observation, network, environment, training loop, evaluation."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from planner.geometry import along_boundary, rectangle_distance, wall_points
from sim_vehicles.avoider import weights
from sim_vehicles.avoider.drl import DrlPolicy
from sim_vehicles.avoider.env import LEARNER, STATIC, MultiAgentEnv, sample_case
from sim_vehicles.avoider.regime import GA3C, uav_regime
from sim_vehicles.avoider.evaluate import evaluate_file, load_cases, run_case
from sim_vehicles.avoider.inference import ACTIONS, NumpyPolicy, drawn
from sim_vehicles.avoider.network import PolicyNetwork, network_for
from sim_vehicles.avoider.observation import MAX_OTHERS, build, build_batch, max_rows
from sim_vehicles.avoider.train import TrainConfig, advantages, train
from tests.helpers.paths import ROOT


def test_observation_is_in_the_goal_frame_and_orders_the_farthest_first():
    host, others = build(np.zeros(2), math.pi / 2, np.array([0.0, 10.0]), 1.2, 0.5,
                         np.array([[0.0, 3.0], [2.0, 0.0], [0.0, 50.0]]), np.array([[0.0, -1.0], [0.0, 0.0], [0.0, 0.0]]),
                         np.array([0.4, 0.3, 0.5]), 8.0)
    assert host == pytest.approx([10.0, 0.0, 1.2, 0.5])  # heading along the goal direction
    assert len(others) == 2  # the one 50 m away is out of sensing range
    np.testing.assert_allclose(others[0], [3.0, 0.0, -1.0, 0.0, 0.4, 0.9, 3.0 - 0.9], atol=1e-12)  # farthest first: ahead
    np.testing.assert_allclose(others[1, :2], [0.0, -2.0], atol=1e-12)  # closest last: (2, 0) is 2 m to the right


def test_batch_observation_matches_the_single_one():
    rng = np.random.default_rng(4)
    E, N = 3, 6
    position = rng.uniform(-5, 5, (E, N, 2))
    goal = rng.uniform(-5, 5, (E, N, 2))
    heading = rng.uniform(-3, 3, (E, N))
    speed, radius, velocity = rng.uniform(0.5, 1.5, (E, N)), rng.uniform(0.2, 0.8, (E, N)), rng.normal(0, 1, (E, N, 2))
    host, others, counts = build_batch(position, heading, goal, speed, radius, velocity, np.ones((E, N), bool), 4.0)
    for e in range(E):
        for i in range(N):
            mask = np.arange(N) != i
            h, o = build(position[e, i], heading[e, i], goal[e, i], speed[e, i], radius[e, i],
                         position[e, mask], velocity[e, mask], radius[e, mask], 4.0)
            np.testing.assert_allclose(host[e, i], h, atol=1e-9)
            assert counts[e, i] == len(o)
            np.testing.assert_allclose(others[e, i, : len(o)], o, atol=1e-9)
            assert not others[e, i, len(o):].any()


def test_numpy_forward_pass_equals_torch():
    torch.manual_seed(1)
    net = PolicyNetwork()
    ours = NumpyPolicy({k: v.detach().numpy() for k, v in net.state_dict().items()})
    rng = np.random.default_rng(2)
    for k in (0, 1, 4, MAX_OTHERS):
        host = rng.normal(size=4)
        others = rng.normal(size=(k, 7))
        padded = np.zeros((1, MAX_OTHERS, 7))
        padded[0, :k] = others
        with torch.no_grad():
            logits, _ = net(torch.tensor(host[None], dtype=torch.float32), torch.tensor(padded, dtype=torch.float32), torch.tensor([k]))
        np.testing.assert_allclose(ours.logits(host, others), logits[0].numpy(), rtol=1e-4, atol=1e-5)


def test_a_draw_picks_each_action_in_proportion_to_its_softmax_share():
    logits = np.array([0.0, 1.0, -2.0, 0.5], dtype=np.float32)
    share = np.exp(logits / 0.5) / np.exp(logits / 0.5).sum()
    bounds = np.cumsum(share)
    for u in np.linspace(0.0, 0.999999, 2001):
        assert drawn(logits, 0.5, u) == int(np.searchsorted(bounds, u, side="right"))  # the first share that exceeds it
    picks = np.bincount([drawn(logits, 0.5, u) for u in np.random.default_rng(0).random(20000)], minlength=4) / 20000
    np.testing.assert_allclose(picks, share, atol=0.01)
    assert drawn(np.array([0.0, 50.0, 0.0], dtype=np.float32), 0.25, 0.999999) == 1  # a near-certain action, even at the top


@pytest.mark.parametrize("regime", [GA3C, uav_regime()], ids=["ga3c", "uav"])
def test_cases_start_apart_and_statics_stay_put(regime):
    rng = np.random.default_rng(0)
    for n in (1, 2, 4, 10) * 10:
        case = sample_case(rng, n, regime)
        gaps = np.hypot(*(case.start[:, None] - case.start[None]).transpose(2, 0, 1)) - (case.radius[:, None] + case.radius[None])
        np.fill_diagonal(gaps, 1.0)
        assert (gaps > 0).all() and case.kind[0] == LEARNER
        assert np.allclose(case.start[case.kind == STATIC], case.goal[case.kind == STATIC])
        flying = case.kind == LEARNER
        assert ((regime.speed[0] <= case.speed[flying]) & (case.speed[flying] <= regime.speed[1])).all()
        assert (case.speed[~flying] <= max(regime.speed[1], (regime.mover_speed or regime.speed)[1])).all()
        if len(case.rects):  # clear of every start and goal
            ends = np.concatenate([case.start, case.goal])
            assert (rectangle_distance(ends, case.rects) > np.concatenate([case.radius, case.radius])[:, None]).all()


def test_environment_rewards_arrival_and_punishes_collision():
    env = MultiAgentEnv(1, 2, np.random.default_rng(0))
    env.position[0] = [[0.0, 0.0], [5.0, 0.0]]
    env.goal[0] = [[0.15, 0.0], [-5.0, 0.0]]
    env.heading[0] = [0.0, math.pi]
    env.kind[0] = LEARNER
    env.active[0] = True
    env.speed[0] = 1.0
    still = ACTIONS.index((0.0, 0.0))
    reward, done, learner = env.step(np.array([[still, still]]))
    assert done[0, 0] and reward[0, 0] > 0.9  # within 0.2 m of its goal
    env = MultiAgentEnv(1, 2, np.random.default_rng(0))
    env.position[0] = [[0.0, 0.0], [1.3, 0.0]]
    env.goal[0] = [[5.0, 0.0], [-5.0, 0.0]]
    env.heading[0] = [0.0, math.pi]
    env.radius[0] = 0.6
    env.kind[0] = LEARNER
    env.active[0] = True
    env.speed[0] = 1.0
    ahead = ACTIONS.index((1.0, 0.0))
    reward, done, _ = env.step(np.array([[ahead, ahead]]))
    assert done.all() and (reward < -0.2).all()


def test_behind_the_course_the_policy_decides_only_encounters_with_movers():
    from sim_vehicles.avoider.course import ClearCourse

    env = MultiAgentEnv(2, 2, np.random.default_rng(0), course=ClearCourse())
    env.kind[:] = LEARNER
    env.active[:] = True
    env.speed[:] = 1.0
    env.radius[:] = 0.3
    env.heading[:] = [0.0, math.pi]
    env.position[0], env.goal[0] = [[0.0, 0.0], [2.5, 0.0]], [[5.0, 0.0], [-5.0, 0.0]]  # head on, 1.9 m apart
    env.position[1], env.goal[1] = [[0.0, 0.0], [0.0, 6.0]], [[5.0, 0.0], [5.0, 6.0]]  # side by side, clear
    env.velocity[:] = np.stack([np.cos(env.heading), np.sin(env.heading)], axis=-1)
    steered, speed, heading = env.course_commands()
    assert steered.tolist() == [[False, False], [True, True]]
    np.testing.assert_allclose(speed[1], 1.0)
    np.testing.assert_allclose(heading[1], 0.0, atol=1e-12)
    turn = ACTIONS.index((1.0, math.pi / 6))
    env.heading[1] = 2.0  # the course's heading replaces the action's turn
    env.step(np.full((2, 2), turn), (steered, speed, heading))
    assert env.heading[0, 0] == pytest.approx(math.pi / 6) and env.heading[1].tolist() == [0.0, 0.0]


def test_training_behind_the_course_trains_on_the_policys_own_steps(tmp_path):
    cfg = TrainConfig(iterations=1, envs=4, steps=20, minibatch=64, checkpoint_every=1, threads=1, course=True, agents=(2, 2))
    train(tmp_path, cfg, progress=False)
    row = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["history"][-1]
    assert 0.0 < row["policy_share"] < 1.0  # some steps flown by the course, some decided by the policy
    plain = TrainConfig(**{**cfg.__dict__, "course": False})
    train(tmp_path / "plain", plain, progress=False)
    assert torch.load(tmp_path / "plain" / "checkpoint.pt", weights_only=True)["history"][-1]["policy_share"] == 1.0


def test_gae_stops_at_an_agents_done():
    batch = {"rewards": np.array([[[0.0]], [[1.0]], [[0.0]]]), "values": np.zeros((3, 1, 1)),
             "dones": np.array([[[False]], [[True]], [[False]]]), "masks": np.ones((3, 1, 1), bool), "last_value": np.full((1, 1), 100.0)}
    adv, _ = advantages(batch, 0.9, 1.0)
    assert adv[1, 0, 0] == pytest.approx(1.0)  # no bootstrap past the done
    assert adv[0, 0, 0] == pytest.approx(0.9)
    assert adv[2, 0, 0] == pytest.approx(90.0)  # the new episode bootstraps from the last value


def test_training_runs_checkpoints_and_resumes(tmp_path):
    cfg = TrainConfig(iterations=2, envs=4, steps=8, minibatch=64, checkpoint_every=1, threads=1)
    train(tmp_path, cfg, progress=False)
    first = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert first["iteration"] == 2 and len(first["history"]) == 2
    train(tmp_path, TrainConfig(**{**cfg.__dict__, "iterations": 3}), progress=False, weights=tmp_path / "w.pt", provenance={"command": "test"})
    again = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert again["iteration"] == 3 and len(again["history"]) == 3
    assert (tmp_path / "log.csv").read_text().count("\n") == 4 and (tmp_path / "curve.png").exists()
    assert json.loads((tmp_path / "w.json").read_text())["command"] == "test"


def test_orca_and_straight_baselines_on_a_swap(tmp_path):
    case = np.array([[-3.0, 0.2, 3.0, 0.2, 1.0, 0.5], [3.0, 0.0, -3.0, 0.0, 1.0, 0.5]])  # ORCA deadlocks on an exact mirror
    assert run_case(case, "straight", 0.05)["outcome"] == "collision"
    orca = run_case(case, "orca", 0.05)
    assert orca["outcome"] == "success" and min(orca["extra"]) >= 0
    path = tmp_path / "cases.json"
    path.write_text(json.dumps({"cases": [case.tolist(), (case * [1, 1, 1, 1, 1, 0.8]).tolist()]}))
    metrics = evaluate_file(path, "safe", 0.05)
    names = [p["policy"] for p in metrics["policies"]]
    assert names == ["safe", "orca", "straight"]
    assert metrics["policies"][2]["collision_pct"] == 100.0


def test_eval_cli_refuses_a_bad_case_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"cases": [[[0, 0, 1, 1, -1, 0.5]]]}))
    result = subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "eval", "--cases", str(bad), "--policy", "straight"],
                            capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 2 and "case 0 must be rows" in result.stderr
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"cases": [[[0, 0, 1, 0, 1.0, 0.5]]]}))
    result = subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "eval", "--cases", str(good), "--baselines", "orca,ocra"],
                            capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 2 and "unknown policy ocra" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "eval", "--cases", str(good), "--policy", "straight",
                             "--baselines", "safe", "--json"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 0 and [p["policy"] for p in json.loads(result.stdout)["policies"]] == ["straight", "safe"]
    with pytest.raises(ValueError, match="no such case file"):
        load_cases(tmp_path / "none.json")
    result = subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "eval", "--cases", str(good), "--weights", str(good)],
                            capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 2 and "not a weights file" in result.stderr and "Traceback" not in result.stderr


def test_eval_takes_the_weights_of_a_training_checkpoint(tmp_path):
    from sim_vehicles.avoider.drl import ALONE_WEIGHTS

    torch.manual_seed(0)
    torch.save({"net": PolicyNetwork().state_dict(), "iteration": 0}, tmp_path / "checkpoint.pt")  # an untrained network
    case = tmp_path / "cases.json"
    case.write_text(json.dumps({"cases": [[[0.0, 0.0, 4.0, 0.0, 1.0, 0.3], [4.0, 0.3, 0.0, 0.3, 1.0, 0.3]]]}))
    untrained = evaluate_file(case, "drl-raw", 0.05, baselines=(), weights=tmp_path / "checkpoint.pt")
    shipped = evaluate_file(case, "drl-raw", 0.05, baselines=(), weights=ALONE_WEIGHTS)
    assert shipped["policies"][0]["success_pct"] == 100.0 and untrained["policies"][0]["success_pct"] == 0.0
    assert untrained["weights"] == str(tmp_path / "checkpoint.pt")


def test_extra_time_is_taken_over_the_cases_the_policy_and_orca_both_solved():
    from sim_vehicles.avoider.evaluate import extra_time_percentiles

    def run(name, outcomes, extras):
        return {"policy": name, "cases": len(outcomes),
                "results": [{"outcome": o, "extra": e} for o, e in zip(outcomes, extras)]}

    runs = [run("drl", ["success", "success", "stuck"], [[1.0], [3.0], [9.0]]),
            run("orca", ["success", "success", "success"], [[0.0], [2.0], [5.0]]),
            run("straight", ["success", "collision", "collision"], [[-0.1], [math.nan], [math.nan]])]
    extra = extra_time_percentiles(runs)
    assert extra["drl"]["p50"] == 2.0 and extra["orca"]["p50"] == 1.0  # cases 0 and 1; case 2 is not drl's
    assert extra["straight"]["p50"] == -0.1  # of those, the one it solved


def test_a_far_waypoint_is_shown_ahead_on_the_planned_leg():
    from sim_vehicles.avoider.drl import pursuit_target

    start, waypoint = np.array([0.0, 0.0]), np.array([100.0, 0.0])
    # pushed 6 m off the leg: the goal it is shown lies back on the leg, 10 m ahead of its foot
    np.testing.assert_allclose(pursuit_target(np.array([30.0, 6.0]), start, waypoint, 10.0), [40.0, 0.0])
    np.testing.assert_allclose(pursuit_target(np.array([95.0, 1.0]), start, waypoint, 10.0), waypoint)  # near the end
    np.testing.assert_allclose(pursuit_target(np.array([0.0, 0.0]), None, np.array([0.0, 50.0]), 10.0), [0.0, 10.0])  # no leg


def test_a_stalled_vehicle_is_shown_its_goal_turned_left_for_a_while():
    from sim_vehicles.avoider.drl import Detour

    detour = Detour(patience=0.85, length=0.5)
    here, waypoint = np.zeros(2), np.array([5.0, 0.0])
    shown = [detour.target(here, waypoint, waypoint, 0.1) for _ in range(10)]  # 1 s without progress
    np.testing.assert_allclose(shown[-2], waypoint)  # still patient
    turned = shown[-1]
    assert math.atan2(turned[1], turned[0]) == pytest.approx(math.radians(75)) and np.hypot(*turned) == pytest.approx(5.0)
    later = [detour.target(here, waypoint, waypoint, 0.1) for _ in range(6)]
    np.testing.assert_allclose(later[-1], waypoint)  # the detour lasts `length`, then the goal is shown again
    progressed = detour.target(np.array([1.0, 0.0]), waypoint, waypoint, 0.1)
    np.testing.assert_allclose(progressed, waypoint)
    assert detour.stalled == 0.0  # getting closer restarts the patience
    detour.stalled = 0.95
    detour.target(here, np.array([0.0, 9.0]), np.array([0.0, 9.0]), 0.1)
    assert detour.stalled == 0.0  # and so does a new waypoint


def test_encounter_cases_collide_when_flown_straight_and_repeat_by_seed():
    from sim_vehicles.avoider.selection import encounter_cases

    cases = encounter_cases(3, 4, seed=5)
    assert len(cases) == 4 and all(c.rows().shape == (3, 6) for c in cases)
    assert all(run_case(c, "straight", 0.05)["outcome"] == "collision" for c in cases)
    assert all(np.array_equal(a.rows(), b.rows()) for a, b in zip(cases, encounter_cases(3, 4, seed=5)))
    assert not np.array_equal(cases[0].rows(), encounter_cases(3, 1, seed=6)[0].rows())


def test_select_keeps_the_snapshot_that_flies_best(tmp_path):
    from sim_vehicles.avoider.drl import WEIGHTS

    torch.manual_seed(0)
    untrained = tmp_path / "iteration-00001.pt"
    torch.save(PolicyNetwork().state_dict(), untrained)
    cases = tmp_path / "validation.json"
    run = [sys.executable, "-m", "sim_vehicles", "avoider"]
    made = subprocess.run(run + ["cases", "--agents", "2", "--count", "3", "--seed", "1", "--out", str(cases)],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert made.returncode == 0 and len(load_cases(cases)) == 3
    best = tmp_path / "best.pt"
    shipped = WEIGHTS.with_suffix(".pt")
    result = subprocess.run(run + ["select", str(untrained), str(shipped), "--cases", str(cases), "--weights", str(best), "--json"],
                            capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    table = json.loads(result.stdout)
    assert [row["snapshot"] for row in table] == [str(shipped), str(untrained)]
    assert table[0]["failed"] <= table[1]["failed"] and table[0]["extra_s"] < table[1]["extra_s"]
    assert best.read_bytes() == shipped.read_bytes()
    assert best.with_suffix(".npz").read_bytes() == WEIGHTS.read_bytes()  # and the copy vehicles fly, without torch
    assert json.loads(best.with_suffix(".json").read_text())["scores"] == table
    missing = subprocess.run(run + ["select", str(tmp_path / "none.pt"), "--cases", str(cases)], capture_output=True, text=True,
                             cwd=ROOT, timeout=60)
    assert missing.returncode == 2 and "no such snapshot" in missing.stderr and "Traceback" not in missing.stderr


def test_a_detour_remembers_the_blocks_it_has_seen_until_the_waypoint_changes():
    from sim_vehicles.avoider.drl import Detour

    detour, block, other = Detour(), np.array([[0.0, 0.0, 2.0, 2.0]]), np.array([[5.0, 5.0, 6.0, 9.0]])
    waypoint = np.array([9.0, 0.0])
    detour.target(np.zeros(2), waypoint, waypoint, 0.1)
    np.testing.assert_array_equal(detour.remember(block), block)
    np.testing.assert_array_equal(detour.remember(np.zeros((0, 4))), block)  # out of sensing range: still there
    assert len(detour.remember(np.vstack([block, other]))) == 2  # seen twice, kept once
    detour.target(np.zeros(2), np.array([0.0, 9.0]), np.array([0.0, 9.0]), 0.1)
    assert len(detour.remember(np.zeros((0, 4)))) == 0  # a new waypoint: forgotten


def test_a_blocks_sides_are_walked_round_its_corners_from_the_closest_point():
    rect = np.array([0.0, 0.0, 4.0, 2.0])
    walked = along_boundary(np.array([1.0, 0.0]), rect, 1.5)  # on the bottom side, 1 m from the corner at the origin
    assert np.allclose(walked, [[2.5, 0.0], [0.0, 0.5]])  # anticlockwise along the bottom; clockwise round the corner, up the left
    assert np.allclose(along_boundary(np.array([4.0, 1.0]), rect, 1.5), [[3.5, 2.0], [3.5, 0.0]])  # round both right corners
    both = along_boundary(np.array([[1.0, 0.0], [2.0, 2.0]]), np.stack([rect, rect]), np.array([1.5, 0.5]))
    assert np.allclose(both, [[[2.5, 0.0], [0.0, 0.5]], [[1.5, 2.0], [2.5, 2.0]]])  # the top side is walked right to left


def test_wall_points_keep_to_the_sensing_range_and_to_blocks_in_sight():
    rects = np.array([[0.0, 0.0, 4.0, 2.0], [20.0, 0.0, 22.0, 2.0]])  # the second is out of range
    host = np.array([2.0, -1.0])
    assert np.allclose(sorted(wall_points(host, rects, 1.0, 8.0).tolist()), [[1.0, 0.0], [3.0, 0.0]])
    assert len(wall_points(host, rects, 3.0, 2.5)) == 0  # (5, 0) and (-1, 0) are beyond 2.5 m
    assert len(wall_points(np.array([1.0, 1.0]), rects, 1.0, 8.0)) == 0  # from inside a block, no side is seen


def test_a_policy_shown_the_blocks_sides_sees_in_flight_what_it_was_trained_on():
    """The training environment's batch view (``env.observe`` with wall points) is the view ``DrlPolicy.observe`` builds
    from a vehicle's observation of the same moment: the same rows, blocks' sides included."""
    state = weights.load(ROOT / "sim_vehicles/avoider/weights/policy-uav-alone.npz") | {"wall_points": np.array([1.0], np.float32)}
    policy = DrlPolicy(NumpyPolicy(state))
    env = MultiAgentEnv(8, 4, np.random.default_rng(3), uav_regime())
    sides = compared = 0
    for _ in range(20):
        host, others, counts = env.observe(True, None, 1.0)
        rect_points = env.rect_points()
        for e, i in np.ndindex(env.E, env.N):
            observation = env._observation(e, i, rect_points)
            h, o = policy.observe(observation, env.goal[e, i])
            assert np.allclose(h, host[e, i]) and len(o) == counts[e, i]
            assert np.allclose(np.sort(o, axis=0), np.sort(others[e, i, :counts[e, i]], axis=0))
            sides += len(o) - len(observation.neighbours)
            compared += 1
        env.step(np.full((env.E, env.N), 2))
    assert sides > 0 and compared == 20 * env.E * env.N  # blocks were in sight, and their sides in the view
    plain = env.observe(True)[1]
    assert plain.shape[2] == MAX_OTHERS and others.shape[2] == max_rows(True) > MAX_OTHERS


def test_the_wall_points_setting_travels_with_the_weights(tmp_path):
    net = PolicyNetwork(speed_normalised=True, decision_period=0.05, wall_points=0.5)
    torch.save(net.state_dict(), tmp_path / "w.pt")
    assert NumpyPolicy(weights.load(tmp_path / "w.pt")).wall_points == 0.5
    assert float(network_for(torch.load(tmp_path / "w.pt", weights_only=True)).wall_points) == 0.5
    assert NumpyPolicy(weights.load(ROOT / "sim_vehicles/avoider/weights/policy-uav.npz")).wall_points == 0  # older weights: none
