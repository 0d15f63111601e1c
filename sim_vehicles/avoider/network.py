"""The policy network of the paper's Figure 2 (GA3C-CADRL) in torch, for training.

The LSTM (hidden 64; larger in a network ``grown`` from another) reads the others' vectors farthest first; its state after the closest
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
                 wall_points: float = 0.0, hidden: int = HIDDEN, width: int = WIDTH) -> None:
        super().__init__()
        self.hidden, self.width = hidden, width
        self.register_buffer("speed_normalised", torch.tensor([float(speed_normalised)]))
        self.register_buffer("decision_period", torch.tensor([float(decision_period)]))
        self.register_buffer("detour", torch.tensor([float(detour)]))
        self.register_buffer("nearness", torch.tensor([float(nearness)]))
        self.register_buffer("wall_points", torch.tensor([float(wall_points)]))
        self.lstm = nn.LSTM(OTHER_SIZE + (nearness > 0), hidden, batch_first=True)
        self.body = nn.Sequential(nn.Linear(hidden + HOST_SIZE, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.policy = nn.Linear(width, actions)
        self.value = nn.Linear(width, 1)

    def forward(self, host: torch.Tensor, others: torch.Tensor, counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """host (B, 4), others (B, K, 7) right-padded, counts (B,) -> (logits (B, A), value (B,))."""
        host = host / torch.as_tensor(HOST_SCALE)
        near = torch.exp(-others[..., GAP].clamp(min=0.0) / self.nearness)[..., None] if float(self.nearness) > 0 else None
        others = others / torch.as_tensor(OTHER_SCALE)
        if near is not None:  # inference.nearness: an input of its own, unscaled
            others = torch.cat([others, near], dim=-1)
        batch = host.shape[0]
        summary = torch.zeros(batch, self.hidden)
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
    hidden, width = sizes(state)
    net = PolicyNetwork(speed_normalised=setting("speed_normalised") > 0.5, decision_period=setting("decision_period"),
                        detour=setting("detour") > 0.5, nearness=setting("nearness"), wall_points=setting("wall_points"),
                        hidden=hidden, width=width)
    load_checkpoint(net, state)
    return net


def sizes(state: dict) -> tuple[int, int]:
    """(LSTM hidden size, fully connected width) of the network whose parameters `state` holds."""
    return int(state["lstm.weight_hh_l0"].shape[1]), int(state["body.0.weight"].shape[0])


def grown(state: dict, hidden: int, width: int, seed: int = 0) -> dict:
    """`state`'s parameters in a network with a larger LSTM (`hidden`) and wider layers (`width`) that decides exactly
    as it did (function-preserving widening, as Net2Net: Chen, Goodfellow and Shlens 2016). The new units start at
    PyTorch's own initial values, but nothing they compute reaches the old units or the outputs yet: the columns that
    read them are zero. Training then finds a use for them."""
    old_hidden, old_width = sizes(state)
    if hidden < old_hidden or width < old_width:
        raise ValueError(f"cannot grow a network of LSTM {old_hidden} and width {old_width} to {hidden} and {width}: only larger")
    with torch.random.fork_rng():  # the new units' draws leave the caller's random stream as it was
        torch.manual_seed(seed)
        fresh = PolicyNetwork(actions=state["policy.weight"].shape[0], nearness=1.0 if state["lstm.weight_ih_l0"].shape[1] > OTHER_SIZE else 0.0,
                              hidden=hidden, width=width).state_dict()
    out = {k: v for k, v in state.items() if k not in fresh or k in SETTINGS}
    H, h, W = hidden, old_hidden, old_width
    for name in ("lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0"):
        new = fresh[name].clone()
        for b in range(4):  # PyTorch's four gates, each a block of rows: the old units' rows first in each
            rows = slice(b * H, b * H + h)
            if name == "lstm.weight_hh_l0":
                new[rows] = 0.0  # the old units do not read the new ones
                new[rows, :h] = state[name][b * h:(b + 1) * h]
            else:
                new[rows] = state[name][b * h:(b + 1) * h]
        out[name] = new
    body0 = fresh["body.0.weight"].clone()
    body0[:W] = 0.0
    body0[:W, :h], body0[:W, H:] = state["body.0.weight"][:, :h], state["body.0.weight"][:, h:]  # the host's columns move
    out["body.0.weight"] = body0
    out["body.0.bias"] = torch.cat([state["body.0.bias"], fresh["body.0.bias"][W:]])
    body2 = fresh["body.2.weight"].clone()
    body2[:W, :W], body2[:W, W:] = state["body.2.weight"], 0.0
    out["body.2.weight"] = body2
    out["body.2.bias"] = torch.cat([state["body.2.bias"], fresh["body.2.bias"][W:]])
    for head in ("policy", "value"):
        weight = torch.zeros_like(fresh[f"{head}.weight"])
        weight[:, :W] = state[f"{head}.weight"]
        out[f"{head}.weight"], out[f"{head}.bias"] = weight, state[f"{head}.bias"].clone()
    return out


def load_parameters(net: PolicyNetwork, state: dict) -> None:
    """Another network's learned parameters into `net`, keeping `net`'s settings (weights of any regime
    start a run of another). Weights that do not read the nearness input start a network that does with
    that input's weights zero: the same decisions until it learns to use it."""
    learned = {k: v for k, v in state.items() if k not in SETTINGS}
    if "lstm.weight_hh_l0" in learned and "body.0.weight" in learned and sizes(learned) != (net.hidden, net.width):
        learned = grown(learned, net.hidden, net.width)  # a larger network, deciding as the smaller did
    key, width = "lstm.weight_ih_l0", net.lstm.input_size
    if key in learned and learned[key].shape[1] != width:
        if learned[key].shape[1] != OTHER_SIZE or width != OTHER_SIZE + 1:
            raise ValueError(f"not the avoider network's weights for this network ({key} reads {learned[key].shape[1]} "
                             f"numbers per other, the network {width}: build it with network_for)")
        learned[key] = torch.cat([learned[key], torch.zeros(learned[key].shape[0], 1)], dim=1)
    missing, unexpected = net.load_state_dict(learned, strict=False)
    if set(missing) - set(SETTINGS) or unexpected:
        raise ValueError(f"not the avoider network's weights (missing {missing}, unexpected {unexpected})")
