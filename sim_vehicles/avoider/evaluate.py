"""Evaluating avoiders on GA3C-CADRL-style case files (``sim-vehicles avoider eval``).

A case file holds ``{"cases": [[[start_x, start_y, goal_x, goal_y, pref_speed, radius], ...], ...]}``,
one row per agent. Every agent of a case runs the same policy at the control step ``dt``; an
agent that reaches its goal (within 0.2 m) stops there. A case succeeds when every agent
arrives without any collision before 8x the longest straight-line time; it is a collision if
two agents come closer than the sum of their radii, and stuck otherwise. Cases of the UAV
regime (``regime.sample_case``) may also give a row a seventh column, its kind (0: runs the
policy, 1: a non-cooperative mover flying straight at its goal, 2: standing still), and be
``{"agents": rows, "rects": [[x_min, y_min, x_max, y_max], ...]}`` with static rectangles that
an agent running the policy must not touch (it sees their closest points). There a case
succeeds when the agents running the policy arrive, and a collision needs one of them still
flying (movers are scripted: what they hit among the others is not the policy's doing). Policies: ``drl`` (the
trained policy behind conflict detection, with its detour and the safety filter), ``drl-raw`` (the
policy alone; "policy decides %" says how often `drl` left the decision to it, "in conflict %" how many of
the decisions whose straight course was in conflict the policy made and the filter let stand), ``safe`` (straight with the
filter), ``straight`` and ``orca`` (ORCA through pyrvo, all agents stepped jointly).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planner.geometry import boundary_points, rectangle_distance
from sim_vehicles.avoider.base import Neighbour, Observation
from sim_vehicles.avoider.factory import AvoiderSettings, make_avoider
from sim_vehicles.avoider.regime import GOAL_TOLERANCE, LEARNER, NONCOOPERATIVE, STATIC, Case

if TYPE_CHECKING:
    from sim_vehicles.avoider.inference import NumpyPolicy

SENSING_RANGE = AvoiderSettings.sensing_range  # the scenario default; `eval --scenario` takes a scenario's
POLICIES = ("drl", "drl-raw", "orca", "straight", "safe")  # what `run_case` can run


def load_cases(path: str | Path) -> list[Case]:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such case file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    cases = data.get("cases") if isinstance(data, dict) else None
    if not isinstance(cases, list) or not cases:
        raise ValueError(f"{path}: needs a non-empty list under 'cases'")
    out = []
    for i, case in enumerate(cases):
        try:
            out.append(case_from_json(case))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: case {i} {exc}") from None
    return out


def case_from_json(case: object) -> Case:
    """A case file's entry (rows, or {"agents": rows, "rects": rects}) as a checked ``Case``."""
    agents, rects = (case.get("agents"), case.get("rects", [])) if isinstance(case, dict) else (case, [])
    rows = np.asarray(agents, dtype=float)
    if rows.ndim != 2 or rows.shape[1] not in (6, 7) or len(rows) < 1 or np.any(rows[:, 4:6] <= 0) or not np.isfinite(rows).all():
        raise ValueError("must be rows of [start_x, start_y, goal_x, goal_y, pref_speed > 0, radius > 0(, kind)]")
    kind = rows[:, 6].astype(int) if rows.shape[1] == 7 else np.full(len(rows), LEARNER)
    if rows.shape[1] == 7 and (not np.isin(rows[:, 6], (LEARNER, NONCOOPERATIVE, STATIC)).all() or kind[0] != LEARNER):
        raise ValueError(f"kinds must be {LEARNER} (policy), {NONCOOPERATIVE} (mover) or {STATIC} (still), the first {LEARNER}")
    boxes = np.asarray(rects, dtype=float).reshape(-1, 4) if np.size(rects) else np.zeros((0, 4))
    if not np.isfinite(boxes).all() or (boxes[:, 2] <= boxes[:, 0]).any() or (boxes[:, 3] <= boxes[:, 1]).any():
        raise ValueError("rects must be [x_min, y_min, x_max, y_max] with x_min < x_max and y_min < y_max")
    return Case(rows[:, 0:2].copy(), rows[:, 2:4].copy(), rows[:, 4].copy(), rows[:, 5].copy(), kind, boxes)


def case_to_json(case: Case) -> list | dict:
    """A case as a case file's entry: plain rows for GA3C-CADRL's kind of case."""
    plain = (case.kind == LEARNER).all() and not len(case.rects)
    rows = case.rows() if plain else np.column_stack([case.rows(), case.kind])
    return rows.round(4).tolist() if plain else {"agents": rows.round(4).tolist(), "rects": case.rects.round(4).tolist()}


def as_case(case: Case | np.ndarray) -> Case:
    return case if isinstance(case, Case) else case_from_json(np.asarray(case))


