"""The onboard DRL avoider: the trained GA3C-CADRL-style policy, with the safety filter around it.

Every ``DECISION_PERIOD`` (0.1 s, the period it was trained at) the policy draws one of its 11
actions from its softmax at ``TEMPERATURE`` (the stochastic policy pi of paper III.C, sharpened;
each vehicle's draws are seeded, so runs repeat) given the GA3C-CADRL observation of the current waypoint and the
tracked neighbours (static obstacles and strong-wind boundaries among them, as zero-velocity
objects); the command is held in between. A far waypoint is shown LOOKAHEAD metres ahead on the
planned leg (``pursuit_target``), so the vehicle keeps to its path. The forward pass is plain numpy (``NumpyPolicy``).

Why a temperature: training keeps the softmax wide (its entropy bonus), and drawn at 1 a vehicle
with nothing near weaves 15 degrees either side of its line (it keeps straight in 37% of draws
9 m from its goal), which costs time. At 0.25 it keeps straight in about three draws of four;
at 0 (the most probable action) symmetric encounters deadlock more often. Chosen on cases of
our own generator (``env.sample_case``), not the shared test cases.
The weights ship in this package (``weights/policy.pt``, with the command and commit that made
them in ``weights/policy.json``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sim_vehicles.avoider.base import Command, Observation
from sim_vehicles.avoider.network import ACTIONS, NumpyPolicy
from sim_vehicles.avoider.observation import build
from sim_vehicles.avoider.safety import SafetyFilter

WEIGHTS = Path(__file__).resolve().parent / "weights" / "policy.pt"
DECISION_PERIOD = 0.1
TEMPERATURE = 0.25  # the softmax is drawn at logits / TEMPERATURE; 0 takes the most probable action
LOOKAHEAD = 10.0  # the policy was trained on goals up to ~20 m away: a farther waypoint is seen 10 m ahead on its leg


def pursuit_target(position: np.ndarray, leg_start: np.ndarray | None, waypoint: np.ndarray, lookahead: float = LOOKAHEAD) -> np.ndarray:
    """The goal the policy is shown for a far waypoint: ``lookahead`` metres ahead of the vehicle's
    foot on the leg (pure pursuit, so a vehicle pushed aside comes back to the planned path), or,
    with no leg, that far along the line to the waypoint."""
    if leg_start is not None:
        leg = waypoint - leg_start
        length = float(np.hypot(*leg))
        if length > 1e-9:
            along = float(np.clip(np.dot(position - leg_start, leg) / length, 0.0, length)) + lookahead
            return waypoint if along >= length else leg_start + leg * (along / length)
    gap = waypoint - position
    return position + gap * (lookahead / float(np.hypot(*gap)))


def load_policy(path: Path = WEIGHTS) -> NumpyPolicy:
    import torch

    if not path.exists():
        raise FileNotFoundError(f"no trained weights at {path}: run `sim-vehicles avoider train --weights {path}`")
    state = torch.load(path, map_location="cpu", weights_only=True)
    return NumpyPolicy({k: v.numpy() for k, v in state.items()})


class DrlPolicy:
    """The bare learned policy (no filter), as evaluated against the baselines."""

    name = "drl-raw"

    def __init__(self, policy: NumpyPolicy | None = None, sensing_range: float = 8.0, temperature: float = TEMPERATURE,
                 seed: int = 0) -> None:
        self.policy = policy or load_policy()
        self.sensing_range = sensing_range
        self.temperature = temperature
        self.rng = np.random.default_rng(seed)
        self._held: Command | None = None
        self._since = math.inf
        self.decision_seconds = 0.0
        self.decisions = 0

    def decide(self, observation: Observation) -> Command:
        self._since += observation.dt
        if self._held is not None and self._since < DECISION_PERIOD - 1e-9:
            return self._held
        import time

        began = time.perf_counter()
        n = observation.neighbours
        others_p = np.array([x.position for x in n]).reshape(-1, 2)
        others_v = np.array([x.velocity for x in n]).reshape(-1, 2)
        others_r = np.array([x.radius for x in n])
        target = observation.waypoint
        distance = float(np.hypot(*(target - observation.position)))
        if distance > LOOKAHEAD:
            target = pursuit_target(observation.position, observation.leg_start, target)
        host, others = build(observation.position, observation.heading, target, observation.max_speed,
                             observation.radius, others_p, others_v, others_r, self.sensing_range)
        logits = self.policy.logits(host, others)
        if self.temperature <= 0:
            choice = int(np.argmax(logits))
        else:
            cumulative = np.cumsum(np.exp((logits - logits.max()) / self.temperature))
            choice = min(int(np.searchsorted(cumulative, self.rng.random() * cumulative[-1], side="right")), len(logits) - 1)
        fraction, turn = ACTIONS[choice]
        speed = min(fraction * observation.max_speed, distance / observation.dt)
        self._held = Command(speed, observation.heading + turn)
        self._since = 0.0
        self.decision_seconds += time.perf_counter() - began
        self.decisions += 1
        return self._held


def make_drl(seed: int = 0) -> SafetyFilter:
    return SafetyFilter(DrlPolicy(seed=seed), name="drl")
