"""The GA3C-CADRL observation (paper III.C; Everett, Chen and How, IROS 2018), in the host's goal frame.

The x axis points from the host to its current waypoint. The host is
    [distance to the waypoint, heading relative to it, preferred speed, radius]
and each other object within sensing range is
    [relative position (2), its velocity (2), its radius, combined radius, gap]
with gap = centre distance minus both radii. The others are ordered farthest first, closest
last (as GA3C-CADRL's released policy feeds its LSTM), at most ``MAX_OTHERS`` of them.

Beyond GA3C-CADRL, a network may also be shown the sides of the blocks it senses: beside each block's closest
point, the points of its boundary a fixed time of flight either way round it (``planner.geometry.wall_points``,
``network.PolicyNetwork``'s ``wall_points``), as more zero-velocity objects, with room for ``WALL_ROWS`` more rows.

Beyond GA3C-CADRL, ``in_seconds`` gives the same observation speed-normalised: every length
and velocity divided by the host's preferred speed, so distances are seconds of flight and a
5 m/s UAV's encounter looks like a 1 m/s agent's (the point-mass kinematics of eq. 2 are the
same under that scaling at a fixed decision period). A policy trained so flies any speed.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

HOST_SIZE = 4
OTHER_SIZE = 7
MAX_OTHERS = 10
WALL_ROWS = 6  # more rows for a network shown the blocks' sides (``max_rows``)


def max_rows(walls: bool) -> int:
    """The most others a network sees: ``MAX_OTHERS``, and ``WALL_ROWS`` more where it is shown the blocks' sides."""
    return MAX_OTHERS + (WALL_ROWS if walls else 0)


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """An angle (or an array of them) in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def build(
    position: np.ndarray, heading: float, goal: np.ndarray, pref_speed: float, radius: float,
    others_p: np.ndarray, others_v: np.ndarray, others_r: np.ndarray, sensing_range: float, max_others: int = MAX_OTHERS,
) -> tuple[np.ndarray, np.ndarray]:
    """One host's (host vector, others matrix (k, 7)), k <= `max_others`."""
    to_goal = goal - position
    angle = math.atan2(to_goal[1], to_goal[0])
    c, s = math.cos(angle), math.sin(angle)
    host = np.array([math.hypot(to_goal[0], to_goal[1]), wrap(heading - angle), pref_speed, radius])
    if len(others_p) == 0:
        return host, np.zeros((0, OTHER_SIZE))
    as_float = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731  (one compiled signature)
    rows = _others_rows(as_float(position), as_float(others_p), as_float(others_v), as_float(others_r), float(radius), c, s,
                        float(sensing_range), max_others)
    return host, rows


@numba.njit(cache=True)
def _others_rows(position, others_p, others_v, others_r, radius, c, s, sensing_range, max_others):
    """``build``'s others matrix, compiled (a vehicle builds one every decision, and a numpy expression
    per column cost more than its arithmetic): the closest ``max_others`` within range, farthest first,
    rotated by (c, s) into the goal frame."""
    m = others_p.shape[0]
    rel = np.empty((m, 2))
    dist = np.empty(m)
    for j in range(m):
        rel[j, 0], rel[j, 1] = others_p[j, 0] - position[0], others_p[j, 1] - position[1]
        dist[j] = math.hypot(rel[j, 0], rel[j, 1])
    seen = np.empty(m, dtype=np.int64)  # those in range, farthest first, ties in their given order (an insertion
    count = 0  # sort: a vehicle sees a few dozen at most, and numba compiles argsort slowly)
    for j in range(m):
        if dist[j] - others_r[j] > sensing_range:
            continue
        k = count
        while k > 0 and dist[seen[k - 1]] < dist[j]:
            seen[k] = seen[k - 1]
            k -= 1
        seen[k] = j
        count += 1
    seen = seen[max(count - max_others, 0):count]  # the closest max_others
    rows = np.empty((len(seen), 7))
    for row in range(len(seen)):
        j = seen[row]
        px, py, vx, vy = rel[j, 0], rel[j, 1], others_v[j, 0], others_v[j, 1]
        rows[row, 0], rows[row, 1] = px * c + py * s, -px * s + py * c
        rows[row, 2], rows[row, 3] = vx * c + vy * s, -vx * s + vy * c
        rows[row, 4] = others_r[j]
        rows[row, 5] = others_r[j] + radius  # combined radius
        rows[row, 6] = dist[j] - rows[row, 5]  # gap
    return rows


@functools.cache
def warm_up() -> None:
    """Compile (or load from numba's cache) ``build``'s kernel now, once per process, not at a vehicle's
    first neighbour in flight."""
    build(np.zeros(2), 0.0, np.ones(2), 1.0, 0.5, np.ones((1, 2)), np.zeros((1, 2)), np.ones(1), 1.0)


def in_seconds(host: np.ndarray, others: np.ndarray, pref_speed: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """The speed-normalised observation of ``build`` or ``build_batch`` (host (..., 4), others (..., k, 7)):
    lengths and velocities divided by the host's preferred speed (its own becomes 1)."""
    v = np.maximum(np.asarray(pref_speed, dtype=float), 1e-6)[..., None]
    scaled = host / v
    scaled[..., 1] = host[..., 1]  # the heading is an angle
    scaled[..., 2] = 1.0  # its own preferred speed
    return scaled, others / v[..., None]


def build_batch(
    position: np.ndarray, heading: np.ndarray, goal: np.ndarray, pref_speed: np.ndarray, radius: np.ndarray,
    velocity: np.ndarray, visible: np.ndarray, sensing_range: float, static_points: np.ndarray | None = None,
    max_others: int = MAX_OTHERS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised over (E, N) agents: host (E, N, 4), others (E, N, max_others, 7), counts (E, N).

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
    counts = np.minimum(seen.sum(axis=-1), max_others)
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    take = lambda a: np.take_along_axis(a, order, axis=-1)  # noqa: E731
    px, py = take(rel[..., 0]), take(rel[..., 1])
    vx, vy = take(other_v[..., 0]), take(other_v[..., 1])
    r_o = take(other_r)
    comb, d = take(combined), take(dist)
    rows = np.stack([c * px + s * py, -s * px + c * py, c * vx + s * vy, -s * vx + c * vy, r_o, comb, d - comb], axis=-1)
    total = seen.sum(axis=-1)
    # keep the closest max_others of the seen ones, still farthest first: shift so the last seen lands at count-1
    out = np.zeros((E, N, max_others, OTHER_SIZE))
    for k in range(max_others):
        src = np.clip(total - counts + k, 0, rows.shape[2] - 1)
        valid = k < counts
        picked = np.take_along_axis(rows, src[..., None, None].repeat(OTHER_SIZE, axis=-1), axis=2)[:, :, 0, :]
        out[:, :, k, :] = np.where(valid[..., None], picked, 0.0)
    return host, out, counts
