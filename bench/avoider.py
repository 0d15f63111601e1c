"""Avoider decision-time benchmark (issue: DRL avoider): our numpy forward pass against torch's.

The shipped policy network (LSTM over the neighbours, two FC layers) decides for one vehicle
of our scenarios (0.6 m, 5 m/s, 20 Hz) with 0, 3 and 10 UAVs in view, one call per decision as on board; the same weights run
through torch (the peer a user would reach for) in the same run. Both must pick the same action.
The last columns are the whole onboard decision of the `drl` avoider on a fresh observation
each call, and how often its safety filter replaced the policy's command. With nothing in view
the conflict detection finds the course clear and the policy is not asked; with 3 and 10
neighbours heading at the host it finds movers in conflict and hands over to the policy
(observation, numpy forward pass, a draw), whose command the filter then checks and, at 10,
mostly replaces after searching its candidates. Each figure is the median of `--rounds` rounds.

Run: python bench/avoider.py [--calls N] [--rounds R]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, median_seconds  # noqa: E402

from sim_vehicles.avoider.base import NeighbourList, Observation  # noqa: E402
from sim_vehicles.avoider.drl import WEIGHTS, load_policy, make_drl  # noqa: E402
from sim_vehicles.avoider.network import PolicyNetwork, load_parameters  # noqa: E402


def onboard_decision(policy, others: np.ndarray, calls: int, rounds: int) -> tuple[float, float]:
    """Seconds per decision of the filtered avoider (the median of `rounds` rounds), the neighbours
    heading at the host, and the share of decisions its filter overrode.

    Each call gets a fresh observation with its neighbours as a vehicle's tracks give them (``NeighbourList``),
    as on board, so its neighbour arrays are built inside the decision."""
    avoider = make_drl(seed=0, policy=policy)
    positions, radii, kinds = others[:, :2].copy(), others[:, 4].copy(), ["vehicle"] * len(others)
    # a UAV of our scenarios (0.6 m, 5 m/s, 20 Hz: the shipped policy decides at every call) among UAVs closing in
    host = (np.zeros(2), np.zeros(2), 0.6, 5.0, 0.0, np.array([20.0, 0.0]), True, 0.05)

    def one_round() -> None:
        for _ in range(calls):
            avoider.decide(Observation(*host, NeighbourList(positions.copy(), -1.5 * positions, radii.copy(), kinds)))

    seconds, _ = median_seconds(one_round, rounds)
    return seconds / calls, avoider.override_rate


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--calls", type=int, default=1000, help="decisions per round")
    parser.add_argument("--rounds", type=int, default=5, help="rounds per measurement; the median round is reported")
    args = parser.parse_args()
    torch.set_num_threads(1)
    ours = load_policy()
    net = PolicyNetwork()
    load_parameters(net, torch.load(WEIGHTS.with_suffix(".pt"), weights_only=True))
    net.eval()
    rng = np.random.default_rng(0)
    print(f"machine: {machine()}")
    print(f"{'neighbours':>10} {'numpy us':>9} {'torch us':>9} {'torch / numpy':>14} {'drl avoider us':>15} {'filter overrides':>17}")
    for k in (0, 3, 10):
        host = np.array([5.0, 0.3, 1.0, 0.5])
        others = np.column_stack([rng.uniform(-6, 6, (k, 2)), rng.uniform(-5, 5, (k, 2)), np.full((k, 3), 0.6)]) if k else np.zeros((0, 7))
        h = torch.as_tensor(host[None], dtype=torch.float32)
        o = torch.as_tensor(others[None] if k else np.zeros((1, 1, 7)), dtype=torch.float32)
        c = torch.tensor([k])

        def numpy_pass() -> int:
            return int(np.argmax(ours.logits(host, others)))

        def torch_pass() -> int:
            with torch.no_grad():
                return int(torch.argmax(net(h, o, c)[0]))

        t_np, a = median_seconds(lambda: [numpy_pass() for _ in range(args.calls)][-1], args.rounds)
        t_torch, b = median_seconds(lambda: [torch_pass() for _ in range(args.calls)][-1], args.rounds)
        if a != b:
            raise SystemExit(f"numpy and torch disagree with {k} neighbours: {a} vs {b}")
        t_drl, overrides = onboard_decision(ours, others, args.calls, args.rounds)
        t_np, t_torch = t_np / args.calls, t_torch / args.calls
        print(f"{k:>10} {t_np * 1e6:>9.1f} {t_torch * 1e6:>9.1f} {t_torch / t_np:>13.1f}x {t_drl * 1e6:>15.1f} {100 * overrides:>16.0f}%")
    print("target: at most 0.3 ms per vehicle per decision (the drl avoider's whole decision)")


if __name__ == "__main__":
    main()
