"""The policy network's forward pass in plain numpy: what a vehicle runs on board (paper III.C, Figure 2).

The network (``network.PolicyNetwork``, trained with torch) is an LSTM (hidden 64, or as grown) over the
others' vectors, farthest first; its state after the closest one, with the host vector, goes
through two fully connected layers of 256 (ReLU) to a softmax over GA3C-CADRL's 11 actions.
Inputs are scaled by fixed constants. ``NumpyPolicy`` computes the same action logits without
torch, in float32 as torch does (numpy arrays, the pass compiled with numba as the planner's kernels are), from the weights as a dict of arrays (``weights.load``), so the
flight code never imports torch.
"""

from __future__ import annotations

import math

import numpy as np
import numba

HIDDEN = 64
WIDTH = 256
# (speed fraction of the preferred speed, heading change): GA3C-CADRL's 11 actions
ACTIONS = [(1.0, d) for d in (-math.pi / 6, -math.pi / 12, 0.0, math.pi / 12, math.pi / 6)] + \
          [(0.5, d) for d in (-math.pi / 6, 0.0, math.pi / 6)] + [(0.0, d) for d in (-math.pi / 6, 0.0, math.pi / 6)]
ACTION_SPEEDS = np.array([fraction for fraction, _ in ACTIONS])  # the same actions as arrays, one entry per action
ACTION_TURNS = np.array([turn for _, turn in ACTIONS])
HOST_SCALE = np.array([10.0, math.pi, 1.0, 1.0], dtype=np.float32)
OTHER_SCALE = np.array([5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 5.0], dtype=np.float32)
# how the network was trained, stored with its weights (absent from the first weights: GA3C-CADRL's regime)
SETTINGS = {"speed_normalised": 0.0, "decision_period": 0.1, "detour": 0.0, "nearness": 0.0, "wall_points": 0.0}
PARAMETERS = ("lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0", "body.0.weight", "body.0.bias",
              "body.2.weight", "body.2.bias", "policy.weight", "policy.bias", "value.weight", "value.bias")


def stored_setting(state: dict, name: str) -> float:
    """A setting (``SETTINGS``) as a weights file or checkpoint `state` stores it (arrays or torch tensors), or its
    default for weights that predate it."""
    return float(np.asarray(state.get(name, SETTINGS[name])).reshape(-1)[0])


GAP = 6  # the others' column of the gap (centre distance minus both radii; seconds, speed-normalised)


def nearness(gap: np.ndarray, scale: float) -> np.ndarray:
    """exp(-gap / scale), 1 at contact (``network.PolicyNetwork`` computes the same in torch): an input that tells
    a gap of 0.05 s from one of 0.2 s. The gap column alone, scaled to the sensing range, does not: at 5 m/s a block
    0.02 m away and one 1 m away differed by 0.04 in it, and the network flew on into both."""
    return np.exp(-np.maximum(gap, 0.0) / np.float32(scale)).astype(np.float32)


