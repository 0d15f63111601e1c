"""Training the avoider policy with PPO (an actor-critic method of the A3C family) on the CPU.

Rollouts of ``steps`` decisions from the vectorised environment, generalised advantage
estimation, clipped policy updates with an entropy bonus. A curriculum grows the number of
agents per case from 2-4 to up to 10. Seeded; a checkpoint (network, optimiser, iteration,
random state, history) is written every ``checkpoint_every`` iterations and training resumes
from it, with the network's weights of that iteration in ``snapshots/`` (PPO's progress is
noisy: ``select`` picks the best of them on validation cases); a CSV log and a training-curve
PNG are written beside it.

With ``course`` the learners fly as the ``drl`` avoider does (``env.MultiAgentEnv``'s course):
the steps the course steers are part of each agent's trajectory (their rewards and values
enter the advantages), but only the steps the policy decided are trained on.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sim_vehicles.avoider import weights
from sim_vehicles.avoider.course import ClearCourse
from sim_vehicles.avoider.env import MultiAgentEnv
from sim_vehicles.avoider.network import PolicyNetwork, load_checkpoint, load_parameters
from sim_vehicles.avoider.regime import Regime, regime_named


@dataclass
class TrainConfig:
    iterations: int = 400
    envs: int = 48
    steps: int = 96
    gamma: float = 0.97  # per 0.1 s of decisions (GA3C-CADRL's period); per step it is gamma ** (period / 0.1)
    lam: float = 0.95
    clip: float = 0.2
    entropy: float = 0.01
    lr: float = 3e-4
    epochs: int = 4
    minibatch: int = 4096
    seed: int = 0
    checkpoint_every: int = 10
    threads: int = 2
    warm_start: int = 0  # decisions of ORCA demonstrations per agent count for a supervised start (0: none)
    agents: tuple[int, int] | None = None  # a fixed range of agents per case instead of the curriculum (fine-tuning)
    course: bool = False  # train behind the conflict detection the drl avoider flies with
    collision_reward: float = -0.25  # GA3C-CADRL's
    regime: str = "ga3c"  # the vehicles trained for (``regime.REGIMES``); "uav" sees speed-normalised observations
    scenario: str | None = None  # the uav regime of this scenario's vehicles (default: our scenarios' UAVs)

    def vehicles(self) -> Regime:
        from planner.scenario import load_scenario

        return regime_named(self.regime, load_scenario(self.scenario) if self.scenario else None)


def agents_for(iteration: int, total: int, rng: np.random.Generator, fixed: tuple[int, int] | None = None) -> int:
    """The curriculum: 2-4 agents for the first third, then up to 10; or uniform over a `fixed` range."""
    if fixed is not None:
        return int(rng.integers(fixed[0], fixed[1] + 1))
    if iteration < total // 3:
        return int(rng.integers(2, 5))
    return int(rng.integers(2, 11))


def rollout(env: MultiAgentEnv, net: PolicyNetwork, steps: int) -> dict[str, np.ndarray]:
    hosts, others, counts, actions, logps, values, rewards, dones, masks, decided = [], [], [], [], [], [], [], [], [], []
    normalised = bool(net.speed_normalised)
    for _ in range(steps):
        steered = env.course_commands()
        host, other, count = env.observe(normalised)
        with torch.no_grad():
            logits, value = net(torch.as_tensor(host.reshape(-1, 4), dtype=torch.float32),
                                torch.as_tensor(other.reshape(-1, *other.shape[2:]), dtype=torch.float32),
                                torch.as_tensor(count.reshape(-1)))
            dist = torch.distributions.Categorical(logits=logits)
            action = dist.sample()
        reward, done, learner = env.step(action.numpy().reshape(env.E, env.N), steered)
        hosts.append(host)
        others.append(other)
        counts.append(count)
        actions.append(action.numpy().reshape(env.E, env.N))
        logps.append(dist.log_prob(action).numpy().reshape(env.E, env.N))
        values.append(value.numpy().reshape(env.E, env.N))
        rewards.append(reward)
        dones.append(done)
        masks.append(learner)
        decided.append(learner & ~steered[0])
    host, other, count = env.observe(normalised)
    with torch.no_grad():
        _, last = net(torch.as_tensor(host.reshape(-1, 4), dtype=torch.float32),
                      torch.as_tensor(other.reshape(-1, *other.shape[2:]), dtype=torch.float32), torch.as_tensor(count.reshape(-1)))
    return {
        "host": np.array(hosts), "others": np.array(others), "counts": np.array(counts), "actions": np.array(actions),
        "logp": np.array(logps), "values": np.array(values), "rewards": np.array(rewards), "dones": np.array(dones),
        "masks": np.array(masks), "decided": np.array(decided), "last_value": last.numpy().reshape(env.E, env.N),
    }


def advantages(batch: dict, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over each agent's steps; an agent's episode ends at its done flag (no bootstrap)."""
    rewards, values, dones, masks = batch["rewards"], batch["values"], batch["dones"], batch["masks"]
    T = len(rewards)
    adv = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1:])
    next_value = batch["last_value"]
    for t in reversed(range(T)):
        alive_next = (~dones[t]).astype(float)
        delta = rewards[t] + gamma * next_value * alive_next - values[t]
        running = np.where(masks[t], delta + gamma * lam * alive_next * running, 0.0)
        adv[t] = running
        next_value = np.where(masks[t], values[t], next_value)
    return adv, adv + values