def load_network(name: str, weights: str | Path | None = None, regime: str = "uav") -> "NumpyPolicy":
    """The learned network for ``drl`` or ``drl-raw``: from `weights`, else that policy's shipped weights of `regime`."""
    from sim_vehicles.avoider.drl import load_policy, weights_for

    return load_policy(Path(weights) if weights else weights_for(course=name == "drl", regime=regime))


DRAW_SEED_STRIDE = 1000  # agent i of draw seed S is seeded S * DRAW_SEED_STRIDE + i (a case has fewer agents)


def _avoiders(name: str, n: int, network: "NumpyPolicy | None", sensing_range: float, draw_seed: int = 0) -> list:
    """One avoider per agent, seeded by its index (and `draw_seed`: another draw of the same policies), as a vehicle
    of that sensing range builds it."""
    if name in ("drl", "drl-raw") and network is None:
        network = load_network(name)
    return [make_avoider(name, AvoiderSettings(sensing_range, seed=draw_seed * DRAW_SEED_STRIDE + i), network) for i in range(n)]


def run_case(case: Case | np.ndarray, policy: str, dt: float, network: "NumpyPolicy | None" = None,
             sensing_range: float = SENSING_RANGE, draw_seed: int = 0) -> dict:
    """Simulate one case (a ``Case`` or case-file rows); returns its outcome, each agent's arrival time and
    the decision time. `network` is the learned policy's network for drl and drl-raw (default: their
    shipped weights); each agent senses the others, and the rectangles' closest points, within `sensing_range`;
    `draw_seed` seeds the agents' random draws (the learned policy's softmax) differently."""
    case = as_case(case)
    n = len(case.start)
    position, goal, speed, radius, rects = case.start.copy(), case.goal.copy(), case.speed, case.radius, case.rects
    learner, mover = case.kind == LEARNER, case.kind == NONCOOPERATIVE
    straight = np.hypot(*(goal - position).T) / speed
    limit = 8 * max(float(straight[learner].max()), dt)
    velocity = np.zeros((n, 2))
    heading = np.arctan2(*(goal - position).T[::-1])
    arrived = np.where(case.kind == STATIC, 0.0, np.nan)
    decision, decisions = 0.0, 0
    orca = _orca_sim(case, dt, sensing_range) if policy == "orca" else None
    avoiders = None if orca is not None else _avoiders(policy, n, network, sensing_range, draw_seed)
    t = 0.0
    outcome = "stuck"
    filters = [a for i, a in enumerate(avoiders or []) if hasattr(a, "override_rate") and learner[i]]
    while t < limit:
        done = ~np.isnan(arrived)
        began = time.perf_counter()
        if orca is not None:
            new_velocity = _orca_step(orca, position, goal, speed, done, dt)
        else:
            new_velocity = np.zeros((n, 2))
            for i in np.flatnonzero(~done & learner):
                obs = _observation(i, position, velocity, radius, speed, heading, goal, rects, dt, sensing_range)
                cmd = avoiders[i].decide(obs)
                v = min(max(cmd.speed, 0.0), speed[i])
                heading[i] = cmd.heading
                new_velocity[i] = (v * math.cos(cmd.heading), v * math.sin(cmd.heading))
        decision += time.perf_counter() - began
        decisions += int((~done & learner).sum())
        new_velocity[mover] = _straight_at_goal(position[mover], goal[mover], speed[mover], dt)
        velocity = np.where(done[:, None], 0.0, new_velocity)
        position = position + velocity * dt
        t += dt
        if _collided(position, radius, rects, learner & ~done):
            outcome = "collision"
            break
        reach = np.isnan(arrived) & (np.hypot(*(goal - position).T) <= GOAL_TOLERANCE)
        arrived[reach] = t
        if not np.isnan(arrived[learner]).any():
            outcome = "success"
            break
    learned = [p for i, p in enumerate(getattr(a, "inner", a) for a in avoiders or []) if hasattr(p, "drawn") and learner[i]]
    extra = np.where(learner, arrived - straight, np.nan)
    return {"outcome": outcome, "extra": extra[learner].tolist(), "decision_s": decision, "decisions": decisions,
            "filter_overrides": sum(f.overrides for f in filters), "filter_decisions": sum(f.decisions for f in filters),
            "policy_drawn": sum(p.drawn for p in learned), "policy_decisions": sum(p.decisions for p in learned),
            "conflicts": sum(p.conflicts for p in learned), "policy_overridden": sum(f.overridden.get("policy", 0) for f in filters)}