class NumpyPolicy:
    """The trained network's action logits without torch (onboard inference, one agent at a time)."""

    def __init__(self, state: dict[str, np.ndarray]) -> None:
        get = lambda k: np.asarray(state[k], dtype=np.float32)  # noqa: E731  (torch trains in float32 too)
        # PyTorch's gate order is input, forget, cell, output; reordered to input, forget, output,
        # cell so that one sigmoid covers the first three quarters
        H = get("lstm.weight_hh_l0").shape[1]  # HIDDEN, or a grown network's (network.grown)
        order = np.r_[0:2 * H, 3 * H:4 * H, 2 * H:3 * H]
        self.w_ih, self.w_hh = get("lstm.weight_ih_l0")[order], get("lstm.weight_hh_l0")[order]
        self.b = (get("lstm.bias_ih_l0") + get("lstm.bias_hh_l0"))[order]
        self.layers = [(get("body.0.weight"), get("body.0.bias")), (get("body.2.weight"), get("body.2.bias"))]
        self.w_pi, self.b_pi = get("policy.weight"), get("policy.bias")
        settings = {k: stored_setting(state, k) for k in SETTINGS}
        self.speed_normalised = settings["speed_normalised"] > 0.5  # it sees observation.in_seconds
        self.decision_period = settings["decision_period"]  # s: how often it was asked in training
        self.detour = settings["detour"] > 0.5  # taught with the detour's goals (``distill --detour``): drl-raw flies with it
        self.nearness = settings["nearness"]  # > 0: each other's row is read with its ``nearness`` (network.PolicyNetwork)
        self.wall_points = settings["wall_points"]  # > 0: shown the blocks' sides this many seconds of flight round (observation)
        self.scale = np.append(OTHER_SCALE, np.float32(1.0)) if self.nearness > 0 else OTHER_SCALE
        # compiled now, not at the first conflict in flight: from a cold cache that takes seconds, in which a
        # fleet at 50x sends no heartbeat and its station counts every vehicle lost
        drawn(self.logits(np.zeros(len(HOST_SCALE)), np.zeros((1, len(OTHER_SCALE)))), 1.0, 0.5)

    def logits(self, host: np.ndarray, others: np.ndarray) -> np.ndarray:
        (w1, b1), (w2, b2) = self.layers
        others = np.asarray(others, dtype=np.float32).reshape(-1, len(OTHER_SCALE))
        if self.nearness > 0:
            others = np.column_stack([others, nearness(others[:, GAP], self.nearness)])
        return _forward(np.ascontiguousarray(others) / self.scale,
                        np.asarray(host, dtype=np.float32) / HOST_SCALE, self.w_ih, self.b, self.w_hh, w1, b1, w2, b2, self.w_pi, self.b_pi)


@numba.njit(cache=True)
def drawn(logits: np.ndarray, temperature: float, uniform: float) -> int:
    """The action a draw `uniform` in [0, 1) picks from the softmax of `logits` at `temperature` (> 0): the first
    whose cumulative share exceeds it (compiled: a numpy expression per step cost more than the draw)."""
    top = logits.max()
    weights = np.exp((logits - top) / temperature)
    threshold = uniform * weights.sum()
    cumulative = 0.0
    for k in range(len(weights) - 1):
        cumulative += weights[k]
        if cumulative > threshold:
            return k
    return len(weights) - 1


@numba.njit(cache=True)
def _forward(others, host, w_ih, b, w_hh, w1, b1, w2, b2, w_pi, b_pi):
    """The whole forward pass, compiled (the recurrence is ten small steps and the layers three matrix-vector
    products, each too short for numpy's per-call cost): the LSTM's last hidden state, gates ordered input,
    forget, output, cell, then the two ReLU layers and the action logits. All in float32, as torch; tanh is
    taken as 2 sigmoid(2x) - 1, so each gate costs one expf (tanhf costs several times as much)."""
    H = w_hh.shape[1]
    h = np.zeros(H, dtype=np.float32)
    c = np.zeros(H, dtype=np.float32)
    one, two = np.float32(1.0), np.float32(2.0)
    inputs = np.dot(others, w_ih.T)  # every step's input term in one product
    for t in range(others.shape[0]):
        gates = inputs[t] + b
        if t:  # h = 0 before the first step
            gates += np.dot(w_hh, h)
        for k in range(H):
            i = one / (one + np.exp(-gates[k]))
            f = one / (one + np.exp(-gates[H + k]))
            o = one / (one + np.exp(-gates[2 * H + k]))
            g = two / (one + np.exp(-two * gates[3 * H + k])) - one
            c[k] = f * c[k] + i * g
            h[k] = o * (two / (one + np.exp(-two * c[k])) - one)
    z = np.concatenate((h, host))
    z = np.maximum(np.dot(w1, z) + b1, np.float32(0.0))
    z = np.maximum(np.dot(w2, z) + b2, np.float32(0.0))
    return np.dot(w_pi, z) + b_pi
