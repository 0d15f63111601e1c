"""Multiresolution wind-scenario distance (paper III.B, eq. 3-4) and exact nearest search (eq. 5).

Regions sit on an R x C grid. The window phi(z, l) holds every region within z hops of l
(Chebyshev distance <= z), clipped at the border, and lambda(m, z) = sum over the windows
phi(z, l) that contain m of 1 / |phi(z, l)|. Then (DESIGN.md)::

    D_z(i, j) = sum_l 1/|phi(z, l)| * | sum_{m in phi(z, l)} (w_i(m) - w_j(m)) / lambda(m, z) |
    D(i, j)   = sum_{z=1..z_max} sigma_z D_z(i, j) / sum_z sigma_z,   sigma_z = exp(-alpha (z - 1))

Every D_z is the L1 distance between linear images E_z w of the wind vectors, so D is the L1
distance between one embedding per scenario (z_max blocks of L numbers, finest first). The
embedding is stored as integers (fixed point, 2^-20 m/s), which makes every distance exact and
independent of the order of summation: the pruned search and a brute-force scan agree to the
last bit, ties included (ties go to the lower id).

The search follows the paper's idea of bounds tightened resolution by resolution: summing an
embedding block over squares of regions gives a short vector whose L1 distance is a lower bound
of D (|a + b| <= |a| + |b|); squares of half and of a third of the grid make two ever tighter
bounds. The candidates with the smallest coarse bounds are measured first, so the best distance
is good early; every other candidate is dropped at the first bound above the best so far, and
the survivors' exact distances are abandoned as soon as they pass it.
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import numba
import numpy as np

SCALE = float(1 << 20)  # fixed-point scale of the embeddings (int32 holds 10 m/s x 2^20 x 100 regions)


@dataclass(frozen=True)
class SimilarityParams:
    alpha: float = 1.0
    z_max: int = 8


def window_members(rows: int, cols: int, z: int) -> list[np.ndarray]:
    """phi(z, l) for every region l: the regions within Chebyshev distance z, clipped."""
    members = []
    for r in range(rows):
        for c in range(cols):
            rr, cc = np.meshgrid(np.arange(max(r - z, 0), min(r + z + 1, rows)), np.arange(max(c - z, 0), min(c + z + 1, cols)), indexing="ij")
            members.append((rr * cols + cc).ravel())
    return members


@functools.lru_cache(maxsize=64)
def resolution_matrix(rows: int, cols: int, z: int) -> np.ndarray:
    """E_z as an L x L matrix: E_z[l, m] = 1/|phi(z, l)| / lambda(m, z) for m in phi(z, l) (read-only, cached)."""
    index = np.arange(rows * cols)
    r, c = index // cols, index % cols
    member = (np.abs(r[:, None] - r[None, :]) <= z) & (np.abs(c[:, None] - c[None, :]) <= z)  # m in phi(z, l)
    share = member / member.sum(axis=1, keepdims=True)  # 1 / |phi(z, l)| on the window
    lam = share.sum(axis=0)  # lambda(m, z)
    matrix = share / lam[None, :]
    matrix.setflags(write=False)
    return matrix


def resolution_weights(params: SimilarityParams) -> np.ndarray:
    sigma = np.exp(-params.alpha * np.arange(params.z_max))
    return sigma / sigma.sum()


class Embedder:
    """Maps wind vectors (length L) to fixed-point embeddings (length z_max * L)."""

    def __init__(self, rows: int, cols: int, params: SimilarityParams = SimilarityParams()) -> None:
        self.rows, self.cols, self.params = rows, cols, params
        weights = resolution_weights(params)
        blocks = [w * resolution_matrix(rows, cols, z) for w, z in zip(weights, range(1, params.z_max + 1))]
        self.matrix = np.vstack(blocks)  # (z_max * L, L)

    @property
    def dimension(self) -> int:
        return self.matrix.shape[0]

    def embed(self, winds: np.ndarray) -> np.ndarray:
        """(N, L) or (L,) wind speeds -> int64 embeddings."""
        winds = np.asarray(winds, dtype=float)
        return np.rint((winds @ self.matrix.T) * SCALE).astype(np.int32)

    def distance(self, a: np.ndarray, b: np.ndarray) -> float:
        """D(a, b) of eq. (4) for two wind vectors."""
        return float(np.abs(self.embed(a).astype(np.int64) - self.embed(b)).sum()) / SCALE


def direct_distance(w_i: np.ndarray, w_j: np.ndarray, rows: int, cols: int, params: SimilarityParams = SimilarityParams()) -> float:
    """Eq. (3)-(4) evaluated literally, window by window (the reference for tests)."""
    total = 0.0
    weights = resolution_weights(params)
    for weight, z in zip(weights, range(1, params.z_max + 1)):
        members = window_members(rows, cols, z)
        lam = np.zeros(rows * cols)
        for m in members:
            lam[m] += 1.0 / len(m)
        d_z = sum(abs(np.sum((w_i[m] - w_j[m]) / lam[m])) / len(m) for m in members)
        total += weight * d_z
    return total


# The kernels sum in float64: every value is an integer below 2^53, so each partial sum is
# exact whatever the order, and fastmath may reorder (vectorise) the loops without changing it.
@numba.njit(cache=True, fastmath=True)
def _l1(a, b):
    total = 0.0
    for k in range(a.shape[0]):
        total += abs(np.float64(a[k]) - np.float64(b[k]))
    return total


@numba.njit(cache=True, fastmath=True)
def _l1_capped(a, b, cap):
    """L1 distance, abandoned (returning a value > cap) once a block of 32 takes it past cap."""
    total = 0.0
    n = a.shape[0]
    for start in range(0, n, 32):
        stop = min(start + 32, n)
        block = 0.0
        for k in range(start, stop):
            block += abs(np.float64(a[k]) - np.float64(b[k]))
        total += block
        if total > cap:
            return total
    return total


SEEDS = 8


@numba.njit(cache=True)
def _is_seed(seeds, i):
    for s in seeds:
        if s == i:
            return True
    return False


@numba.njit(cache=True)
def _search(levels, exact, count, q_levels, q_exact):
    """Exact argmin of the L1 distance over rows 0..count-1, pruning level by level.

    `levels` is a tuple of coarse group-sum tables, coarsest first; each gives a lower bound
    of the exact distance that the next one tightens. Returns (row, distance, exact computations).
    """
    coarsest = levels[0]
    bounds = np.empty(count)
    seeds = np.full(SEEDS, -1, dtype=np.int64)  # the rows of the SEEDS smallest coarse bounds
    for i in range(count):
        bounds[i] = _l1(coarsest[i], q_levels[0])
        j = SEEDS - 1
        if seeds[j] >= 0 and bounds[i] >= bounds[seeds[j]]:
            continue
        while j > 0 and (seeds[j - 1] < 0 or bounds[i] < bounds[seeds[j - 1]]):
            seeds[j] = seeds[j - 1]
            j -= 1
        seeds[j] = i
    best_row = seeds[0]
    best = _l1(exact[best_row], q_exact)
    computed = 1
    for k in range(1, SEEDS):
        i = seeds[k]
        if i < 0:
            break
        total = _l1_capped(exact[i], q_exact, best)
        computed += 1
        if total < best or (total == best and i < best_row):
            best, best_row = total, i
    for i in range(count):
        if bounds[i] > best or _is_seed(seeds, i):
            continue
        pruned = False
        for level in range(1, len(levels)):
            if _l1_capped(levels[level][i], q_levels[level], best) > best:
                pruned = True
                break
        if pruned:
            continue
        total = _l1_capped(exact[i], q_exact, best)
        computed += 1
        if total < best or (total == best and i < best_row):
            best = total
            best_row = i
    return best_row, best, computed


def group_matrix(rows: int, cols: int, block: int) -> np.ndarray:
    """(G, L) 0/1 matrix summing the regions of each block x block square of regions."""
    per_row = -(-cols // block)
    groups = (-(-rows // block)) * per_row
    matrix = np.zeros((groups, rows * cols), dtype=np.int64)
    for r in range(rows):
        for c in range(cols):
            matrix[(r // block) * per_row + c // block, r * cols + c] = 1
    return matrix


def level_blocks(rows: int, cols: int) -> list[int]:
    """Block sizes of the coarse levels, coarsest first: halves of the grid, then thirds.

    (Measured on 10^5 scenarios of a 10 x 10 grid: a whole-grid level prunes too little to pay
    for itself, and a third level costs more memory traffic than it saves.)
    """
    size = max(rows, cols)
    blocks = sorted({b for b in (-(-size // 2), -(-size // 3)) if 1 < b < size}, reverse=True)
    return blocks or [size]


@dataclass(frozen=True)
class Match:
    id: int
    distance: float
    computed: int  # candidates whose exact distance was (partly) accumulated


class SimilarityIndex:
    """Exact nearest stored scenario under D, for one region grid; append-only.

    Besides each scenario's embedding it keeps, per coarse level, the sums of every
    resolution block over squares of regions: the L1 distance of those sums is a lower bound of
    D (|a + b| <= |a| + |b|), and a finer level's bound is at least a coarser one's when its
    squares split the coarser ones (and a valid, if looser, bound otherwise).
    """

    def __init__(self, rows: int, cols: int, params: SimilarityParams = SimilarityParams()) -> None:
        self.embedder = Embedder(rows, cols, params)
        z_max = params.z_max
        groups = [np.kron(np.eye(z_max), group_matrix(rows, cols, b)) for b in level_blocks(rows, cols)]
        self._groups = [g.T.copy() for g in groups] or [np.ones((self.embedder.dimension, 1))]  # (dimension, G) each
        self._exact = np.empty((0, self.embedder.dimension), dtype=np.int32)
        self._levels = [np.empty((0, g.shape[1]), dtype=np.int32) for g in self._groups]
        self._ids = np.empty(0, dtype=np.int64)
        self._count = 0

    def __len__(self) -> int:
        return self._count

    @property
    def ids(self) -> np.ndarray:
        return self._ids[: self._count]

    def _coarse(self, emb: np.ndarray) -> list[np.ndarray]:
        """Exact integer group sums (float64 products are exact below 2^53; int32 holds them:
        the whole grid sums to at most 10 m/s x 100 regions x 2^20 < 2^31)."""
        as_float = emb.astype(np.float64)
        return [np.rint(as_float @ g).astype(np.int32) for g in self._groups]

    def add(self, ids: np.ndarray | list[int], winds: np.ndarray) -> None:
        """Append scenarios (ids in increasing order, as the store hands them out)."""
        winds = np.atleast_2d(np.asarray(winds, dtype=float))
        ids = np.asarray(ids, dtype=np.int64).ravel()
        if len(ids) == 0:
            return
        emb = self.embedder.embed(winds)
        end = self._count + len(ids)
        if end > len(self._ids):
            capacity = max(end, 2 * len(self._ids), 64)
            self._exact = _grown(self._exact, capacity)
            self._levels = [_grown(level, capacity) for level in self._levels]
            self._ids = _grown(self._ids, capacity)
        self._exact[self._count : end] = emb
        for table, coarse in zip(self._levels, self._coarse(emb)):
            table[self._count : end] = coarse
        self._ids[self._count : end] = ids
        self._count = end

    def nearest(self, wind: np.ndarray) -> Match | None:
        """The stored scenario closest to `wind` (lowest id among equals), or None if empty."""
        if self._count == 0:
            return None
        query = self.embedder.embed(np.asarray(wind, dtype=float))
        q_levels = tuple(level[0] for level in self._coarse(query[None, :]))
        row, best, computed = _search(tuple(self._levels), self._exact, self._count, q_levels, query)
        return Match(int(self._ids[row]), float(best) / SCALE, int(computed))

    @staticmethod
    def warm_up() -> None:
        """Load the compiled search kernels now, so the first real query is not timed with them."""
        index = SimilarityIndex(2, 2, SimilarityParams(z_max=1))
        index.add([1], np.zeros(4))
        index.nearest(np.zeros(4))

    def brute_force(self, wind: np.ndarray) -> Match | None:
        """The same answer by a full numpy scan (the reference and the benchmark's peer)."""
        if self._count == 0:
            return None
        query = self.embedder.embed(np.asarray(wind, dtype=float)).astype(np.int64)
        distances = np.abs(self._exact[: self._count].astype(np.int64) - query).sum(axis=1)
        row = int(np.argmin(distances))  # argmin returns the first, i.e. the lowest id, of equals
        return Match(int(self._ids[row]), distances[row] / SCALE, self._count)


def _grown(array: np.ndarray, capacity: int) -> np.ndarray:
    out = np.zeros((capacity,) + array.shape[1:], dtype=array.dtype)
    out[: len(array)] = array
    return out
