"""The policy network's forward pass in plain numpy: what a vehicle runs on board (paper III.C, Figure 2).

The network (``network.PolicyNetwork``, trained with torch) is an LSTM (hidden 64) over the
others' vectors, farthest first; its state after the closest one, with the host vector, goes
through two fully connected layers of 256 (ReLU) to a softmax over GA3C-CADRL's 11 actions.
Inputs are scaled by fixed constants. ``NumpyPolicy`` computes the same action logits without
torch, in float32 as torch does, from the weights as a dict of arrays (``weights.load``), so the
flight code never imports torch.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import expit

HIDDEN = 64
WIDTH = 256
# (speed fraction of the preferred speed, heading change): GA3C-CADRL's 11 actions
ACTIONS = [(1.0, d) for d in (-math.pi / 6, -math.pi / 12, 0.0, math.pi / 12, math.pi / 6)] + \
          [(0.5, d) for d in (-math.pi / 6, 0.0, math.pi / 6)] + [(0.0, d) for d in (-math.pi / 6, 0.0, math.pi / 6)]
HOST_SCALE = np.array([10.0, math.pi, 1.0, 1.0], dtype=np.float32)
OTHER_SCALE = np.array([5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 5.0], dtype=np.float32)
# how the network was trained, stored with its weights (absent from the first weights: GA3C-CADRL's regime)
SETTINGS = {"speed_normalised": 0.0, "decision_period": 0.1}
PARAMETERS = ("lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0", "body.0.weight", "body.0.bias",
              "body.2.weight", "body.2.bias", "policy.weight", "policy.bias", "value.weight", "value.bias")


class NumpyPolicy:
    """The trained network's action logits without torch (onboard inference, one agent at a time)."""

    def __init__(self, state: dict[str, np.ndarray]) -> None:
        get = lambda k: np.asarray(state[k], dtype=np.float32)  # noqa: E731  (torch trains in float32 too)
        # PyTorch's gate order is input, forget, cell, output; reordered to input, forget, output,
        # cell so that one sigmoid covers the first three quarters
        H = HIDDEN
        order = np.r_[0:2 * H, 3 * H:4 * H, 2 * H:3 * H]
        self.w_ih, self.w_hh = get("lstm.weight_ih_l0")[order], get("lstm.weight_hh_l0")[order]
        self.b = (get("lstm.bias_ih_l0") + get("lstm.bias_hh_l0"))[order]
        self.layers = [(get("body.0.weight"), get("body.0.bias")), (get("body.2.weight"), get("body.2.bias"))]
        self.w_pi, self.b_pi = get("policy.weight"), get("policy.bias")
        settings = {k: float(np.asarray(state.get(k, v)).reshape(-1)[0]) for k, v in SETTINGS.items()}
        self.speed_normalised = settings["speed_normalised"] > 0.5  # it sees observation.in_seconds
        self.decision_period = settings["decision_period"]  # s: how often it was asked in training

    def logits(self, host: np.ndarray, others: np.ndarray) -> np.ndarray:
        H = HIDDEN
        h = np.zeros(H, dtype=np.float32)
        inputs = (others.astype(np.float32) / OTHER_SCALE) @ self.w_ih.T + self.b  # every step's input term at once
        if len(inputs):  # the first step starts from h = c = 0: no recurrent term, no forget gate
            sig = expit(inputs[0, :3 * H])
            c = sig[:H] * np.tanh(inputs[0, 3 * H:])
            h = sig[2 * H:] * np.tanh(c)
        for x in inputs[1:]:
            gates = x + self.w_hh @ h
            sig = expit(gates[:3 * H])
            c = sig[H:2 * H] * c + sig[:H] * np.tanh(gates[3 * H:])
            h = sig[2 * H:] * np.tanh(c)
        z = np.concatenate([h, host.astype(np.float32) / HOST_SCALE])
        for w, b in self.layers:
            z = np.maximum(w @ z + b, 0.0)
        return self.w_pi @ z + self.b_pi