def update(net: PolicyNetwork, optim: torch.optim.Optimizer, batch: dict, adv: np.ndarray, ret: np.ndarray,
           cfg: TrainConfig, rng: np.random.Generator) -> dict[str, float]:
    m = batch["masks"].reshape(-1)
    host = torch.as_tensor(batch["host"].reshape(-1, 4)[m], dtype=torch.float32)
    others = torch.as_tensor(batch["others"].reshape(-1, *batch["others"].shape[3:])[m], dtype=torch.float32)
    counts = torch.as_tensor(batch["counts"].reshape(-1)[m])
    actions = torch.as_tensor(batch["actions"].reshape(-1)[m])
    old_logp = torch.as_tensor(batch["logp"].reshape(-1)[m], dtype=torch.float32)
    decided = batch["decided"].reshape(-1)[m]
    if not decided.any():
        decided = np.ones_like(decided)
    a = adv.reshape(-1)[m]
    a = torch.as_tensor((a - a[decided].mean()) / (a[decided].std() + 1e-8), dtype=torch.float32)
    trained = torch.as_tensor(decided, dtype=torch.float32)  # the policy's own steps; the course's only teach the value
    r = torch.as_tensor(ret.reshape(-1)[m], dtype=torch.float32)
    n = len(actions)
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0}
    updates = 0
    for _ in range(cfg.epochs):
        order = rng.permutation(n)
        for start in range(0, n, cfg.minibatch):
            idx = torch.as_tensor(order[start:start + cfg.minibatch])
            logits, value = net(host[idx], others[idx], counts[idx])
            dist = torch.distributions.Categorical(logits=logits)
            ratio = torch.exp(dist.log_prob(actions[idx]) - old_logp[idx])
            surrogate = torch.min(ratio * a[idx], ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a[idx])
            weight = trained[idx] / trained[idx].sum().clamp(min=1.0)
            policy_loss = -(surrogate * weight).sum()
            value_loss = 0.5 * (value - r[idx]).pow(2).mean()
            entropy = (dist.entropy() * weight).sum()
            loss = policy_loss + value_loss - cfg.entropy * entropy
            optim.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 0.5)
            optim.step()
            stats["policy_loss"] += float(policy_loss.detach())
            stats["value_loss"] += float(value_loss.detach())
            stats["entropy"] += float(entropy.detach())
            updates += 1
    return {k: v / max(updates, 1) for k, v in stats.items()}


def save_weights(net: PolicyNetwork, path: Path, provenance: dict) -> None:
    weights.save({k: v.detach().numpy().copy() for k, v in net.state_dict().items()}, path)  # and the .npz the vehicles fly
    path.with_suffix(".json").write_text(json.dumps(provenance, indent=2))


