"""Tracks of the objects a vehicle senses (paper III.C's observable states of the others).

One constant-velocity Kalman filter (filterpy) per object within sensing range, fed with the
positions the object publishes on the zenoh bus. It estimates the velocity, and predicts the
position over message latency and over lost messages; a track that hears nothing for
``max_age`` simulated seconds, or whose object leaves the sensing range, is dropped. Age is
counted from when the vehicle heard the object, not from the time the object claims, and a state
claiming a time ahead of the vehicle's own clock or an impossible speed is not believed.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from sim_vehicles.avoider.base import Neighbour
from utm_protocol.messages import State, implausible

MAX_AHEAD_S = 1.0  # a state may claim a time this far ahead of the receiving vehicle's clock (clock skew, jitter)


def _filter(s: State, position_sigma: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2)  # state [x, vx, y, vy]
    kf.x = np.array([s.position[0], s.velocity[0], s.position[1], s.velocity[1]], dtype=float)
    kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    kf.P = np.diag([position_sigma**2, 1.0, position_sigma**2, 1.0])
    kf.R = np.eye(2) * position_sigma**2
    kf.Q = np.zeros((4, 4))
    return kf


class Track:
    def __init__(self, state: State, position_sigma: float = 0.05, accel_sigma: float = 2.0) -> None:
        self.kind, self.id, self.radius, self.status = state.kind, state.id, state.radius, state.status
        self.accel_sigma = accel_sigma
        self.kf = _filter(state, position_sigma)
        self.t = state.t
        self.heard = state.t  # the receiver's time when last heard (set by the table)

    def _advance(self, dt: float) -> None:
        if dt <= 0:
            return
        f = np.eye(4)
        f[0, 1] = f[2, 3] = dt
        q1 = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * self.accel_sigma**2  # white-noise acceleration
        self.kf.F = f
        self.kf.Q = np.block([[q1, np.zeros((2, 2))], [np.zeros((2, 2)), q1]])
        self.kf.predict()

    def update(self, s: State) -> None:
        if s.t <= self.t:
            return  # out of order or repeated: already past it
        self._advance(s.t - self.t)
        self.kf.update(np.asarray(s.position, dtype=float))
        self.t, self.radius, self.status = s.t, s.radius, s.status

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity extrapolated to simulated time t (the filter is not changed)."""
        x = self.kf.x
        dt = max(t - self.t, 0.0)
        return np.array([x[0] + x[1] * dt, x[2] + x[3] * dt]), np.array([x[1], x[3]])


class TrackTable:
    """The tracks one vehicle keeps of everything else within its sensing range."""

    def __init__(self, own_kind: str, own_id: int, sensing_range: float, max_age: float = 1.0) -> None:
        self.own = (own_kind, own_id)
        self.sensing_range = sensing_range
        self.max_age = max_age
        self.tracks: dict[tuple[str, int], Track] = {}
        self.disbelieved = 0

    def ingest(self, s: State, own_position: np.ndarray, now: float) -> None:
        """A state heard at the vehicle's time `now`."""
        key = (s.kind, s.id)
        if key == self.own:
            return
        if implausible(s, now, MAX_AHEAD_S) is not None:
            self.disbelieved += 1
            return
        near = float(np.hypot(*(np.asarray(s.position) - own_position))) <= self.sensing_range + s.radius
        if key in self.tracks:
            if near:
                self.tracks[key].update(s)
                self.tracks[key].heard = now
            else:
                del self.tracks[key]
        elif near:
            self.tracks[key] = Track(s)
            self.tracks[key].heard = now

    def expire(self, t: float) -> list[tuple[str, int]]:
        stale = [k for k, tr in self.tracks.items() if t - tr.heard > self.max_age]
        for k in stale:
            del self.tracks[k]
        return stale

    def neighbours(self, t: float) -> list[Neighbour]:
        out = []
        for (kind, _), tr in self.tracks.items():
            position, velocity = tr.predict(t)
            out.append(Neighbour(position, velocity, tr.radius, kind))
        return out
