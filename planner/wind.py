"""Wind influence model (paper II.A, eq. 1) and the initial wind field (paper IV.A, eq. 7).

The wind field is split into L = rows x cols rectangular regions. Each region holds one of K
wind statuses ``w_min + k * delta_w`` (k = 0..K-1). One step of the influence model draws the
next status of every region l from the probability mass function of eq. (1)::

    pmf_l[t] = sum over l~ of c[l, l~] * s_l~[t-1] @ A[l, l~]

where ``s_l~`` is the one-hot status of region l~, ``A[l, l~]`` a K x K row-stochastic local
transition matrix and ``c[l, .]`` influence weights summing to 1. Only a region and its (up to)
8 neighbours influence it, so the model is stored as a neighbour table of width 9.

Default parameterisation (documented in docs/scenarios.md): a region keeps influencing itself with weight
``self_weight`` and spreads the rest equally over its neighbours. Its own transition matrix is a
lazy walk over the statuses (stay with ``stay_probability``, else one status up or down) that
moves towards the region's *anchor* status, its status in the first snapshot, with probability
``pull``: the field keeps the climate of eq. (7) instead of diffusing away. A neighbour's matrix
pulls towards the neighbour's status (land on it with ``follow_probability``, else one status
beside it). Fields therefore stay spatially correlated and drift slowly from one snapshot to
the next. Everything is seeded through numpy Generators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NEIGHBOUR_SLOTS = 9  # the region itself plus its 8 neighbours


@dataclass(frozen=True)
class WindParams:
    """The wind section of a scenario file."""

    rows: int = 10
    cols: int = 10
    w_min: float = 0.0
    w_max: float = 10.0
    resolution: float = 1.0
    zeta: float = 7.0
    seed: int = 0
    initial: str = "eq7"  # "eq7", "uniform" (all w_min) or "given"
    speeds: tuple[tuple[float, ...], ...] | None = None  # rows x cols, row 0 at y_min
    self_weight: float = 0.95
    stay_probability: float = 0.85
    follow_probability: float = 0.7
    pull: float = 0.9
    update_period_s: float = 0.0  # simulated seconds between steps of eq. (1) during a flight; 0: a static field
    forecast_lead_s: float | None = None  # how long before it takes effect a snapshot is announced (None: one period)
    forecast_error: float = 0.0  # standard deviation (m/s) of the noise on announced speeds

    @property
    def dynamic(self) -> bool:
        return self.update_period_s > 0

    @property
    def lead(self) -> float:
        return self.update_period_s if self.forecast_lead_s is None else self.forecast_lead_s

    @property
    def statuses(self) -> int:
        """K = ceil((w_max - w_min) / delta_w)."""
        return int(math.ceil((self.w_max - self.w_min) / self.resolution - 1e-9))

    @property
    def regions(self) -> int:
        return self.rows * self.cols

    def status_values(self) -> np.ndarray:
        return self.w_min + self.resolution * np.arange(self.statuses)

    def snap(self, speeds: np.ndarray) -> np.ndarray:
        """Round speeds to the nearest status index (clipped to 0..K-1)."""
        index = np.rint((np.asarray(speeds, dtype=float) - self.w_min) / self.resolution)
        return np.clip(index, 0, self.statuses - 1).astype(np.int64)

    def speeds_of(self, status_index: np.ndarray) -> np.ndarray:
        return self.w_min + self.resolution * np.asarray(status_index, dtype=float)


@dataclass(frozen=True)
class RegionGrid:
    """The R x C grid of wind regions over the world's bounds; region l = row * cols + col."""

    rows: int
    cols: int
    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @property
    def width(self) -> float:
        return (self.x_max - self.x_min) / self.cols

    @property
    def height(self) -> float:
        return (self.y_max - self.y_min) / self.rows

    def centres(self) -> np.ndarray:
        """(L, 2) region centres, x east, y north."""
        cols, rows = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        x = self.x_min + (cols.ravel() + 0.5) * self.width
        y = self.y_min + (rows.ravel() + 0.5) * self.height
        return np.column_stack([x, y])

    def region_of(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Region index of points (points on the far border belong to the last region)."""
        col = np.clip(((np.asarray(x) - self.x_min) // self.width).astype(np.int64), 0, self.cols - 1)
        row = np.clip(((np.asarray(y) - self.y_min) // self.height).astype(np.int64), 0, self.rows - 1)
        return row * self.cols + col

    def region_index(self, x: float, y: float) -> int:
        """region_of for one point, without numpy (cheap enough for every control step)."""
        col = min(max(int((x - self.x_min) // self.width), 0), self.cols - 1)
        row = min(max(int((y - self.y_min) // self.height), 0), self.rows - 1)
        return row * self.cols + col

    def neighbour_table(self) -> np.ndarray:
        """(L, 9) indices: slot 0 is the region itself, then its 8 neighbours, -1 where clipped."""
        table = np.full((self.rows * self.cols, NEIGHBOUR_SLOTS), -1, dtype=np.int64)
        offsets = [(0, 0)] + [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
        for r in range(self.rows):
            for c in range(self.cols):
                for slot, (dr, dc) in enumerate(offsets):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < self.rows and 0 <= cc < self.cols:
                        table[r * self.cols + c, slot] = rr * self.cols + cc
        return table


def lazy_walk_matrix(statuses: int, stay: float, anchor: int | None = None, pull: float = 0.5) -> np.ndarray:
    """K x K row-stochastic matrix of a lazy walk over the statuses (reflecting at the ends).

    Stay with `stay`, else move one status. With an `anchor`, a move goes towards the anchor
    with probability `pull` (and away with 1 - pull), which makes the walk mean-reverting.
    """
    if statuses == 1:
        return np.ones((1, 1))
    matrix = np.zeros((statuses, statuses))
    for i in range(statuses):
        up = i + 1 if i + 1 < statuses else i - 1
        down = i - 1 if i > 0 else i + 1
        p_up = 0.5 if anchor is None or anchor == i else (pull if anchor > i else 1.0 - pull)
        matrix[i, i] += stay
        matrix[i, up] += (1.0 - stay) * p_up
        matrix[i, down] += (1.0 - stay) * (1.0 - p_up)
    return matrix


class InfluenceModel:
    """Eq. (1) over a neighbour table: weights c (L, 9) and transition matrices A (L, 9, K, K)."""

    def __init__(self, neighbours: np.ndarray, weights: np.ndarray, transitions: np.ndarray) -> None:
        self.neighbours = neighbours
        self.weights = weights
        self.transitions = transitions

    @classmethod
    def default(cls, params: WindParams, grid: RegionGrid, anchor: np.ndarray) -> "InfluenceModel":
        """The documented default: each region reverts to its `anchor` status and follows its neighbours."""
        neighbours = grid.neighbour_table()
        present = neighbours >= 0
        weights = np.zeros(neighbours.shape)
        count = present[:, 1:].sum(axis=1)
        weights[:, 0] = np.where(count > 0, params.self_weight, 1.0)
        share = np.divide(1.0 - params.self_weight, count, out=np.zeros(len(count)), where=count > 0)
        weights[:, 1:] = np.where(present[:, 1:], share[:, None], 0.0)
        k = params.statuses
        transitions = np.empty(neighbours.shape + (k, k))
        own = {a: lazy_walk_matrix(k, params.stay_probability, int(a), params.pull) for a in np.unique(anchor)}
        for region, a in enumerate(anchor):
            transitions[region, 0] = own[a]
        transitions[:, 1:] = lazy_walk_matrix(k, params.follow_probability)
        return cls(neighbours, weights, transitions)

    def pmf(self, status: np.ndarray) -> np.ndarray:
        """(L, K) probability mass of every region's next status given the current statuses."""
        rows = np.arange(len(status))[:, None]
        slots = np.arange(NEIGHBOUR_SLOTS)[None, :]
        neighbour_status = status[np.where(self.neighbours >= 0, self.neighbours, 0)]
        rows_of_a = self.transitions[rows, slots, neighbour_status]  # (L, 9, K): s_l~ @ A[l, l~]
        return np.einsum("ls,lsk->lk", self.weights, rows_of_a)

    def step(self, status: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sample every region's next status from eq. (1)."""
        cumulative = np.cumsum(self.pmf(status), axis=1)
        draws = rng.random(len(status))[:, None]
        return np.minimum((draws > cumulative).sum(axis=1), cumulative.shape[1] - 1)


def eq7_speeds(centres: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Eq. (7): sqrt((2 sin(x/100) + 4 cos(y/100) + d)^2 + (2 cos(x/100) + 4 sin(y/100) + d)^2).

    One draw d ~ N(0, 1) per region enters both terms, as the equation is written.
    """
    x, y = centres[:, 0] / 100.0, centres[:, 1] / 100.0
    east = 2 * np.sin(x) + 4 * np.cos(y) + delta
    north = 2 * np.cos(x) + 4 * np.sin(y) + delta
    return np.sqrt(east**2 + north**2)


def initial_status(params: WindParams, grid: RegionGrid, rng: np.random.Generator) -> np.ndarray:
    """Status indices of the first snapshot: eq. (7) rounded, all w_min, or the file's speeds."""
    if params.initial == "eq7":
        return params.snap(eq7_speeds(grid.centres(), rng.standard_normal(grid.rows * grid.cols)))
    if params.initial == "given" and params.speeds is not None:
        return params.snap(np.asarray(params.speeds, dtype=float).ravel())
    return np.zeros(grid.rows * grid.cols, dtype=np.int64)


def scenarios(params: WindParams, grid: RegionGrid, count: int, seed: int | None = None) -> np.ndarray:
    """`count` successive snapshots S[0..count-1] (paper IV.A) as (count, L) wind speeds."""
    rng = np.random.default_rng(params.seed if seed is None else seed)
    status = initial_status(params, grid, rng)
    model = InfluenceModel.default(params, grid, status)
    out = np.empty((count, grid.rows * grid.cols))
    for t in range(count):
        out[t] = params.speeds_of(status)
        status = model.step(status, rng)
    return out


class WindTimeline:
    """The wind truth of a flight whose field changes (eq. 1 in time): snapshot 0 is the scenario's
    current wind (the first snapshot for the seed), and each later one is one step of the
    influence model from the one before.

    The steps draw from their own generator, seeded from the scenario's seed but apart from the
    offline database's sequence (``scenarios``), so a flight meets fields the database has not
    stored; the announced copies (``forecast``) add seeded noise of ``forecast_error`` m/s.
    """

    def __init__(self, params: WindParams, grid: RegionGrid, seed: int | None = None) -> None:
        base = params.seed if seed is None else seed
        self.params = params
        self.status = initial_status(params, grid, np.random.default_rng(base))
        self.model = InfluenceModel.default(params, grid, self.status)
        self._steps = np.random.default_rng([base, 1])
        self._noise = np.random.default_rng([base, 2])
        self.index = 0

    @property
    def speeds(self) -> np.ndarray:
        return self.params.speeds_of(self.status)

    def advance(self) -> np.ndarray:
        """The next snapshot (one step of eq. 1)."""
        self.status = self.model.step(self.status, self._steps)
        self.index += 1
        return self.speeds

    def forecast(self, speeds: np.ndarray) -> np.ndarray:
        """Speeds as announced: the truth with the forecast error, never below w_min."""
        if self.params.forecast_error <= 0:
            return np.asarray(speeds, dtype=float).copy()
        noisy = speeds + self._noise.normal(0.0, self.params.forecast_error, len(speeds))
        return np.maximum(noisy, self.params.w_min)


def reachable_statuses(params: WindParams, grid: RegionGrid, status: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) status each region can hold `steps` steps of eq. (1) after `status`.

    The support of eq. (1): a region's next status is one status or less from its own (its lazy
    walk) or, when its neighbours influence it (``self_weight`` < 1), from a neighbour's. The
    interval is the hull of that set, so what falls outside it the model cannot produce."""
    low = high = np.asarray(status, dtype=np.int64)
    table = grid.neighbour_table() if params.self_weight < 1 else grid.neighbour_table()[:, :1]
    present = table >= 0
    top = params.statuses - 1
    for _ in range(max(int(steps), 0)):  # a forged sequence number asks for 2^31 steps: the hull stops growing long before
        spread_low = np.where(present, low[np.where(present, table, 0)], top).min(axis=1)
        spread_high = np.where(present, high[np.where(present, table, 0)], 0).max(axis=1)
        grown_low, grown_high = np.maximum(spread_low - 1, 0), np.minimum(spread_high + 1, top)
        if np.array_equal(grown_low, low) and np.array_equal(grown_high, high):
            break  # saturated (at most statuses + the grid's diameter steps): every further step gives the same
        low, high = grown_low, grown_high
    return low, high


def implausible_regions(params: WindParams, grid: RegionGrid, before: np.ndarray, after: np.ndarray, steps: int = 1) -> np.ndarray:
    """Regions whose speed in `after` eq. (1) cannot reach from `before` in `steps` steps, allowing
    for the forecast error on both (four standard deviations of their difference)."""
    slack = int(math.ceil(4.0 * math.sqrt(2.0) * params.forecast_error / params.resolution - 1e-9))
    low, high = reachable_statuses(params, grid, params.snap(before), steps)
    announced = params.snap(after)
    return np.flatnonzero((announced < low - slack) | (announced > high + slack))


def current_wind(params: WindParams, grid: RegionGrid, seed: int | None = None) -> np.ndarray:
    """The wind scenario a plan uses: the first snapshot for the seed."""
    return scenarios(params, grid, 1, seed)[0]
