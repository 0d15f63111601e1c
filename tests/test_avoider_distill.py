"""Distilling the drl avoider into the bare policy (sim_vehicles.avoider.distill): labels, rounds, resuming."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest
import torch

from sim_vehicles.avoider.course import ClearCourse
from sim_vehicles.avoider import weights
from sim_vehicles.avoider.base import Neighbour, Observation
from sim_vehicles.avoider.distill import Teachers, action_velocities, labelled_steps, near_something, sampled, widened
from sim_vehicles.avoider.drl import LOOKAHEAD, load_policy
from sim_vehicles.avoider.env import LEARNER, MultiAgentEnv
from sim_vehicles.avoider.factory import make_avoider
from sim_vehicles.avoider.imitation import nearest_action, unsafe_loss
from sim_vehicles.avoider.inference import ACTIONS, GAP
from sim_vehicles.avoider.network import PolicyNetwork
from sim_vehicles.avoider.regime import uav_regime


def distill(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "distill", "--regime", "uav", "--quiet", *args],
                          capture_output=True, text=True, timeout=600)


def test_the_teacher_labels_the_encounters_and_a_tenth_of_the_rest():
    env = MultiAgentEnv(4, 4, np.random.default_rng(3), uav_regime())
    teachers = Teachers(env, seed=1)
    learners = conflicts = labelled = 0
    for _ in range(40):
        data = labelled_steps(env, teachers, None, 1)  # the teacher flies
        learner = env.active & (env.kind == LEARNER)
        learners += int(learner.sum())
        conflicts += int(teachers.conflict.sum())
        labelled += len(data["labels"])
        assert data["host"].shape == (len(data["labels"]), 4) and len(data["counts"]) == len(data["labels"])
    assert conflicts > 0  # the cases have encounters
    assert conflicts <= labelled < learners  # every encounter, and not every decision


def test_decisions_near_something_are_labelled_when_asked():
    """``--label-near``: every decision with something sensed within the gap is labelled, beside the encounters."""
    counts_of = {}
    for near in (0.0, 1.0):
        env = MultiAgentEnv(4, 4, np.random.default_rng(3), uav_regime())
        teachers, labelled, near_labels = Teachers(env, seed=1), 0, 0
        for _ in range(40):
            data = labelled_steps(env, teachers, None, 1, label_near=near)
            labelled += len(data["labels"])
            sensed = np.arange(data["others"].shape[1]) < data["counts"][:, None]
            near_labels += int((sensed & (data["others"][..., GAP] < 1.0)).any(axis=1).sum())
        counts_of[near] = labelled, near_labels
    assert counts_of[1.0][0] > counts_of[0.0][0]  # more decisions labelled
    assert counts_of[1.0][1] > counts_of[0.0][1]  # and the extra ones are near something


def test_labels_added_for_nearness_alone_carry_their_own_weight():
    env = MultiAgentEnv(4, 4, np.random.default_rng(3), uav_regime())
    teachers = Teachers(env, seed=1)
    data = [labelled_steps(env, teachers, None, 1, label_near=1.0, near_label_weight=0.0) for _ in range(40)]
    weights = np.concatenate([d["weights"] for d in data])
    others, counts = np.concatenate([d["others"] for d in data]), np.concatenate([d["counts"] for d in data])
    added = weights == 0
    assert added.any() and (~added).any()  # some labels are there for nearness alone, the others keep theirs
    assert near_something(others[added][None], counts[added][None], 1.0).all()


def test_near_something_reads_only_the_others_sensed():
    others = np.zeros((1, 2, 3, 7))
    others[..., GAP] = 5.0
    others[0, 0, 2, GAP] = 0.5  # the first learner has one 0.5 s away, the second one in a row beyond its count
    others[0, 1, 1, GAP] = 0.5
    counts = np.array([[3, 1]])
    assert near_something(others, counts, 1.0).tolist() == [[True, False]]
    assert near_something(others, counts, 0.4).tolist() == [[False, False]]


def test_the_teacher_draws_nothing_at_random():
    """Temperature 0 and no detour: what the student is taught depends on what it sees, not on a seed."""
    commands = []
    for seed in (1, 2):
        env = MultiAgentEnv(3, 4, np.random.default_rng(5), uav_regime())
        teachers = Teachers(env, seed=seed)
        for _ in range(30):
            learner, speed, heading = teachers.commands()
            commands.append((speed[learner].copy(), heading[learner].copy()))
            env.step(np.full((env.E, env.N), 2), (learner, speed, heading))
    half = len(commands) // 2
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(commands[:half], commands[half:]))


def test_rounds_are_checkpointed_resumed_and_their_snapshots_fly(tmp_path):
    out = tmp_path / "distill"
    first = distill("--rounds", "2", "--steps", "12", "--envs", "2", "--out", str(out))
    assert first.returncode == 0, first.stderr
    rows = list(csv.reader(open(out / "log.csv")))
    assert [r[0] for r in rows] == ["1", "2"] and int(rows[1][1]) > int(rows[0][1])  # every round's labels are kept
    again = distill("--rounds", "3", "--steps", "12", "--envs", "2", "--out", str(out))  # resumes at round 3
    assert again.returncode == 0, again.stderr
    rows = list(csv.reader(open(out / "log.csv")))
    assert [r[0] for r in rows] == ["1", "2", "3"] and int(rows[2][1]) > int(rows[1][1])
    policy = load_policy(out / "snapshots" / "round-03.pt")
    assert policy.speed_normalised and abs(policy.decision_period - 0.05) < 1e-6
    assert policy.logits(np.array([10.0, 0.1, 1.0, 0.12]), np.zeros((1, 7))).shape == (11,)
    assert not policy.detour and make_avoider("drl-raw", policy=policy).detour is None


def test_a_checkpoint_from_before_the_detour_setting_resumes(tmp_path):
    out = tmp_path / "distill"
    assert distill("--rounds", "1", "--steps", "8", "--envs", "2", "--out", str(out)).returncode == 0
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    del state["net"]["detour"]  # as a run begun before the setting wrote it
    torch.save(state, out / "checkpoint.pt")
    again = distill("--rounds", "2", "--steps", "8", "--envs", "2", "--out", str(out))
    assert again.returncode == 0, again.stderr
    assert [r[0] for r in csv.reader(open(out / "log.csv"))] == ["1", "2"]
    assert not load_policy(out / "snapshots" / "round-02.pt").detour


def test_weights_taught_with_the_detour_fly_drl_raw_with_it(tmp_path):
    out = tmp_path / "distill"
    run = distill("--detour", "--rounds", "1", "--steps", "8", "--envs", "2", "--out", str(out))
    assert run.returncode == 0, run.stderr
    taught = load_policy(out / "snapshots" / "round-01.pt")
    assert taught.detour and make_avoider("drl-raw", policy=taught).detour is not None
    numpy_copy = weights.save_numpy(weights.load(out / "snapshots" / "round-01.pt"), tmp_path / "taught.pt")
    assert load_policy(numpy_copy).detour  # the setting travels to the .npz the vehicles fly
    with_course = distill("--detour", "--course", "--out", str(tmp_path / "c"))
    assert with_course.returncode != 0 and "--detour and --course" in with_course.stderr and "Traceback" not in with_course.stderr


def test_bad_distill_options_are_refused_with_a_message(tmp_path):
    missing = distill("--init", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x"))
    assert missing.returncode != 0 and "no such weights file" in missing.stderr and "Traceback" not in missing.stderr
    zero = distill("--rounds", "0", "--out", str(tmp_path / "y"))
    assert zero.returncode != 0 and "at least 1" in zero.stderr and "Traceback" not in zero.stderr
    pad = distill("--teacher-pad", "-0.5", "--out", str(tmp_path / "z"))
    assert pad.returncode != 0 and "--teacher-pad -0.5" in pad.stderr and "Traceback" not in pad.stderr
    near = distill("--label-near", "-1", "--out", str(tmp_path / "w"))
    assert near.returncode != 0 and "--label-near -1" in near.stderr and "Traceback" not in near.stderr
    walls = distill("--wall-points", "-0.5", "--out", str(tmp_path / "v"))
    assert walls.returncode != 0 and "--wall-points -0.5" in walls.stderr and "Traceback" not in walls.stderr
    fit = distill("--fit-labels", "-5", "--out", str(tmp_path / "t"))
    assert fit.returncode != 0 and "--fit-labels -5" in fit.stderr and "Traceback" not in fit.stderr
    lr = distill("--lr", "0", "--out", str(tmp_path / "u"))
    assert lr.returncode != 0 and "--lr 0" in lr.stderr and "Traceback" not in lr.stderr


@pytest.mark.parametrize("student_first", [False, True])
def test_the_first_round_is_flown_by_the_teacher_unless_the_student_flies_first(tmp_path, monkeypatch, student_first):
    from sim_vehicles.avoider import distill as module
    from sim_vehicles.avoider.drl import ALONE_WEIGHTS

    flown_by = []
    real = module.labelled_steps

    def recording(env, teachers, student, *args, **kwargs):
        flown_by.append("teacher" if student is None else "student")
        return real(env, teachers, student, *args, **kwargs)

    monkeypatch.setattr(module, "labelled_steps", recording)
    cfg = module.DistillConfig(rounds=2, steps=4, envs=1, agents=(2,), student_first=student_first, lr=1e-4)
    module.distill(tmp_path / "d", uav_regime(), cfg, ALONE_WEIGHTS.with_suffix(".pt"), progress=lambda _: None)
    assert flown_by == (["student", "student"] if student_first else ["teacher", "student"])


def test_a_padded_teacher_keeps_clear_as_a_wider_vehicle_would():
    """``--teacher-pad``: every conflict of the vehicle's own radius is one of the padded teacher's, and the pad adds more."""
    env = MultiAgentEnv(4, 4, np.random.default_rng(3), uav_regime())
    plain, padded = Teachers(env, seed=1), Teachers(env, seed=1, pad=0.5)
    plain_conflicts = padded_conflicts = 0
    for _ in range(40):
        learner, speed, heading = plain.commands()
        padded.commands()
        assert not (plain.conflict & ~padded.conflict).any()
        plain_conflicts, padded_conflicts = plain_conflicts + int(plain.conflict.sum()), padded_conflicts + int(padded.conflict.sum())
        env.step(np.full((env.E, env.N), 2), (learner, speed, heading))
    assert padded_conflicts > plain_conflicts > 0


def test_a_stop_to_turn_is_labelled_with_the_turn_the_teacher_wants():
    heading, pref = np.zeros(3), np.full(3, 2.0)
    behind_left, behind_right = np.array([-1.0, 1.0]), np.array([-1.0, -1.0])  # beyond any moving action: stop
    labels = nearest_action(np.stack([behind_left, behind_right, np.zeros(2)]), heading, pref)
    assert [ACTIONS[k] for k in labels] == [(0.0, math.pi / 6), (0.0, -math.pi / 6), (0.0, 0.0)]
    wanted = nearest_action(np.zeros((1, 2)), heading[:1], pref[:1], np.array([1.0]))  # stopped, told to head 1 rad left
    assert ACTIONS[int(wanted[0])] == (0.0, math.pi / 6)


@pytest.mark.parametrize("kind", ["geometric", "actions"])
def test_a_student_behind_the_course_is_taught_only_the_encounters_by_a_course_teacher(kind):
    env = MultiAgentEnv(4, 4, np.random.default_rng(3), uav_regime(), course=ClearCourse(turn_round_static=False))
    teachers = Teachers(env, seed=1, kind=kind)
    student = PolicyNetwork(speed_normalised=True, decision_period=env.dt)
    conflicts = labelled = turned_round = 0
    for _ in range(40):
        data = labelled_steps(env, teachers, student, 1)  # the student flies behind the course
        conflicts += int(teachers.conflict.sum())
        labelled += len(data["labels"])
        turned_round += sum(a.inner.last == "course" for a in teachers._avoiders.values())
    assert conflicts > 0 and labelled == conflicts  # the encounters and nothing else
    assert turned_round > 0  # the teacher's course resolves encounters itself


def test_with_its_detour_the_teacher_names_the_goal_the_student_is_shown():
    env = MultiAgentEnv(2, 3, np.random.default_rng(7), uav_regime())
    teachers = Teachers(env, seed=1, detour=True)
    learner = teachers.commands()[0]
    gap, shown = env.goal - env.position, teachers.shown - env.position
    distance = np.hypot(*np.moveaxis(gap, -1, 0))
    # no detour yet: its own goal, or a far one LOOKAHEAD ahead on the line to it, as a vehicle is shown it
    np.testing.assert_allclose(np.hypot(*np.moveaxis(shown, -1, 0))[learner], np.minimum(distance, LOOKAHEAD)[learner])
    e, i = map(int, np.argwhere(learner)[0])
    detour = teachers._avoiders[e, i].inner.detour
    corner = env.position[e, i] + [2.0, -1.0]
    detour.via, detour.remaining = corner.copy(), 5.0  # as a stalled vehicle's way round leaves it
    labelled_steps(env, teachers, None, 1)
    np.testing.assert_allclose(teachers.shown[e, i], corner)
    host, _, _ = env.observe(True, teachers.shown)
    own, _, _ = env.observe(True)
    assert not np.allclose(host[e, i], own[e, i])  # the student sees the corner, not its goal


def test_a_padded_teacher_is_never_widened_into_what_it_is_near():
    """A pad wider than half the gap to the nearest thing shrinks to that half: the teacher never sees itself inside a
    wall the student is only near (there its filter has no clear command, and its labels turned into the wall)."""
    wall = Neighbour(np.array([0.0, -0.8]), np.zeros(2), 0.0, "static")  # 0.2 m below a 0.6 m UAV
    near = Observation(np.zeros(2), np.zeros(2), 0.6, 5.0, 0.0, np.array([20.0, 0.0]), True, 0.05, (wall,))
    assert widened(near, 0.4).radius == pytest.approx(0.7)  # half the 0.2 m gap
    far = replace(near, neighbours=(replace(wall, position=np.array([0.0, -3.0])),))
    assert widened(far, 0.4).radius == pytest.approx(1.0)  # the whole pad
    assert widened(replace(near, neighbours=()), 0.4).radius == pytest.approx(1.0)
    inside = replace(near, neighbours=(replace(wall, position=np.array([0.0, -0.5])),))
    assert widened(inside, 0.4).radius == pytest.approx(0.6)  # already touching: no pad


def test_the_actions_that_would_run_into_a_wall_are_marked_unsafe():
    """``--unsafe-weight``: of a 5 m/s UAV's actions 0.3 m short of a wall ahead, the ones that fly on into it are
    those its filter would not let stand, stopping and turning hard away are not; with nothing near, none is."""
    wall = np.array([[0.9, -5.0, 3.0, 5.0]])
    near = Observation(np.zeros(2), np.zeros(2), 0.6, 5.0, 0.0, np.array([20.0, 0.0]), True, 0.05,
                       (Neighbour(np.array([0.9, 0.0]), np.zeros(2), 0.0, "static"),), blocked_rects=wall)
    unsafe = ~make_avoider("drl").clear(near, action_velocities(near))
    by_action = dict(zip(ACTIONS, unsafe))
    assert by_action[(1.0, 0.0)] and by_action[(0.5, 0.0)]  # on into the wall
    assert not by_action[(0.0, 0.0)]  # stopping short of it
    open_air = replace(near, neighbours=(), blocked_rects=np.zeros((0, 4)))
    assert not (~make_avoider("drl").clear(open_air, action_velocities(open_air))).any()


def test_the_unsafe_loss_pulls_probability_off_the_unsafe_actions_only_where_there_is_a_choice():
    logits = torch.tensor([[3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 0.0]], requires_grad=True)
    unsafe = torch.tensor([[True, False, False], [True, True, True], [False, False, False], [True, False, False]])
    loss = unsafe_loss(logits, unsafe, temperature=0.25)
    assert loss[0] > 5.0 and loss[1] == 0.0 and loss[2] == 0.0  # all or none unsafe: nothing to learn
    assert 0.0 < loss[3] < 1e-4  # the probable action is safe: almost no loss
    loss.sum().backward()
    assert logits.grad[0, 0] > 0 and logits.grad[0, 1] < 0  # descending lowers the unsafe logit, raises the safe ones


def test_distilled_labels_keep_which_actions_were_unsafe(tmp_path):
    out = tmp_path / "distill"
    run = distill("--unsafe-weight", "2", "--rounds", "1", "--steps", "12", "--envs", "2", "--out", str(out))
    assert run.returncode == 0, run.stderr
    with np.load(out / "labels.npz") as labels:
        assert labels["unsafe"].shape == (len(labels["labels"]), len(ACTIONS))
    bad = distill("--unsafe-weight", "-1", "--out", str(tmp_path / "bad"))
    assert bad.returncode != 0 and "--unsafe-weight -1" in bad.stderr and "Traceback" not in bad.stderr


def test_teachers_mark_unsafe_actions_only_when_asked():
    marked = {}
    for mark in (False, True):
        env = MultiAgentEnv(4, 4, np.random.default_rng(3), uav_regime())
        teachers, count = Teachers(env, seed=1, mark_unsafe=mark), 0
        for _ in range(40):
            learner, speed, heading = teachers.commands()
            count += int(teachers.unsafe.sum())
            env.step(np.full((env.E, env.N), 2), (learner, speed, heading))
        marked[mark] = count
    assert marked[False] == 0 and marked[True] > 0


def test_a_student_shown_the_blocks_sides_is_taught_and_flies_with_them(tmp_path):
    out = tmp_path / "distill"
    run = distill("--wall-points", "1", "--rounds", "1", "--steps", "8", "--envs", "2", "--out", str(out))
    assert run.returncode == 0, run.stderr
    taught = load_policy(out / "snapshots" / "round-01.pt")
    assert taught.wall_points == 1.0  # flown with the view it was taught on
    with np.load(out / "labels.npz") as labels:
        assert labels["others"].shape[1] > 10  # the rows beyond GA3C-CADRL's ten: room for the sides


def test_a_label_the_filter_would_not_let_stand_becomes_the_nearest_one_it_would():
    """``--safe-labels``: a 6 degree turn rounds to straight on, and to the 15 degree turn where straight on is unsafe."""
    heading, pref = np.zeros(1), np.array([1.0])
    nudge = np.array([[math.cos(math.radians(6)), math.sin(math.radians(6))]])
    straight, left = ACTIONS.index((1.0, 0.0)), ACTIONS.index((1.0, math.pi / 12))
    assert nearest_action(nudge, heading, pref) == straight
    allowed = np.ones((1, len(ACTIONS)), dtype=bool)
    allowed[0, straight] = False
    assert nearest_action(nudge, heading, pref, allowed=allowed) == left
    assert nearest_action(nudge, heading, pref, allowed=np.zeros_like(allowed)) == straight  # none allowed: as without


def test_safe_labels_and_mistake_weights_follow_the_unsafe_marks():
    """With the unsafe marks, no label is an action the filter would not let stand where one it would exists, and the
    labels where the student flew such an action carry the mistake weight (an untrained student makes many)."""
    env = MultiAgentEnv(6, 6, np.random.default_rng(5), uav_regime())
    teachers = Teachers(env, seed=2, mark_unsafe=True)
    student = PolicyNetwork(speed_normalised=True, decision_period=0.05).eval()
    data = labelled_steps(env, teachers, student, 60, safe_labels=True, mistake_weight=7.0)
    rows = np.arange(len(data["labels"]))
    some_safe = ~data["unsafe"].all(axis=1)
    assert data["unsafe"].any() and not data["unsafe"][rows, data["labels"]][some_safe].any()
    with torch.no_grad():
        logits, _ = student(torch.as_tensor(data["host"], dtype=torch.float32), torch.as_tensor(data["others"], dtype=torch.float32),
                            torch.as_tensor(data["counts"]))
    mistaken = data["unsafe"][rows, logits.argmax(dim=1).numpy()]
    assert mistaken.any() and np.array_equal(data["weights"] == 7.0, mistaken)


def test_safe_labels_need_the_unsafe_marks(tmp_path):
    run = distill("--safe-labels", "--out", str(tmp_path / "s"))
    assert run.returncode != 0 and "--unsafe-weight" in run.stderr and "Traceback" not in run.stderr
    weight = distill("--unsafe-weight", "2", "--mistake-weight", "0", "--out", str(tmp_path / "m"))
    assert weight.returncode != 0 and "--mistake-weight 0" in weight.stderr and "Traceback" not in weight.stderr
    lighter = distill("--unsafe-weight", "2", "--mistake-weight", "0.5", "--out", str(tmp_path / "l"))  # would weigh nothing less
    assert lighter.returncode != 0 and "--mistake-weight 0.5" in lighter.stderr and "Traceback" not in lighter.stderr


def test_a_grown_student_is_taught_resumed_and_flown_at_its_size(tmp_path):
    out = tmp_path / "distill"
    run = distill("--hidden", "80", "--width", "288", "--rounds", "1", "--steps", "8", "--envs", "2", "--out", str(out))
    assert run.returncode == 0, run.stderr
    again = distill("--rounds", "2", "--steps", "8", "--envs", "2", "--out", str(out))  # resumes at its grown size
    assert again.returncode == 0, again.stderr
    taught = load_policy(out / "snapshots" / "round-02.pt")
    assert taught.w_hh.shape == (4 * 80, 80) and taught.layers[1][0].shape == (288, 288)
    assert taught.logits(np.array([10.0, 0.1, 1.0, 0.12]), np.zeros((2, 7))).shape == (len(ACTIONS),)
    smaller = distill("--hidden", "32", "--rounds", "1", "--out", str(tmp_path / "s"))
    assert smaller.returncode != 0 and "can only grow" in smaller.stderr and "Traceback" not in smaller.stderr


def test_a_sample_of_the_labels_keeps_each_decision_whole_and_in_order():
    data = {"labels": np.arange(10), "host": np.arange(40).reshape(10, 4), "unsafe": np.arange(10)[:, None] % 2 == np.arange(11)}
    drawn = sampled(data, 4, np.random.default_rng(3))
    assert len(drawn["labels"]) == 4 and len(set(drawn["labels"].tolist())) == 4  # without replacement
    assert np.all(np.diff(drawn["labels"]) > 0)
    assert np.array_equal(drawn["host"][:, 0], 4 * drawn["labels"])  # each row of every column belongs to its label
    assert np.array_equal(drawn["unsafe"], data["unsafe"][drawn["labels"]])
    assert sampled(data, 0, np.random.default_rng(3)) is data and sampled(data, 10, np.random.default_rng(3)) is data


@pytest.mark.parametrize("fit_labels", [0, 12])
def test_each_round_fits_on_as_many_labels_as_asked(tmp_path, monkeypatch, fit_labels):
    from sim_vehicles.avoider import distill as module
    from sim_vehicles.avoider.drl import ALONE_WEIGHTS

    fitted = []
    real = module.warm_start

    def recording(net, data, *args, **kwargs):
        fitted.append(len(data["labels"]))
        return real(net, data, *args, **kwargs)

    monkeypatch.setattr(module, "warm_start", recording)
    cfg = module.DistillConfig(rounds=3, steps=12, envs=2, agents=(3,), student_first=True, lr=1e-4, fit_labels=fit_labels)
    out = tmp_path / "d"
    module.distill(out, uav_regime(), cfg, ALONE_WEIGHTS.with_suffix(".pt"), progress=lambda _: None)
    totals = [int(r[1]) for r in csv.reader(open(out / "log.csv"))]
    assert totals[0] < totals[1] < totals[2] and totals[0] > 12  # every round's labels are still kept
    assert fitted == (totals if fit_labels == 0 else [12, 12, 12])
