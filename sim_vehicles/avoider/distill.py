"""Distilling a teacher into the policy network (DAgger), beyond the paper.

The ``drl`` avoider (the policy behind conflict detection, inside its safety filter) is safe in
the UAV regime; the bare network is not. Here the bare network learns what the whole avoider
does: the agents of the training environment (``env.MultiAgentEnv``, the regime's cases) fly,
and at every decision of a learner the whole avoider, run on that learner's view as a vehicle
runs it, names its command; the network is fitted by cross-entropy (``imitation.warm_start``)
to the discrete action nearest to it. The teacher is what the student can learn: it draws no
random actions (temperature 0) and has no detour (whose memory the network cannot see). The
labels are the decisions whose straight course was in conflict, where avoiding happens, and a
tenth of the others (a network fitted to every decision learns mostly to fly straight on).

The network of ``drl`` itself (``--course``) is taught the same way behind the course it flies
behind: the course steers the student where its straight course is clear, and only the
decisions in conflict, the ones that network makes, are labelled. Its teacher (``--teacher
geometric``) is the ``drl`` avoider whose course turns round every conflict itself, movers too:
the smallest turn, left first, whose straight course at the preferred speed stays clear for the
course's horizon (a velocity obstacle search over the course's 13 turns). Flown as it is, that
teacher is faster than ORCA, but it is geometry, not the learned policy; distilled, the network
makes those decisions from what it sees. Its turns are from the line to the goal, the network's
from its heading, so its command is rounded to the nearest action; ``--teacher actions``
(``course.ActionCourse``) decides among the network's own actions instead (the clear one that makes
the most progress), so its labels are exactly what the network can do (the shipped ``drl`` network's
last stage).

A student imitates only roughly, and one that follows a teacher flying at the edge of its margins
runs into what the teacher just missed. ``--teacher-pad`` widens the teacher: it decides as a vehicle
that much larger would, so its labels keep that much more clearance than the student strictly needs;
closer to something than twice the pad, it is widened by half its gap (``widened``), so it never
decides as a vehicle already inside what the student is only near.

The teacher above has no detour because the student could not see its memory. ``--detour`` gives both
one: the teacher keeps the ``drl`` avoider's detour, run on the student's own flight, and the student is
shown the goal that detour shows (the corner of a way round the blocks it has committed to, or its
turned goal). So the commitment is in the student's input, where the network can learn it; its weights
say so (``PolicyNetwork.detour``), and ``drl-raw`` flies them with the detour.

A student that reads only the gap column cannot tell the last tenths of a second before contact apart
(``inference.nearness``); ``--nearness S`` gives it the nearness input at scale S, its weights for it
starting at zero, so the first round's student is the network it started from.

A label names one action; most of the others would do as well, and a few would run into something.
``--unsafe-weight W`` also marks, at every labelled decision, the actions the teacher's safety filter would
not let stand (``SafetyFilter.clear``, for the student's own radius), and adds W times -log(1 - p) to the
loss, p the probability the student puts on them as it is flown (``imitation.warm_start``): eleven answers
per decision instead of one, where the imitation errors that collide are made. Most of those errors are made
beside something the straight course clears (a slow UAV turning into the block it flies along), which the labels
above seldom include; ``--label-near T`` labels every decision with something within T seconds of flight too,
and ``--near-label-weight W`` weights the imitation of those labels (W = 0: they teach only which actions are unsafe).

Those slow UAVs see a block as its closest point alone, which looks the same beside a wall as beside a post: a turn
that clears a post runs into a wall. ``--wall-points S`` shows the student each block's sides too, the points of its
boundary S seconds of its flight either way round from the closest one (``observation.max_rows``); its weights say
so (``PolicyNetwork.wall_points``), and a vehicle flying them sees the same.

A teacher's command is rounded to the nearest of the network's actions, and a small turn rounds to flying straight
on: beside a block its course grazes, the drl avoider eases off by 6 degrees, the label said straight on, the unsafe
marks said straight on would touch the block, and a 1 m/s student flew straight into it (validation case 88 of
``cases --regime uav --agents 2 --count 500 --seed 9902``). ``--safe-labels`` labels the nearest action the filter would
let stand instead. ``--mistake-weight W`` weights at least W the labels where the student itself, as it flew, took an action
the filter would not let stand (an override's weight, if higher, stays): the states its own dangerous errors are made in (a 5 m/s student flew on at a wall its
teacher turned from, taking the teacher's turn one time in seven).

In the first round the teacher flies the learners (behaviour cloning); from then on the
student flies them and the teacher only labels what it meets (DAgger, Ross, Gordon and Bagnell
2011: the student is taught in the states its own mistakes lead to). An ``--init`` that already flies
well is taught in its own states from the first round (``--student-first``): the teacher's states of a
first round, fitted alone, pulled it back towards behaviour cloning before the later rounds could mend it. Every round's labels are
kept and the network refitted on all of them; a checkpoint, a snapshot and a log line follow
each round, so a stopped run loses at most one round and resumes where it stopped. Refitted on all of them, round k passes over
the first round's labels for the k-th time, and a network fitted again and again to the labels it has fits them ever closer and flies
worse (fitted on one run's labels and scored on another's, it did best after one or two passes); ``--fit-labels N`` fits each round on
N labels drawn from all rounds' instead, so a label is seen about as often in a late round as in an early one (DAgger's aggregate
kept, its passes bounded).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from sim_vehicles.avoider.base import Observation
from sim_vehicles.avoider.course import ActionCourse, ClearCourse
from sim_vehicles.avoider.drl import load_policy, make_drl, weights_for
from sim_vehicles.avoider.env import LEARNER, MultiAgentEnv
from sim_vehicles.avoider.imitation import nearest_action, warm_start
from sim_vehicles.avoider.inference import ACTION_SPEEDS, ACTION_TURNS, ACTIONS, GAP, NumpyPolicy, stored_setting
from sim_vehicles.avoider.network import PolicyNetwork, load_checkpoint, load_parameters, sizes
from sim_vehicles.avoider.regime import Regime
from sim_vehicles.avoider.safety import SafetyFilter


@dataclass(frozen=True)
class DistillConfig:
    rounds: int = 16
    steps: int = 300  # environment steps per round and agent count
    envs: int = 16
    agents: tuple[int, ...] = (2, 3, 4, 6, 8, 10)
    epochs: int = 3
    lr: float = 3e-4
    seed: int = 31
    threads: int = 1
    override_weight: float = 1.0  # weight of a label where the teacher's safety filter overrode its policy
    teacher: str = "drl"  # "drl": the drl avoider; "geometric" / "actions": its course resolving every conflict itself (make_teacher)
    course: bool = False  # the student flies behind the drl avoider's course and learns only the decisions in conflict
    teacher_pad: float = 0.0  # m added to the teacher's radius: it keeps that much more clearance than the student needs
    detour: bool = False  # the teacher keeps its detour, and the student is shown the detour's goal as the teacher is
    nearness: float = 0.0  # > 0: the student reads each other's nearness at this scale (s) too (network.PolicyNetwork)
    unsafe_weight: float = 0.0  # weight of the loss on the probability the student puts on actions its filter would not let stand
    label_near: float = 0.0  # > 0: every decision with something within this gap is labelled too (s of flight; m in GA3C's regime)
    near_label_weight: float = 1.0  # the weight of those labels' imitation term (0: they teach only the unsafe actions)
    wall_points: float = 0.0  # > 0: the student is shown the blocks' sides this many seconds of its flight round (observation)
    safe_labels: bool = False  # a label the teacher's filter would not let stand is the nearest action it would (with unsafe_weight)
    mistake_weight: float = 1.0  # least weight of a label where the student, as it flew, took an action the filter would not let stand
    student_first: bool = False  # the student flies from the first round (DAgger from the start: for an --init that flies well)
    hidden: int = 0  # > 0: the student's LSTM grown to this many units (network.grown); 0: as the --init's
    width: int = 0  # > 0: its fully connected layers grown to this width; 0: as the --init's
    fit_labels: int = 0  # > 0: each round fits on this many labels drawn from all rounds' so far (0: on all of them)


def make_teacher(kind: str, seed: int, policy: NumpyPolicy, sensing_range: float, detour: bool = False) -> SafetyFilter:
    """A teacher for one agent: the ``drl`` avoider without its detour, drawing no random actions; "geometric"
    is the same avoider whose course turns round every conflict itself, movers too (the smallest clear turn,
    left first, at the preferred speed: velocity obstacles), and leaves the policy only what it cannot clear;
    "actions" resolves a conflict with the clear action of the policy's own that makes the most progress
    (``course.ActionCourse``), then as "geometric". With `detour` it keeps the ``drl`` avoider's detour, whose goal
    the student is shown too (``Teachers.shown``)."""
    teacher = make_drl(seed=seed, policy=policy, sensing_range=sensing_range, temperature=0.0, detour=detour)
    if kind == "geometric":
        teacher.inner.course = ClearCourse(turn_round_movers=True)
    elif kind == "actions":
        teacher.inner.course = ActionCourse()
    return teacher


def action_velocities(observation: Observation) -> np.ndarray:
    """(A, 2): the velocity of each of the network's actions from where the vehicle heads now."""
    heading = observation.heading + ACTION_TURNS
    return np.column_stack([np.cos(heading), np.sin(heading)]) * (ACTION_SPEEDS * observation.max_speed)[:, None]


