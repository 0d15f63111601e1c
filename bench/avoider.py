"""Avoider decision-time benchmark (issue: DRL avoider): our numpy forward pass against torch's.

The shipped policy network (LSTM over the neighbours, two FC layers) decides for one vehicle
with 0, 3 and 10 neighbours in view, one call per decision as on board; the same weights run
through torch (the peer a user would reach for) in the same run. Both must pick the same action.
The last column is the whole onboard decision of the `drl` avoider (conflict detection, which
here finds movers in conflict and hands over; observation, numpy policy, and the safety filter,
which here has to search for a safe command: the neighbours close in).

Run: python bench/avoider.py [--calls N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from sim_vehicles.avoider.base import Neighbour, Observation  # noqa: E402
from sim_vehicles.avoider.drl import WEIGHTS, load_policy, make_drl  # noqa: E402
from sim_vehicles.avoider.network import PolicyNetwork  # noqa: E402


def onboard_decision(policy, others: np.ndarray, calls: int) -> float:
    """Seconds per decision of the filtered avoider, the neighbours heading at the host."""
    avoider = make_drl(seed=0, policy=policy)
    neighbours = tuple(Neighbour(row[:2], -0.5 * row[:2], float(row[4])) for row in others)
    obs = Observation(np.zeros(2), np.zeros(2), 0.5, 1.0, 0.0, np.array([5.0, 0.0]), True, 0.1, neighbours)
    began = time.perf_counter()
    for _ in range(calls):
        avoider.decide(obs)  # dt = the decision period: every call decides
    return (time.perf_counter() - began) / calls


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ours = load_policy()
    net = PolicyNetwork()
    net.load_state_dict(torch.load(WEIGHTS, weights_only=True))
    net.eval()
    rng = np.random.default_rng(0)
    print(f"machine: {machine()}")
    print(f"{'neighbours':>10} {'numpy us':>9} {'torch us':>9} {'torch / numpy':>14} {'drl avoider us':>15}")
    for k in (0, 3, 10):
        host = np.array([5.0, 0.3, 1.0, 0.5])
        others = np.column_stack([rng.uniform(-4, 4, (k, 2)), rng.uniform(-1, 1, (k, 2)), rng.uniform(0.2, 0.8, (k, 3))]) if k else np.zeros((0, 7))
        began = time.perf_counter()
        for _ in range(args.calls):
            a = int(np.argmax(ours.logits(host, others)))
        t_np = (time.perf_counter() - began) / args.calls
        h = torch.as_tensor(host[None], dtype=torch.float32)
        o = torch.as_tensor(others[None] if k else np.zeros((1, 1, 7)), dtype=torch.float32)
        c = torch.tensor([k])
        with torch.no_grad():
            began = time.perf_counter()
            for _ in range(args.calls):
                b = int(torch.argmax(net(h, o, c)[0]))
            t_torch = (time.perf_counter() - began) / args.calls
        if a != b:
            raise SystemExit(f"numpy and torch disagree with {k} neighbours: {a} vs {b}")
        print(f"{k:>10} {t_np * 1e6:>9.1f} {t_torch * 1e6:>9.1f} {t_torch / t_np:>13.1f}x {onboard_decision(ours, others, args.calls) * 1e6:>15.1f}")
    print("target: at most 0.3 ms per vehicle per decision")


if __name__ == "__main__":
    main()
