"""The policy network of the paper's Figure 2 (GA3C-CADRL) in torch, for training.

The LSTM (hidden 64) reads the others' vectors farthest first; its state after the closest
one is concatenated with the host vector and fed through two fully connected layers of 256
(ReLU) to a softmax over the discrete actions and a value head. Inputs are scaled by fixed
constants. Vehicles fly the same network without torch (``inference.NumpyPolicy``). How it was
trained (speed-normalised observations or not, its decision period, whether it was shown a detour's
goals, its nearness scale, how far round the blocks' sides it was shown, ``observation.max_rows``) travels in
its state as buffers.

Beyond GA3C-CADRL, a network built with a ``nearness`` scale reads one more number per other:
``inference.nearness`` of its gap, exp(-gap / scale), which resolves the last fractions of a second
before contact that the linear gap column does not. Weights without it load into such a network
with that input's weights zero, so it starts as the network it was.
"""

from __future__ import annotations

import functools

import torch
from torch import nn

from sim_vehicles.avoider.inference import ACTIONS, GAP, HIDDEN, HOST_SCALE, OTHER_SCALE, SETTINGS, WIDTH, stored_setting
from sim_vehicles.avoider.observation import HOST_SIZE, OTHER_SIZE


class PolicyNetwork(nn.Module):
    def __init__(self, actions: int = len(ACTIONS), speed_normalised: bool = False,
                 decision_period: float = SETTINGS["decision_period"], detour: bool = False, nearness: float = 0.0,
                 wall_points: float = 0.0) -> None:
        super().__init__()
        self.register_buffer("speed_normalised", torch.tensor([float(speed_normalised)]))
        self.register_buffer("decision_period", torch.tensor([float(decision_period)]))
        self.register_buffer("detour", torch.tensor([float(detour)]))
        self.register_buffer("nearness", torch.tensor([float(nearness)]))
        self.register_buffer("wall_points", torch.tensor([float(wall_points)]))
        self.lstm = nn.LSTM(OTHER_SIZE + (nearness > 0), HIDDEN, batch_first=True)
        self.body = nn.Sequential(nn.Linear(HIDDEN + HOST_SIZE, WIDTH), nn.ReLU(), nn.Linear(WIDTH, WIDTH), nn.ReLU())
        self.policy = nn.Linear(WIDTH, actions)
        self.value = nn.Linear(WIDTH, 1)

    def forward(self, host: torch.Tensor, others: torch.Tensor, counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """host (B, 4), others (B, K, 7) right-padded, counts (B,) -> (logits (B, A), value (B,))."""
        host = host / torch.as_tensor(HOST_SCALE)
        near = torch.exp(-others[..., GAP].clamp(min=0.0) / self.nearness)[..., None] if float(self.nearness) > 0 else None
        others = others / torch.as_tensor(OTHER_SCALE)
        if near is not None:  # inference.nearness: an input of its own, unscaled
            others = torch.cat([others, near], dim=-1)
        batch = host.shape[0]
        summary = torch.zeros(batch, HIDDEN)
        if others.shape[1] > 0 and bool((counts > 0).any()):
            outputs, _ = self.lstm(others)
            index = (counts.clamp(min=1) - 1).long()
            last = outputs[torch.arange(batch), index]
            summary = torch.where((counts > 0)[:, None], last, summary)
        features = self.body(torch.cat([summary, host], dim=1))
        return self.policy(features), self.value(features).squeeze(-1)


def load_checkpoint(net: PolicyNetwork, state: dict) -> None:
    """A training checkpoint's network, its settings with it, into `net`; a setting newer than the checkpoint
    (``detour``, say) keeps `net`'s value, so runs begun before it resume."""
    net.load_state_dict({k: v for k, v in net.state_dict().items() if k in SETTINGS} | state)


def network_for(state: dict) -> PolicyNetwork:
    """A network shaped and set as `state` (weights or a checkpoint's network) says, its parameters loaded."""
    setting = functools.partial(stored_setting, state)
    net = PolicyNetwork(speed_normalised=setting("speed_normalised") > 0.5, decision_period=setting("decision_period"),
                        detour=setting("detour") > 0.5, nearness=setting("nearness"), wall_points=setting("wall_points"))
    load_checkpoint(net, state)
    return net


def load_parameters(net: PolicyNetwork, state: dict) -> None:
    """Another network's learned parameters into `net`, keeping `net`'s settings (weights of any regime
    start a run of another). Weights that do not read the nearness input start a network that does with
    that input's weights zero: the same decisions until it learns to use it."""
    learned = {k: v for k, v in state.items() if k not in SETTINGS}
    key, width = "lstm.weight_ih_l0", net.lstm.input_size
    if key in learned and learned[key].shape[1] != width:
        if learned[key].shape[1] != OTHER_SIZE or width != OTHER_SIZE + 1:
            raise ValueError(f"not the avoider network's weights for this network ({key} reads {learned[key].shape[1]} "
                             f"numbers per other, the network {width}: build it with network_for)")
        learned[key] = torch.cat([learned[key], torch.zeros(learned[key].shape[0], 1)], dim=1)
    missing, unexpected = net.load_state_dict(learned, strict=False)
    if set(missing) - set(SETTINGS) or unexpected:
        raise ValueError(f"not the avoider network's weights (missing {missing}, unexpected {unexpected})")
