"""Validation cases and model selection among training snapshots (beyond the paper).

PPO's progress on the tail of the extra time is noisy: on the shared 2-agent cases, one run's
p90 went 1.04 -> 0.91 -> 0.72 -> 1.48 s at iterations 0 / 110 / 190 / 360. So the weights
shipped are not simply the last ones: ``select`` flies every given snapshot as the ``drl``
avoider on validation cases and keeps the best. The validation cases come from our own
generator (``env.sample_case``, a seed of its own), kept only when flying straight at the goals
collides (every case is an encounter), so GA3C-CADRL's shared test cases stay unseen by the
selection. The score of a snapshot, lower is better: its failed cases (collisions and stuck)
first, then the mean of its extra time's p50, p75 and p90 over the cases it solved, summed
over the case files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_vehicles.avoider.env import sample_case
from sim_vehicles.avoider.evaluate import evaluate, run_case

MIN_TRIP = 1.0  # m: shorter trips meet nothing


def encounter_cases(agents: int, count: int, seed: int, dt: float = 0.05) -> list[np.ndarray]:
    """`count` cases of `agents` rows [start_x, start_y, goal_x, goal_y, pref_speed, radius] in which
    flying straight at the goals collides (every agent runs the evaluated policy, static or not)."""
    rng = np.random.default_rng(seed)
    cases: list[np.ndarray] = []
    while len(cases) < count:
        start, goal, speed, radius, _ = sample_case(rng, agents)
        if np.hypot(*(goal - start).T).min() < MIN_TRIP:
            continue
        rows = np.column_stack([start, goal, speed, radius]).round(4)
        if run_case(rows, "straight", dt)["outcome"] == "collision":
            cases.append(rows)
    return cases


@dataclass(frozen=True)
class Score:
    snapshot: Path
    failed: int  # cases not solved, over all case files
    extra: float  # sum over the case files of the mean of p50, p75 and p90 of the extra time (s)
    detail: tuple[dict, ...]  # per case file: failed, p50, p75, p90

    @property
    def key(self) -> tuple[int, float]:
        return self.failed, self.extra


def score(snapshot: Path, case_sets: list[list[np.ndarray]], dt: float = 0.05) -> Score:
    """Fly `snapshot`'s weights as the ``drl`` avoider on every set of cases."""
    from sim_vehicles.avoider.drl import load_policy

    network = load_policy(snapshot)
    failed, extra, detail = 0, 0.0, []
    for cases in case_sets:
        run = evaluate(cases, "drl", dt, network)
        lost = sum(r["outcome"] != "success" for r in run["results"])
        times = [e for r in run["results"] if r["outcome"] == "success" for e in r["extra"] if math.isfinite(e)]
        p = {f"p{q}": float(np.percentile(times, q)) if times else math.inf for q in (50, 75, 90)}
        failed += lost
        extra += sum(p.values()) / 3
        detail.append({"failed": lost, **{k: round(v, 3) for k, v in p.items()}})
    return Score(snapshot, failed, extra, tuple(detail))


def select(snapshots: list[Path], case_sets: list[list[np.ndarray]], dt: float = 0.05, progress=None) -> list[Score]:
    """Every snapshot's score, best first."""
    scores = []
    for snapshot in snapshots:
        scores.append(score(snapshot, case_sets, dt))
        if progress is not None:
            progress(scores[-1])
    return sorted(scores, key=lambda s: s.key)
