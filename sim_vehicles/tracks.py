"""Tracks of the objects a vehicle senses (paper III.C's observable states of the others).

One constant-velocity Kalman filter per object within sensing range, fed with the positions the
object publishes on the zenoh bus. It estimates the velocity, and predicts the position over
message latency and over lost messages; a track that hears nothing for ``max_age`` simulated
seconds, or whose object leaves the sensing range, is dropped. Age is counted from when the
vehicle heard the object, not from the time the object claims, and a state claiming a time ahead
of the vehicle's own clock or an impossible speed is not believed.

The filter is filterpy's (``cv_model``: F, and Q from ``Q_discrete_white_noise``; the update in
Joseph form as ``KalmanFilter.update``), run for all of a vehicle's tracks at once: the states and
covariances live in arrays, and one step of the fleet predicts and updates them in a few numpy
operations, however many neighbours there are (``tests/test_tracks.py`` checks it against
filterpy's ``KalmanFilter``, track by track).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from filterpy.common import Q_discrete_white_noise

from sim_vehicles.avoider.base import NeighbourList
from utm_protocol.messages import State, implausible

MAX_AHEAD_S = 1.0  # a state may claim a time this far ahead of the receiving vehicle's clock (clock skew, jitter)
H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])  # state [x, vx, y, vy]; positions are measured


def cv_model(dt: np.ndarray, accel_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the constant-velocity model for each interval in `dt`, shapes (n, 4, 4): white-noise
    acceleration of `accel_sigma` on each axis (filterpy's ``Q_discrete_white_noise``, order by dimension)."""
    dt = np.asarray(dt, dtype=float)
    n = len(dt)
    f = np.tile(np.eye(4), (n, 1, 1))
    f[:, 0, 1] = f[:, 2, 3] = dt
    # Q is a polynomial in dt: filterpy's matrix at dt = 1, scaled term by term
    unit = Q_discrete_white_noise(dim=2, dt=1.0, var=accel_sigma**2, block_size=2, order_by_dim=True)
    powers = np.array([[4, 3, 0, 0], [3, 2, 0, 0], [0, 0, 4, 3], [0, 0, 3, 2]])
    q = unit[None, :, :] * dt[:, None, None] ** powers[None, :, :]
    return f, np.where(unit[None] != 0, q, 0.0)


