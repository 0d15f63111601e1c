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

from sim_vehicles.avoider.evaluate import evaluate, run_case
from sim_vehicles.avoider.regime import GA3C, STATIC, Case, Regime, sample_case

MIN_TRIP = 1.0  # m: shorter trips meet nothing


def encounter_cases(agents: int, count: int, seed: int, dt: float = 0.05, regime: Regime = GA3C) -> list[Case]:
    """`count` cases of `agents` in `regime` in which flying straight at the goals collides (in
    GA3C-CADRL's regime every agent runs the evaluated policy, static or not; in the others the
    movers and the still ones keep their kinds)."""
    rng = np.random.default_rng(seed)
    cases: list[Case] = []
    while len(cases) < count:
        case = sample_case(rng, agents, regime)
        moving = case.kind != STATIC if regime != GA3C else slice(None)  # GA3C-CADRL's kept no still agents
        if np.hypot(*(case.goal - case.start).T)[moving].min() < MIN_TRIP:
            continue
        rows = case.rows().round(4)
        case = Case(rows[:, 0:2], rows[:, 2:4], rows[:, 4], rows[:, 5], case.kind if regime != GA3C else np.zeros(agents, int),
                    case.rects.round(4))
        if run_case(case, "straight", dt)["outcome"] == "collision":
            cases.append(case)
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


def score(snapshot: Path, case_sets: list[list[Case]], dt: float = 0.05, sensing_range: float = 8.0, policy: str = "drl",
          jobs: int = 1) -> Score:
    """Fly `snapshot`'s weights as the ``drl`` avoider (or `policy`: ``drl-raw``) on every set of cases."""
    from sim_vehicles.avoider.drl import load_policy

    network = load_policy(snapshot)
    failed, extra, detail = 0, 0.0, []
    for cases in case_sets:
        run = evaluate(cases, policy, dt, network, sensing_range, jobs=jobs)
        lost = sum(r["outcome"] != "success" for r in run["results"])
        times = [e for r in run["results"] if r["outcome"] == "success" for e in r["extra"] if math.isfinite(e)]
        p = {f"p{q}": float(np.percentile(times, q)) if times else math.inf for q in (50, 75, 90)}
        failed += lost
        extra += sum(p.values()) / 3
        detail.append({"failed": lost, **{k: round(v, 3) for k, v in p.items()}})
    return Score(snapshot, failed, extra, tuple(detail))


def select(snapshots: list[Path], case_sets: list[list[Case]], dt: float = 0.05, progress=None, sensing_range: float = 8.0,
           policy: str = "drl", jobs: int = 1) -> list[Score]:
    """Every snapshot's score, best first."""
    scores = []
    for snapshot in snapshots:
        scores.append(score(snapshot, case_sets, dt, sensing_range, policy, jobs))
        if progress is not None:
            progress(scores[-1])
    return sorted(scores, key=lambda s: s.key)
