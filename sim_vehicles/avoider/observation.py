"""The GA3C-CADRL observation (paper III.C; Everett, Chen and How, IROS 2018), in the host's goal frame.

The x axis points from the host to its current waypoint. The host is
    [distance to the waypoint, heading relative to it, preferred speed, radius]
and each other object within sensing range is
    [relative position (2), its velocity (2), its radius, combined radius, gap]
with gap = centre distance minus both radii. The others are ordered farthest first, closest
last (as GA3C-CADRL's released policy feeds its LSTM), at most ``MAX_OTHERS`` of them.

Beyond GA3C-CADRL, ``in_seconds`` gives the same observation speed-normalised: every length
and velocity divided by the host's preferred speed, so distances are seconds of flight and a
5 m/s UAV's encounter looks like a 1 m/s agent's (the point-mass kinematics of eq. 2 are the
same under that scaling at a fixed decision period). A policy trained so flies any speed.
"""

from __future__ import annotations

import math

import numpy as np

HOST_SIZE = 4
OTHER_SIZE = 7
MAX_OTHERS = 10


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """An angle (or an array of them) in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def build(
    position: np.ndarray, heading: float, goal: np.ndarray, pref_speed: float, radius: float,
    others_p: np.ndarray, others_v: np.ndarray, others_r: np.ndarray, sensing_range: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One host's (host vector, others matrix (k, 7)), k <= MAX_OTHERS."""
    to_goal = goal - position
    angle = math.atan2(to_goal[1], to_goal[0])
    c, s = math.cos(angle), math.sin(angle)
    host = np.array([math.hypot(to_goal[0], to_goal[1]), wrap(heading - angle), pref_speed, radius])
    if len(others_p) == 0:
        return host, np.zeros((0, OTHER_SIZE))
    rel = others_p - position
    dist = np.hypot(rel[:, 0], rel[:, 1])
    order = np.argsort(-dist, kind="stable")  # farthest first
    order = order[dist[order] - others_r[order] <= sensing_range][-MAX_OTHERS:]  # in range, the closest MAX_OTHERS
    to_goal_frame = np.array([[c, -s], [s, c]])
    rows = np.empty((len(order), OTHER_SIZE))
    np.matmul(rel[order], to_goal_frame, out=rows[:, 0:2])
    np.matmul(others_v[order], to_goal_frame, out=rows[:, 2:4])
    rows[:, 4] = others_r[order]
    np.add(rows[:, 4], radius, out=rows[:, 5])  # combined radius
    np.subtract(dist[order], rows[:, 5], out=rows[:, 6])  # gap
    return host, rows


def in_seconds(host: np.ndarray, others: np.ndarray, pref_speed: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """The speed-normalised observation of ``build`` or ``build_batch`` (host (..., 4), others (..., k, 7)):
    lengths and velocities divided by the host's preferred speed (its own becomes 1)."""
    v = np.maximum(np.asarray(pref_speed, dtype=float), 1e-6)[..., None]
    host = np.concatenate([host[..., :1] / v, host[..., 1:2], np.ones_like(v), host[..., 3:4] / v], axis=-1)
    return host, others / v[..., None]


def build_batch(
    position: np.ndarray, heading: np.ndarray, goal: np.ndarray, pref_speed: np.ndarray, radius: np.ndarray,
    velocity: np.ndarray, visible: np.ndarray, sensing_range: float, static_points: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised over (E, N) agents: host (E, N, 4), others (E, N, MAX_OTHERS, 7), counts (E, N).

    `visible[e, i]` says whether agent i of environment e can be seen by the others at all.
    `static_points` (E, N, R, 2) are further zero-radius, zero-velocity objects each host sees
    (the closest points of static shapes; NaN where there is none).
    """
    E, N = heading.shape
    to_goal = goal - position
    angle = np.arctan2(to_goal[..., 1], to_goal[..., 0])
    host = np.stack([np.hypot(to_goal[..., 0], to_goal[..., 1]), wrap(heading - angle), pref_speed, radius], axis=-1)
    rel = position[:, None, :, :] - position[:, :, None, :]  # (E, host, other, 2)
    dist = np.hypot(rel[..., 0], rel[..., 1])
    seen = visible[:, None, :] & (dist - radius[:, None, :] <= sensing_range)
    seen &= ~np.eye(N, dtype=bool)[None]
    other_v = np.broadcast_to(velocity[:, None, :, :], (E, N, N, 2))
    other_r = np.broadcast_to(radius[:, None, :], (E, N, N))
    if static_points is not None and static_points.shape[2]:
        static_rel = static_points - position[:, :, None, :]
        static_dist = np.hypot(static_rel[..., 0], static_rel[..., 1])
        static_seen = np.isfinite(static_dist) & (static_dist > 0) & (static_dist <= sensing_range)
        R = static_points.shape[2]
        rel = np.concatenate([rel, np.nan_to_num(static_rel)], axis=2)
        dist = np.concatenate([dist, np.nan_to_num(static_dist)], axis=2)
        seen = np.concatenate([seen, static_seen], axis=2)
        other_v = np.concatenate([other_v, np.zeros((E, N, R, 2))], axis=2)
        other_r = np.concatenate([other_r, np.zeros((E, N, R))], axis=2)
    combined = radius[:, :, None] + other_r
    order = np.argsort(np.where(seen, -dist, np.inf), axis=-1, kind="stable")  # seen farthest first, unseen last
    counts = np.minimum(seen.sum(axis=-1), MAX_OTHERS)
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    take = lambda a: np.take_along_axis(a, order, axis=-1)  # noqa: E731
    px, py = take(rel[..., 0]), take(rel[..., 1])
    vx, vy = take(other_v[..., 0]), take(other_v[..., 1])
    r_o = take(other_r)
    comb, d = take(combined), take(dist)
    rows = np.stack([c * px + s * py, -s * px + c * py, c * vx + s * vy, -s * vx + c * vy, r_o, comb, d - comb], axis=-1)
    total = seen.sum(axis=-1)
    # keep the closest MAX_OTHERS of the seen ones, still farthest first: shift so the last seen lands at count-1
    out = np.zeros((E, N, MAX_OTHERS, OTHER_SIZE))
    for k in range(MAX_OTHERS):
        src = np.clip(total - counts + k, 0, rows.shape[2] - 1)
        valid = k < counts
        picked = np.take_along_axis(rows, src[..., None, None].repeat(OTHER_SIZE, axis=-1), axis=2)[:, :, 0, :]
        out[:, :, k, :] = np.where(valid[..., None], picked, 0.0)
    return host, out, counts