def predict(x: np.ndarray, p: np.ndarray, dt: np.ndarray, accel_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """KalmanFilter.predict for every track: x = F x, P = F P F' + Q."""
    f, q = cv_model(dt, accel_sigma)
    return np.einsum("nij,nj->ni", f, x), f @ p @ f.transpose(0, 2, 1) + q


def update(x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """KalmanFilter.update for every track, covariance in Joseph form as filterpy computes it."""
    pht = p @ H.T  # (n, 4, 2)
    s = H @ pht + r  # (n, 2, 2)
    k = pht @ np.linalg.inv(s)
    x = x + np.einsum("nij,nj->ni", k, z - x[:, [0, 2]])
    i_kh = np.eye(4) - k @ H
    return x, i_kh @ p @ i_kh.transpose(0, 2, 1) + k @ r @ k.transpose(0, 2, 1)


class TrackTable:
    """The tracks one vehicle keeps of everything else within its sensing range, as arrays."""

    def __init__(self, own_kind: str, own_id: int, sensing_range: float, max_age: float = 1.0,
                 position_sigma: float = 0.05, accel_sigma: float = 2.0) -> None:
        self.own = (own_kind, own_id)
        self.sensing_range = sensing_range
        self.max_age = max_age
        self.position_sigma, self.accel_sigma = position_sigma, accel_sigma
        self.disbelieved = 0
        self.keys: list[tuple[str, int]] = []  # row -> (kind, id)
        self.row: dict[tuple[str, int], int] = {}
        self.x = np.zeros((0, 4))
        self.p = np.zeros((0, 4, 4))
        self.t = np.zeros(0)  # the time each track's object last claimed (its filter's time)
        self.heard = np.zeros(0)  # when this vehicle last heard it
        self.radius = np.zeros(0)
        self.status: list[str] = []

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def tracks(self) -> dict[tuple[str, int], int]:
        """(kind, id) -> row of every track."""
        return self.row

    def ingest(self, s: State, own_position: np.ndarray, now: float) -> None:
        """A state heard at the vehicle's time `now`."""
        self.ingest_many([s], own_position, now)

    def ingest_many(self, states: Sequence[State], own_position: np.ndarray, now: float,
                    believable: Sequence[bool] | None = None) -> None:
        """States heard at the vehicle's time `now` (at most one per object), in one batch;
        `believable` (the fleet's check, the same for all its vehicles) spares checking each again."""
        fresh: list[State] = []
        for k, s in enumerate(states):
            if (s.kind, s.id) == self.own:
                continue
            if not (believable[k] if believable is not None else implausible(s, now, MAX_AHEAD_S) is None):
                self.disbelieved += 1
                continue
            fresh.append(s)
        if not fresh:
            return
        where = np.array([s.position for s in fresh], dtype=float)
        reach = np.array([s.radius for s in fresh])
        near = np.hypot(where[:, 0] - own_position[0], where[:, 1] - own_position[1]) <= self.sensing_range + reach
        rows = np.array([self.row.get((s.kind, s.id), -1) for s in fresh])
        self._update(rows, where, fresh, near & (rows >= 0), now)
        self._drop(rows[~near & (rows >= 0)])
        self._add([s for s, new in zip(fresh, near & (rows < 0)) if new], now)

    def _update(self, rows: np.ndarray, where: np.ndarray, states: list[State], mask: np.ndarray, now: float) -> None:
        if not mask.any():
            return
        picked = np.flatnonzero(mask)
        claimed = np.array([states[i].t for i in picked])
        at = rows[picked]
        self.heard[at] = now
        for i, row in zip(picked, at):
            self.radius[row], self.status[row] = states[i].radius, states[i].status
        later = claimed > self.t[at]  # out of order or repeated: already past it
        if not later.any():
            return
        at, claimed, z = at[later], claimed[later], where[picked[later]]
        x, p = predict(self.x[at], self.p[at], claimed - self.t[at], self.accel_sigma)
        r = np.broadcast_to(np.eye(2) * self.position_sigma**2, (len(at), 2, 2))
        self.x[at], self.p[at] = update(x, p, z, r)
        self.t[at] = claimed

    def _add(self, states: list[State], now: float) -> None:
        if not states:
            return
        x = np.array([[s.position[0], s.velocity[0], s.position[1], s.velocity[1]] for s in states], dtype=float)
        p = np.tile(np.diag([self.position_sigma**2, 1.0, self.position_sigma**2, 1.0]), (len(states), 1, 1))
        for s in states:
            self.row[(s.kind, s.id)] = len(self.keys)
            self.keys.append((s.kind, s.id))
            self.status.append(s.status)
        self.x, self.p = np.vstack([self.x, x]), np.concatenate([self.p, p])
        self.t = np.concatenate([self.t, [s.t for s in states]])
        self.heard = np.concatenate([self.heard, np.full(len(states), now)])
        self.radius = np.concatenate([self.radius, [s.radius for s in states]])

    def _drop(self, rows: np.ndarray) -> list[tuple[str, int]]:
        if not len(rows):
            return []
        gone = set(rows.tolist())
        keep = np.array([i for i in range(len(self.keys)) if i not in gone], dtype=np.int64)
        dropped = [self.keys[i] for i in sorted(gone)]
        self.keys = [self.keys[i] for i in keep]
        self.status = [self.status[i] for i in keep]
        self.x, self.p, self.t, self.heard, self.radius = self.x[keep], self.p[keep], self.t[keep], self.heard[keep], self.radius[keep]
        self.row = {key: i for i, key in enumerate(self.keys)}
        return dropped

    def expire(self, t: float) -> list[tuple[str, int]]:
        return self._drop(np.flatnonzero(t - self.heard > self.max_age))

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (n, 2) of every track extrapolated to simulated time t (filters unchanged)."""
        dt = np.maximum(t - self.t, 0.0)[:, None]
        velocity = self.x[:, 1::2].copy()  # the state is (x, vx, y, vy)
        return self.x[:, 0::2] + velocity * dt, velocity

    def neighbours(self, t: float) -> NeighbourList:
        """Every track as the avoider sees it, extrapolated to simulated time t."""
        positions, velocities = self.predicted(t)
        return NeighbourList(positions, velocities, self.radius.copy(), [kind for kind, _ in self.keys])
