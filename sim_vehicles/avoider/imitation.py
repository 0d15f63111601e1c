"""Supervised warm start from ORCA demonstrations (as GA3C-CADRL warm-started from CADRL).

Agents of the training environment's cases are driven by ORCA (pyrvo); at every decision the
observation is recorded with the discrete action whose velocity (speed fraction x preferred
speed, at the current heading plus the turn) is closest to ORCA's. The policy head is then fitted
to those labels by cross-entropy; PPO takes over from there.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from sim_vehicles.avoider.env import LEARNER, STATIC, MultiAgentEnv
from sim_vehicles.avoider.inference import ACTION_SPEEDS, ACTION_TURNS
from sim_vehicles.avoider.network import PolicyNetwork


def _orca(env: MultiAgentEnv, e: int):
    import pyrvo

    sim = pyrvo.RVOSimulator(env.dt, env.sensing_range, 10, 2.0, 2.0, 0.5, 1.0)
    for i in range(env.N):
        sim.add_agent([float(env.position[e, i, 0]), float(env.position[e, i, 1])], env.sensing_range, 10, 2.0, 2.0,
                      float(env.radius[e, i]) * 1.1 + 0.05, float(env.speed[e, i]) if env.kind[e, i] != STATIC else 0.0)
    return sim


def nearest_action(velocity: np.ndarray, heading: np.ndarray, pref: np.ndarray, wanted: np.ndarray | None = None,
                   allowed: np.ndarray | None = None) -> np.ndarray:
    """(M,) indices of the actions closest to the (M, 2) target velocities. The three actions that stop have
    the same velocity; of them the one whose turn comes closest to `wanted` (the commanded heading; by default
    the target velocity's direction, or straight on for a zero one), so a vehicle that stops to turn left
    turns left. With `allowed` (M, A), the closest of the allowed actions, where a row allows any."""
    h = heading[:, None] + ACTION_TURNS[None, :]
    candidates = np.stack([ACTION_SPEEDS[None] * pref[:, None] * np.cos(h), ACTION_SPEEDS[None] * pref[:, None] * np.sin(h)], axis=-1)
    gap = np.hypot(*(candidates - velocity[:, None, :]).transpose(2, 0, 1))
    if wanted is None:
        wanted = np.where(np.hypot(velocity[:, 0], velocity[:, 1]) > 1e-9, np.arctan2(velocity[:, 1], velocity[:, 0]), heading)
    off = np.abs((h - wanted[:, None] + np.pi) % (2 * np.pi) - np.pi)
    cost = gap + 1e-6 * off  # the turn only breaks ties: gaps differ by far more than a micro-radian
    if allowed is not None:
        cost = np.where(allowed | ~allowed.any(axis=1, keepdims=True), cost, np.inf)
    return np.argmin(cost, axis=1)


def demonstrations(envs: int, agents: int, steps: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    env = MultiAgentEnv(envs, agents, rng)
    sims = [_orca(env, e) for e in range(envs)]
    case_ids = [env.goal[e].tobytes() for e in range(envs)]
    hosts, others, counts, labels = [], [], [], []
    for _ in range(steps):
        host, other, count = env.observe()
        learner = env.active & (env.kind == LEARNER)
        velocity = np.zeros((envs, agents, 2))
        for e in range(envs):
            key = env.goal[e].tobytes()
            if key != case_ids[e]:  # the environment moved on to a new case
                sims[e], case_ids[e] = _orca(env, e), key
            sim = sims[e]
            for i in range(agents):
                sim.set_agent_position(i, [float(env.position[e, i, 0]), float(env.position[e, i, 1])])
                gap = env.goal[e, i] - env.position[e, i]
                d = float(np.hypot(*gap))
                pref = np.zeros(2) if not env.active[e, i] or d < 1e-9 else gap / d * min(env.speed[e, i], d / env.dt)
                sim.set_agent_pref_velocity(i, [float(pref[0]), float(pref[1])])
            sim.do_step()
            for i in range(agents):
                v = sim.get_agent_velocity(i)
                velocity[e, i] = (v.x(), v.y()) if callable(getattr(v, "x", None)) else (v.x, v.y)
        action = nearest_action(velocity.reshape(-1, 2), env.heading.reshape(-1), env.speed.reshape(-1)).reshape(envs, agents)
        m = learner
        hosts.append(host[m])
        others.append(other[m])
        counts.append(count[m])
        labels.append(action[m])
        env.step(action)
    return {"host": np.concatenate(hosts), "others": np.concatenate(others), "counts": np.concatenate(counts),
            "labels": np.concatenate(labels)}


def unsafe_loss(logits: torch.Tensor, unsafe: torch.Tensor, temperature: float) -> torch.Tensor:
    """-log(1 - p) per decision, p the probability of its `unsafe` actions (B, A) in the softmax of logits /
    `temperature` (as the policy is drawn in flight); 0 where every action or none is unsafe (nothing to learn)."""
    scaled = logits / temperature
    safe = scaled.masked_fill(unsafe, float("-inf"))
    mixed = unsafe.any(dim=1) & ~unsafe.all(dim=1)
    loss = torch.logsumexp(scaled, dim=1) - torch.logsumexp(safe, dim=1)
    return torch.where(mixed, loss, torch.zeros_like(loss))


def warm_start(net: PolicyNetwork, data: dict[str, np.ndarray], epochs: int = 4, batch: int = 1024, lr: float = 1e-3,
               rng: np.random.Generator | None = None, unsafe_weight: float = 0.0, temperature: float = 0.25) -> float:
    """Fit the policy head to the demonstrated actions (each weighted by `data["weights"]`, if given), and with
    `unsafe_weight` keep its probability off the actions `data["unsafe"]` marks (``unsafe_loss``, at the
    `temperature` the policy is flown at); returns the final training accuracy."""
    rng = rng or np.random.default_rng(0)
    optim = torch.optim.Adam(net.parameters(), lr=lr)
    host = torch.as_tensor(data["host"], dtype=torch.float32)
    others = torch.as_tensor(data["others"], dtype=torch.float32)
    counts = torch.as_tensor(data["counts"])
    labels = torch.as_tensor(data["labels"])
    weights = torch.as_tensor(data["weights"], dtype=torch.float32) if "weights" in data else torch.ones(len(labels))
    unsafe = torch.as_tensor(data["unsafe"], dtype=torch.bool) if unsafe_weight and "unsafe" in data else None
    loss_fn = nn.CrossEntropyLoss(reduction="none")
    correct = 0
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(len(labels)))
        correct = 0
        for start in range(0, len(labels), batch):
            idx = order[start:start + batch]
            logits, _ = net(host[idx], others[idx], counts[idx])
            loss = (loss_fn(logits, labels[idx]) * weights[idx]).sum() / weights[idx].sum().clamp(min=1e-6)  # a batch may weigh 0
            if unsafe is not None:
                loss = loss + unsafe_weight * unsafe_loss(logits, unsafe[idx], temperature).mean()
            optim.zero_grad()
            loss.backward()
            optim.step()
            correct += int((logits.argmax(dim=1) == labels[idx]).sum())
    return correct / max(len(labels), 1)