def _observation(i: int, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, speed: np.ndarray, heading: np.ndarray,
                 goal: np.ndarray, rects: np.ndarray, dt: float, sensing_range: float) -> Observation:
    """Agent i's view: the others within sensing range, and the closest points of the rectangles within it."""
    others = [Neighbour(position[j], velocity[j], radius[j], "vehicle") for j in range(len(position))
              if j != i and math.dist(position[i], position[j]) - radius[j] <= sensing_range]
    near = rects[rectangle_distance(position[i], rects) <= sensing_range] if len(rects) else rects
    others += [Neighbour(q, np.zeros(2), 0.0, "static") for q in boundary_points(position[i], near, sensing_range)]
    return Observation(position[i], velocity[i], radius[i], speed[i], heading[i], goal[i], True, dt, tuple(others), blocked_rects=near)


def _straight_at_goal(position: np.ndarray, goal: np.ndarray, speed: np.ndarray, dt: float) -> np.ndarray:
    gap = goal - position
    distance = np.hypot(gap[:, 0], gap[:, 1])
    return gap * (np.minimum(speed, distance / dt) / np.maximum(distance, 1e-9))[:, None]


def _collided(position: np.ndarray, radius: np.ndarray, rects: np.ndarray, flying: np.ndarray) -> bool:
    """An agent still flying the policy (`flying`) overlaps another agent or touches a rectangle. Movers are
    scripted (through the rectangles too) and agents at their goals have stopped: what they run into
    among themselves is no failure of the policy."""
    gaps = np.hypot(*(position[:, None] - position[None]).transpose(2, 0, 1)) - (radius[:, None] + radius[None])
    np.fill_diagonal(gaps, np.inf)
    if ((gaps < 0) & (flying[:, None] | flying[None, :])).any():
        return True
    return bool(len(rects) and flying.any() and (rectangle_distance(position[flying], rects) < radius[flying, None]).any())


def _orca_sim(case: Case, dt: float, sensing_range: float):
    import pyrvo

    sim = pyrvo.RVOSimulator(dt, sensing_range, 10, 2.0, 2.0, 0.5, 1.0)
    for (x, y), v, r in zip(case.start, case.speed, case.radius):
        # a safety margin on the radius, as ORCA is usually run: agents that have arrived stop and do
        # not reciprocate, and the discrete step lets the others graze them
        sim.add_agent([float(x), float(y)], sensing_range, 10, 2.0, 2.0, float(r) * 1.1 + 0.05, float(v))
    for x0, y0, x1, y1 in case.rects:  # counter-clockwise, as RVO2 wants its obstacles
        sim.add_obstacle([[float(x0), float(y0)], [float(x1), float(y0)], [float(x1), float(y1)], [float(x0), float(y1)]])
    if len(case.rects):
        sim.process_obstacles()
    return sim


def _orca_step(sim, position: np.ndarray, goal: np.ndarray, speed: np.ndarray, done: np.ndarray, dt: float) -> np.ndarray:
    n = len(position)
    for i in range(n):
        sim.set_agent_position(i, [float(position[i][0]), float(position[i][1])])
        gap = goal[i] - position[i]
        d = float(np.hypot(*gap))
        pref = np.zeros(2) if done[i] or d < 1e-9 else gap / d * min(speed[i], d / dt)
        sim.set_agent_pref_velocity(i, [float(pref[0]), float(pref[1])])
    sim.do_step()
    out = np.zeros((n, 2))
    for i in range(n):
        v = sim.get_agent_velocity(i)
        out[i] = (v.x(), v.y()) if callable(getattr(v, "x", None)) else (v.x, v.y)
    return out


def evaluate(cases: list[Case | np.ndarray], policy: str, dt: float, network: "NumpyPolicy | None" = None,
             sensing_range: float = SENSING_RANGE, progress: bool = False, jobs: int = 1, draw_seed: int = 0) -> dict:
    """`policy` on every case; `jobs` processes share the cases (each case is simulated on its own, so the
    results are the same); `draw_seed` as ``run_case``."""
    from tqdm import tqdm

    one = functools.partial(run_case, policy=policy, dt=dt, network=network, sensing_range=sensing_range, draw_seed=draw_seed)
    with ProcessPoolExecutor(jobs) if jobs > 1 else contextlib.nullcontext() as pool:
        simulated = pool.map(one, cases, chunksize=4) if pool is not None else map(one, cases)
        results = list(tqdm(simulated, total=len(cases), desc=f"{policy:>8}", unit="case", disable=not progress))
    count = len(results)
    share = lambda k: 100.0 * sum(r["outcome"] == k for r in results) / count  # noqa: E731
    decisions = sum(r["decisions"] for r in results)
    return {
        "policy": policy, "cases": count, "agents": int(np.median([len(as_case(c).start) for c in cases])),
        "success_pct": share("success"), "collision_pct": share("collision"), "stuck_pct": share("stuck"),
        "decision_ms": 1e3 * sum(r["decision_s"] for r in results) / max(decisions, 1),
        "filter_override_pct": (100.0 * sum(r["filter_overrides"] for r in results) / checked
                                if (checked := sum(r["filter_decisions"] for r in results)) else None),
        "policy_pct": (100.0 * sum(r["policy_drawn"] for r in results) / asked
                       if (asked := sum(r["policy_decisions"] for r in results)) else None),
        # of the decisions in conflict (the straight course was not clear), those the policy made and the filter let stand
        "policy_conflict_pct": (100.0 * sum(r["policy_drawn"] - r["policy_overridden"] for r in results) / conflicts
                                if (conflicts := sum(r["conflicts"] for r in results)) else None),
        "results": results,
    }