def train(out: Path, cfg: TrainConfig, progress: bool = True, weights: Path | None = None, provenance: dict | None = None,
          init: Path | None = None) -> Path:
    """Train (or resume) into `out`: checkpoint.pt, log.csv, curve.png; returns the checkpoint path.

    `init` starts a new run from existing weights (fine-tuning at a third of the learning rate,
    no warm start); a checkpoint in `out` takes precedence over it.
    """
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.pt"
    torch.manual_seed(cfg.seed)
    regime = cfg.vehicles()
    net = PolicyNetwork(speed_normalised=regime.speed_normalised, decision_period=regime.decision_period)
    optim = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    start, history = 0, []
    if checkpoint.exists():
        state = torch.load(checkpoint, weights_only=True)  # tensors and plain data only, never code
        load_checkpoint(net, state["net"])
        optim.load_state_dict(state["optim"])
        start, history = state["iteration"], state["history"]
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
    if start == 0 and init is not None:
        load_parameters(net, torch.load(init, map_location="cpu", weights_only=True))
    elif start == 0 and cfg.warm_start > 0:
        if regime.name != "ga3c":
            raise ValueError("--warm-start imitates ORCA in GA3C-CADRL's regime only: start another regime from --init weights")
        from sim_vehicles.avoider.imitation import demonstrations, warm_start

        parts = [demonstrations(cfg.envs, n, cfg.warm_start, rng) for n in (2, 3, 4, 6, 8, 10)]
        data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        accuracy = warm_start(net, data, rng=rng)
        history.append({"iteration": 0, "agents": 0, "seconds": 0.0, "mean_reward": 0.0, "goal": 0.0, "collision": 0.0, "stuck": 0.0,
                        "policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "warm_start_accuracy": accuracy,
                        "demonstrations": len(data["labels"])})
        if progress:
            print(f"warm start on {len(data['labels'])} ORCA decisions: accuracy {accuracy:.2f}")
    if start == 0 and (init is not None or cfg.warm_start > 0):
        for group in optim.param_groups:  # fine-tune a policy that already flies (given or imitated) gently
            group["lr"] = cfg.lr / 3
    # gamma and lambda are per 0.1 s (GA3C-CADRL's decision period): the same horizon in seconds at any period
    gamma, lam = (x ** (regime.decision_period / 0.1) for x in (cfg.gamma, cfg.lam))
    bar = tqdm(range(start, cfg.iterations), initial=start, total=cfg.iterations, desc="training", disable=not progress)
    env = None
    for iteration in bar:
        began = time.time()
        if env is None or iteration % 5 == 0:  # a new number of agents every 5 iterations; episodes run on across rollouts
            env = MultiAgentEnv(cfg.envs, agents_for(iteration, cfg.iterations, rng, cfg.agents), rng, regime,
                                course=ClearCourse(turn_round_static=not regime.speed_normalised) if cfg.course else None,
                                collision_reward=cfg.collision_reward)
        env.outcomes = {"goal": 0, "collision": 0, "stuck": 0}
        batch = rollout(env, net, cfg.steps)
        adv, ret = advantages(batch, gamma, lam)
        stats = update(net, optim, batch, adv, ret, cfg, rng)
        ended = sum(env.outcomes.values())
        row = {"iteration": iteration + 1, "agents": env.N, "seconds": round(time.time() - began, 2),
               "mean_reward": float(batch["rewards"][batch["masks"]].mean()),
               **{k: (env.outcomes[k] / ended if ended else 0.0) for k in ("goal", "collision", "stuck")}, **stats,
               "policy_share": float(batch["decided"][batch["masks"]].mean()) if batch["masks"].any() else 0.0}
        history.append(row)
        bar.set_postfix(goal=f"{row['goal']:.2f}", collision=f"{row['collision']:.2f}", agents=env.N)
        if (iteration + 1) % cfg.checkpoint_every == 0 or iteration + 1 == cfg.iterations:
            torch.save({"net": net.state_dict(), "optim": optim.state_dict(), "iteration": iteration + 1, "history": history,
                        "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "config": asdict(cfg)}, checkpoint)
            (out / "snapshots").mkdir(exist_ok=True)
            torch.save(net.state_dict(), out / "snapshots" / f"iteration-{iteration + 1:05d}.pt")
            write_log(out, history)
    if weights is not None:
        save_weights(net, weights, {**(provenance or {}), "config": asdict(cfg), "iterations": cfg.iterations,
                                    "final": history[-1] if history else {}})
    return checkpoint


def write_log(out: Path, history: list[dict]) -> None:
    fields = list(dict.fromkeys(k for row in history for k in row))
    with open(out / "log.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)
    history = [h for h in history if h["iteration"] > 0]
    if not history:
        return
    from planner.plots import plt

    fig, ax = plt.subplots(figsize=(7, 4))
    it = [h["iteration"] for h in history]
    window = np.ones(10)
    def smooth(xs: list[float]) -> np.ndarray:  # a running mean of 10, narrower at the ends
        if len(xs) < len(window):
            return np.asarray(xs)
        return np.convolve(xs, window, mode="same") / np.convolve(np.ones(len(xs)), window, mode="same")
    for key, colour in (("goal", "tab:green"), ("collision", "tab:red"), ("stuck", "tab:orange")):
        ax.plot(it, smooth([h[key] for h in history]), color=colour, label=f"{key} rate (learners)")
    for before, after in zip(history, history[1:]):  # a log joined from several runs marks where each began
        if after.get("stage", 1) != before.get("stage", 1):
            ax.axvline(after["iteration"], color="grey", linestyle=":", linewidth=1)
            ax.text(after["iteration"], 0.02, f" stage {after['stage']}", color="grey", fontsize=8)
    ax.set_xlabel("iteration")
    ax.set_ylim(0, 1)
    ax.legend()
    ax.set_title("avoider training (PPO): outcome of finished learner episodes")
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=100)
    plt.close(fig)
