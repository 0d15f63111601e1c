"""The policy network of the paper's Figure 2 (GA3C-CADRL): an LSTM over the others, then FC layers.

The LSTM (hidden 64) reads the others' vectors farthest first; its state after the closest
one is concatenated with the host vector and fed through two fully connected layers of 256
(ReLU) to a softmax over the discrete actions and a value head. Inputs are scaled by fixed
constants. ``NumpyPolicy`` runs the same forward pass without torch for onboard decisions, in
float32 as torch does (a fifth faster than float64 with 10 neighbours).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.special import expit
from torch import nn

from sim_vehicles.avoider.observation import HOST_SIZE, OTHER_SIZE

HIDDEN = 64
WIDTH = 256
# (speed fraction of the preferred speed, heading change): GA3C-CADRL's 11 actions
ACTIONS = [(1.0, d) for d in (-math.pi / 6, -math.pi / 12, 0.0, math.pi / 12, math.pi / 6)] + \
          [(0.5, d) for d in (-math.pi / 6, 0.0, math.pi / 6)] + [(0.0, d) for d in (-math.pi / 6, 0.0, math.pi / 6)]
HOST_SCALE = np.array([10.0, math.pi, 1.0, 1.0], dtype=np.float32)
OTHER_SCALE = np.array([5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 5.0], dtype=np.float32)


class PolicyNetwork(nn.Module):
    def __init__(self, actions: int = len(ACTIONS)) -> None:
        super().__init__()
        self.lstm = nn.LSTM(OTHER_SIZE, HIDDEN, batch_first=True)
        self.body = nn.Sequential(nn.Linear(HIDDEN + HOST_SIZE, WIDTH), nn.ReLU(), nn.Linear(WIDTH, WIDTH), nn.ReLU())
        self.policy = nn.Linear(WIDTH, actions)
        self.value = nn.Linear(WIDTH, 1)

    def forward(self, host: torch.Tensor, others: torch.Tensor, counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """host (B, 4), others (B, K, 7) right-padded, counts (B,) -> (logits (B, A), value (B,))."""
        host = host / torch.as_tensor(HOST_SCALE)
        others = others / torch.as_tensor(OTHER_SCALE)
        batch = host.shape[0]
        summary = torch.zeros(batch, HIDDEN)
        if others.shape[1] > 0 and bool((counts > 0).any()):
            outputs, _ = self.lstm(others)
            index = (counts.clamp(min=1) - 1).long()
            last = outputs[torch.arange(batch), index]
            summary = torch.where((counts > 0)[:, None], last, summary)
        features = self.body(torch.cat([summary, host], dim=1))
        return self.policy(features), self.value(features).squeeze(-1)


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