def widened(observation: Observation, pad: float) -> Observation:
    """`observation` as a vehicle `pad` wider sees it, but wider by no more than half its gap to the nearest thing it
    senses. Widened past that, the teacher sees itself inside a wall, where its filter has no clear command to keep:
    its labels there turned into the wall, and the student learned them (validation case 47 of 4 agents, seed 9998:
    0.17 m from a block, a 5 m/s student turned 30 degrees into it, as its teacher widened by 0.4 m did)."""
    n = observation.arrays
    if len(n.radius):
        nearest = float(np.min(np.sqrt(n.distance_sq) - n.radius)) - observation.radius
        pad = min(pad, max(nearest, 0.0) / 2)
    return replace(observation, radius=observation.radius + pad)


class Teachers:
    """One teacher (``make_teacher``) per agent slot of an environment, renewed with each new case; ``conflict``
    marks the learners whose straight course was in conflict at the last ``commands``, ``overridden`` those
    whose safety filter replaced the policy's command, ``shown`` the goal each was decided for (with `detour`, the
    detour's corner while it flies to one: the student sees the commitment its teacher remembers); with
    `mark_unsafe`, ``unsafe`` the actions of the student's own that the filter would not let stand."""

    def __init__(self, env: MultiAgentEnv, seed: int, kind: str = "drl", pad: float = 0.0, detour: bool = False,
                 mark_unsafe: bool = False) -> None:
        self.env, self.seed, self.kind, self.pad, self.detour, self.mark_unsafe = env, seed, kind, pad, detour, mark_unsafe
        self.policy = load_policy(weights_for(course=True))
        self._cases = [None] * env.E
        self._avoiders: dict[tuple[int, int], object] = {}
        self._clear_marks()

    def _clear_marks(self) -> None:
        env = self.env
        self.conflict = np.zeros((env.E, env.N), dtype=bool)
        self.overridden = np.zeros((env.E, env.N), dtype=bool)
        self.shown = env.goal.copy()
        self.unsafe = np.zeros((env.E, env.N, len(ACTIONS)), dtype=bool)

    def commands(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(learner mask, speed, heading), each (E, N): what the whole avoider commands every learner now."""
        env = self.env
        learner = env.active & (env.kind == LEARNER)
        speed, heading = np.zeros((env.E, env.N)), np.zeros((env.E, env.N))
        self._clear_marks()
        rect_points = env.rect_points()
        for e in range(env.E):
            case = env.goal[e].tobytes()
            if case != self._cases[e]:
                self._cases[e] = case
                for i in range(env.N):
                    self._avoiders[e, i] = make_teacher(self.kind, self.seed + 1000 * e + i, self.policy, env.sensing_range, self.detour)
        for e, i in zip(*np.nonzero(learner)):
            a = self._avoiders[e, i]
            conflicts, overrides = a.inner.conflicts, a.overrides
            observation = env._observation(e, i, rect_points)
            if self.mark_unsafe:  # as the student is, not padded
                self.unsafe[e, i] = ~a.clear(observation, action_velocities(observation))
            if self.pad:  # the teacher keeps clear as a wider vehicle would: room for the student's imitation errors
                observation = widened(observation, self.pad)
            command = a.decide(observation)
            self.conflict[e, i] = a.inner.conflicts > conflicts
            self.overridden[e, i] = a.overrides > overrides
            speed[e, i], heading[e, i] = command.speed, command.heading
            self.shown[e, i] = a.inner.shown
        return learner, speed, heading


def near_something(others: np.ndarray, counts: np.ndarray, gap: float) -> np.ndarray:
    """(E, N): whether any of the `counts` others each learner senses (others (E, N, k, 7) of ``env.observe``) is
    within `gap` (the observation's units: seconds of flight when speed-normalised)."""
    sensed = np.arange(others.shape[2]) < counts[..., None]
    return (sensed & (others[..., GAP] < gap)).any(axis=-1)


def labelled_steps(env: MultiAgentEnv, teachers: Teachers, student: PolicyNetwork | None, steps: int,
                   override_weight: float = 1.0, label_near: float = 0.0, near_label_weight: float = 1.0,
                   wall_points: float = 0.0, safe_labels: bool = False, mistake_weight: float = 1.0) -> dict[str, np.ndarray]:
    """`steps` of the environment: the teacher's label (and its weight: `override_weight` where the teacher's
    filter overrode its policy, else 1) for every learner's decision; the student flies (the most likely
    action) unless it is None, then the teacher does. With the environment's course the student flies behind
    it, as the ``drl`` avoider does, and only the decisions in conflict are labelled (the others are the course's).
    With `label_near` > 0, so is every decision with something within that gap (``near_something``), its label
    weighted `near_label_weight` where it is there for that alone. The student is shown the blocks' sides `wall_points`
    seconds round (``env.MultiAgentEnv.wall_points``) where that is > 0. With the teacher's unsafe marks, `safe_labels`
    makes each label the nearest action the filter would let stand (where one would), and the labels where the student's
    own action, as it flew, was one it would not weigh at least `mistake_weight`."""
    normalised = bool(student.speed_normalised) if student is not None else env.regime.speed_normalised
    data = []
    for _ in range(steps):
        learner, speed, heading = teachers.commands()  # first: with a detour it names the goal the student is shown
        host, other, count = env.observe(normalised, teachers.shown if teachers.detour else None, wall_points)
        velocity = np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=-1)
        allowed = ~teachers.unsafe.reshape(-1, len(ACTIONS)) if safe_labels and teachers.mark_unsafe else None
        label = nearest_action(velocity.reshape(-1, 2), env.heading.reshape(-1), env.speed.reshape(-1),
                               heading.reshape(-1), allowed).reshape(env.E, env.N)
        flown = None if student is None else _most_likely(student, host, other, count)
        rest = 0.0 if env.course is not None else 0.1
        keep = teachers.conflict | (env.rng.random(learner.shape) < rest)  # the encounters, and a tenth of the rest
        weight = np.where(teachers.overridden, override_weight, 1.0)
        if flown is not None and mistake_weight != 1.0:
            mistaken = np.take_along_axis(teachers.unsafe, flown[..., None], axis=-1)[..., 0]
            weight = np.where(mistaken, np.maximum(weight, mistake_weight), weight)
        if label_near > 0:
            near = near_something(other, count, label_near) & ~keep
            weight = np.where(near, near_label_weight, weight)
            keep |= near
        keep &= learner
        data.append({"host": host[keep], "others": other[keep], "counts": count[keep], "labels": label[keep], "weights": weight[keep],
                     "unsafe": teachers.unsafe[keep]})
        if student is None:
            env.step(label, (learner, speed, heading))
            continue
        env.step(flown, env.course_commands())  # steers nothing without a course
    return _merge(data)


def _most_likely(student: PolicyNetwork, host: np.ndarray, other: np.ndarray, count: np.ndarray) -> np.ndarray:
    """(E, N): the student's most likely action for every agent's view (``env.observe``), as it is flown in training."""
    with torch.no_grad():
        logits, _ = student(torch.as_tensor(host.reshape(-1, 4), dtype=torch.float32),
                            torch.as_tensor(other.reshape(-1, *other.shape[2:]), dtype=torch.float32),
                            torch.as_tensor(count.reshape(-1)))
    return logits.argmax(dim=1).numpy().reshape(host.shape[:2])


def sampled(data: dict[str, np.ndarray], count: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """`count` of the labelled decisions, drawn without replacement and kept in order; all of them where `count` is 0
    or not below their number."""
    total = len(data["labels"])
    if not 0 < count < total:
        return data
    keep = np.sort(rng.choice(total, count, replace=False))
    return {name: column[keep] for name, column in data.items()}


def _merge(data: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Labelled decisions of several batches as one, the others' rows padded to the widest batch's."""
    width = max(d["others"].shape[1] for d in data)
    return {"host": np.concatenate([d["host"] for d in data]),
            "others": np.concatenate([np.pad(d["others"], ((0, 0), (0, width - d["others"].shape[1]), (0, 0))) for d in data]),
            "counts": np.concatenate([d["counts"] for d in data]), "labels": np.concatenate([d["labels"] for d in data]),
            "weights": np.concatenate([d.get("weights", np.ones(len(d["labels"]))) for d in data]),
            "unsafe": np.concatenate([d.get("unsafe", np.zeros((len(d["labels"]), len(ACTIONS)), dtype=bool)) for d in data])}


def distill(out: Path, regime: Regime, cfg: DistillConfig, init: Path, progress=print) -> Path:
    """DAgger into `out`: after every round checkpoint.pt (the network, the round), labels.npz (every
    label so far), snapshots/round-NN.pt and a line of log.csv; resumes from checkpoint.pt."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    (out / "snapshots").mkdir(parents=True, exist_ok=True)
    checkpoint, labels = out / "checkpoint.pt", out / "labels.npz"
    initial = torch.load(init, map_location="cpu", weights_only=True)
    nearness = cfg.nearness or stored_setting(initial, "nearness")  # kept from weights that read it
    walls = cfg.wall_points or stored_setting(initial, "wall_points")  # and from weights shown the blocks' sides
    hidden, width = sizes(initial)
    if cfg.hidden < 0 or cfg.width < 0 or 0 < cfg.hidden < hidden or 0 < cfg.width < width:
        raise ValueError(f"--hidden {cfg.hidden} / --width {cfg.width}: the network can only grow from --init's {hidden} / {width}")
    state = torch.load(checkpoint, weights_only=True) if checkpoint.exists() else None  # tensors and plain data only, never code
    hidden, width = sizes(state["net"]) if state else (cfg.hidden or hidden, cfg.width or width)  # a run resumes at its size
    net = PolicyNetwork(speed_normalised=regime.speed_normalised, decision_period=regime.decision_period, detour=cfg.detour,
                        nearness=nearness, wall_points=walls, hidden=hidden, width=width)
    load_parameters(net, initial)
    done, data = 0, []
    if state:
        load_checkpoint(net, state["net"])
        done = state["round"]
        with np.load(labels) as stored:
            data = [{k: stored[k] for k in ("host", "others", "counts", "labels", "weights", "unsafe") if k in stored}]
    for round_ in range(done, cfg.rounds):
        began = time.time()
        rng = np.random.default_rng([cfg.seed, round_])
        for agents in cfg.agents:
            env = MultiAgentEnv(cfg.envs, agents, rng, regime, course=ClearCourse(turn_round_static=False) if cfg.course else None)
            teachers = Teachers(env, cfg.seed + round_, cfg.teacher, cfg.teacher_pad, cfg.detour, cfg.unsafe_weight > 0)
            student = None if round_ == 0 and not cfg.student_first else net.eval()
            data.append(labelled_steps(env, teachers, student, cfg.steps, override_weight=cfg.override_weight,
                                       label_near=cfg.label_near, near_label_weight=cfg.near_label_weight, wall_points=walls,
                                       safe_labels=cfg.safe_labels, mistake_weight=cfg.mistake_weight))
        data = [_merge(data)]
        net.train()
        accuracy = warm_start(net, sampled(data[0], cfg.fit_labels, rng), epochs=cfg.epochs, lr=cfg.lr, rng=rng,
                              unsafe_weight=cfg.unsafe_weight)
        np.savez(labels, **data[0])
        torch.save({"net": net.state_dict(), "round": round_ + 1}, checkpoint)
        torch.save(net.state_dict(), out / "snapshots" / f"round-{round_ + 1:02d}.pt")
        count = len(data[0]["labels"])
        with open(out / "log.csv", "a", newline="") as f:
            csv.writer(f).writerow([round_ + 1, count, round(accuracy, 4), round(time.time() - began, 1)])
        progress(f"round {round_ + 1} of {cfg.rounds}: {count} labelled decisions, training accuracy {accuracy:.3f}, "
                 f"{time.time() - began:.0f} s")
    return checkpoint