def extra_time_percentiles(runs: list[dict]) -> dict[str, dict[str, float | None]]:
    """Extra time to goal (p50, p75, p90) over the cases that the evaluated policy (the first run)
    and ORCA, the reference, both solved; the other baselines (straight-to-goal solves few cases)
    over those of these cases that they solved too."""
    reference = runs[:1] + [r for r in runs[1:] if r["policy"] == "orca"]
    solved = [i for i in range(runs[0]["cases"]) if all(r["results"][i]["outcome"] == "success" for r in reference)]
    out = {}
    for r in runs:
        extra = [e for i in solved if r["results"][i]["outcome"] == "success" for e in r["results"][i]["extra"] if math.isfinite(e)]
        out[r["policy"]] = {f"p{q}": (round(float(np.percentile(extra, q)), 3) if extra else None) for q in (50, 75, 90)}
    return out


def evaluate_file(path: str | Path, policy: str, dt: float, limit: int | None = None, baselines: tuple[str, ...] = ("orca", "straight"),
                  per_case: bool = False, weights: str | Path | None = None, sensing_range: float = SENSING_RANGE,
                  progress: bool = False, jobs: int = 1, regime: str = "uav", draw_seed: int = 0) -> dict:
    """Evaluate `policy` and the baselines on a case file; `per_case` keeps every case's outcome and
    extra times; `weights` are the learned policy's for drl and drl-raw (default: the shipped ones of each);
    `progress` shows a bar per policy on stderr; `draw_seed` as ``run_case``."""
    cases = load_cases(path)[:limit]
    names = [policy] + [b for b in baselines if b != policy]
    if "orca" in names:
        _require_pyrvo()
    networks = {name: load_network(name, weights, regime) for name in names if name in ("drl", "drl-raw")}
    runs = [evaluate(cases, name, dt, networks.get(name), sensing_range, progress, jobs, draw_seed) for name in names]
    extra = extra_time_percentiles(runs)
    summary = []
    for r in runs:
        keep = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items() if k != "results"} | {"extra_time_s": extra[r["policy"]]}
        if per_case:
            keep["cases_detail"] = [{"outcome": c["outcome"], "extra_s": [round(e, 3) if math.isfinite(e) else None for e in c["extra"]]}
                                    for c in r["results"]]
        summary.append(keep)
    return {"file": str(path), "dt": dt, "sensing_range": sensing_range, "weights": str(weights) if weights else f"shipped ({regime})",
            "draw_seed": draw_seed, "policies": summary}


def _require_pyrvo() -> None:
    try:
        import pyrvo  # noqa: F401
    except ImportError:
        raise ValueError("the ORCA baseline needs pyrvo (pip install pyrvo), or leave it out with --baselines straight") from None


def format_metrics(metrics: dict) -> str:
    lines = [f"{metrics['file']} (dt = {metrics['dt']:g} s)",
             f"{'policy':>9} {'cases':>6} {'success %':>10} {'collision %':>12} {'stuck %':>8} {'extra p50/p75/p90 s':>22} "
             f"{'decision ms':>12} {'policy decides %':>17} {'in conflict %':>14} {'filter overrides %':>19}"]
    for p in metrics["policies"]:
        e = p["extra_time_s"]
        extra = "/".join("-" if e[k] is None else f"{e[k]:.2f}" for k in ("p50", "p75", "p90"))
        override = "-" if p["filter_override_pct"] is None else f"{p['filter_override_pct']:.1f}"
        drawn = "-" if p["policy_pct"] is None else f"{p['policy_pct']:.1f}"
        conflict = "-" if p.get("policy_conflict_pct") is None else f"{p['policy_conflict_pct']:.1f}"
        lines.append(f"{p['policy']:>9} {p['cases']:>6} {p['success_pct']:>10.1f} {p['collision_pct']:>12.1f} {p['stuck_pct']:>8.1f} "
                     f"{extra:>22} {p['decision_ms']:>12.3f} {drawn:>17} {conflict:>14} {override:>19}")
    return "\n".join(lines)
