"""The batched tracks are filterpy's Kalman filter, track by track, and keep the table's rules."""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from sim_vehicles import tracks
from sim_vehicles.tracks import TrackTable
from utm_protocol.messages import State


def test_the_batched_filter_is_filterpys_kalman_filter():
    rng = np.random.default_rng(7)
    n, sigma, accel = 6, 0.05, 2.0
    x = rng.normal(size=(n, 4))
    p = np.tile(np.diag([sigma**2, 1.0, sigma**2, 1.0]), (n, 1, 1))
    filters = []
    for i in range(n):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x, kf.P, kf.H, kf.R = x[i].copy(), p[i].copy(), tracks.H.copy(), np.eye(2) * sigma**2
        filters.append(kf)
    for _ in range(40):  # a different interval for every track at every step
        dt, z = rng.uniform(0.01, 0.5, n), rng.normal(size=(n, 2))
        for i, kf in enumerate(filters):
            kf.F = np.array([[1, dt[i], 0, 0], [0, 1, 0, 0], [0, 0, 1, dt[i]], [0, 0, 0, 1.0]])
            kf.Q = Q_discrete_white_noise(dim=2, dt=dt[i], var=accel**2, block_size=2, order_by_dim=True)
            kf.predict()
            kf.update(z[i])
        x, p = tracks.predict(x, p, dt, accel)
        x, p = tracks.update(x, p, z, np.broadcast_to(np.eye(2) * sigma**2, (n, 2, 2)))
    np.testing.assert_allclose(x, [kf.x for kf in filters], atol=1e-12)
    np.testing.assert_allclose(p, [kf.P for kf in filters], atol=1e-12)


def state(ident: int, t: float, p, v=(1.0, 0.0)) -> State:
    return State("vehicle", ident, t, np.asarray(p, float), np.asarray(v, float), 0.5, "flying")


def test_the_table_tracks_what_is_near_drops_what_leaves_or_falls_silent_and_estimates_velocity():
    table = TrackTable("vehicle", 1, sensing_range=8.0)
    here = np.zeros(2)
    for k in range(20):  # UAV 2 flies east at 2 m/s, 3 m away; UAV 3 stays 30 m away
        t = 0.05 * k
        table.ingest_many([state(2, t, (-3 + 2 * t, 3.0), (0.0, 0.0)), state(3, t, (30.0, 0.0))], here, t)
    assert table.keys == [("vehicle", 2)]
    position, velocity = table.predicted(1.0)
    assert abs(velocity[0, 0] - 2.0) < 0.2 and abs(position[0, 0] - (-1.0)) < 0.1  # learnt from positions alone
    table.ingest(state(2, 0.5, (0.0, 3.0)), here, 1.0)  # out of order: ignored
    assert np.allclose(table.predicted(1.0)[0], position)
    table.ingest(state(4, 1.0, (2.0, 0.0)), here, 1.0)
    table.ingest(state(2, 1.05, (20.0, 3.0)), here, 1.05)  # gone out of range: dropped
    assert table.keys == [("vehicle", 4)] and table.row == {("vehicle", 4): 0}
    assert table.expire(3.0) == [("vehicle", 4)] and len(table) == 0  # silent for longer than max_age
    table.ingest(state(5, 1e12, (1.0, 1.0)), here, 3.0)  # from the future: not believed
    table.ingest(state(1, 3.0, (1.0, 1.0)), here, 3.0)  # itself: not tracked
    assert len(table) == 0 and table.disbelieved == 1
