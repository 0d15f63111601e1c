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

The embedding is computed window by window (box sums of 2-D prefix sums, O(z_max L) per
scenario rather than the O(z_max L^2) matrix product), in compiled kernels that add 10^6
scenarios in seconds.

The search follows the paper's idea of bounds tightened resolution by resolution: summing an
embedding block over squares of regions gives a short vector whose L1 distance is a lower bound
of D (|a + b| <= |a| + |b|); squares of half and of a third of the grid make two ever tighter
bounds. The candidates with the smallest coarse bounds are measured first, so the best distance
is good early; every other candidate is dropped at the first bound above the best so far, and
the survivors' exact distances are abandoned as soon as they pass it. The rows are split
between the cores, each pruning against its own best so far; the merged answer is the same.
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


def window_shares(rows: int, cols: int, z: int) -> np.ndarray:
    """L x L: 1 / |phi(z, l)| where m is in phi(z, l), else 0; lambda(m, z) is column m's sum."""
    index = np.arange(rows * cols)
    r, c = index // cols, index % cols
    member = (np.abs(r[:, None] - r[None, :]) <= z) & (np.abs(c[:, None] - c[None, :]) <= z)  # m in phi(z, l)
    return member / member.sum(axis=1, keepdims=True)


@functools.lru_cache(maxsize=64)
def resolution_matrix(rows: int, cols: int, z: int) -> np.ndarray:
    """E_z as an L x L matrix: E_z[l, m] = 1/|phi(z, l)| / lambda(m, z) for m in phi(z, l) (read-only, cached)."""
    share = window_shares(rows, cols, z)
    matrix = share / share.sum(axis=0)[None, :]
    matrix.setflags(write=False)
    return matrix


def resolution_weights(params: SimilarityParams) -> np.ndarray:
    sigma = np.exp(-params.alpha * np.arange(params.z_max))
    return sigma / sigma.sum()


@numba.njit(cache=True, parallel=True)
def _embed(winds, rows, cols, inv_lambda, windows, factor, out):
    """out[n, z L + l] = rint(factor[z, l] * sum over m in phi(z, l) of winds[n, m] / lambda(m, z)):
    eq. (3)'s inner sums as box sums of 2-D prefix sums, window (r0, r1, c0, c1) = windows[z, l]."""
    regions = rows * cols
    for n in numba.prange(winds.shape[0]):
        prefix = np.zeros((rows + 1, cols + 1))
        for z in range(inv_lambda.shape[0]):
            for r in range(rows):
                run = 0.0
                for c in range(cols):
                    run += winds[n, r * cols + c] * inv_lambda[z, r * cols + c]
                    prefix[r + 1, c + 1] = prefix[r, c + 1] + run
            for l in range(regions):
                r0, r1, c0, c1 = windows[z, l, 0], windows[z, l, 1], windows[z, l, 2], windows[z, l, 3]
                box = prefix[r1, c1] - prefix[r0, c1] - prefix[r1, c0] + prefix[r0, c0]
                out[n, z * regions + l] = np.int32(np.rint(box * factor[z, l]))


class Embedder:
    """Maps wind vectors (length L) to fixed-point embeddings (length z_max * L): row block z of
    the embedding is SCALE * sigma_z E_z w (`resolution_matrix`), computed window by window."""

    def __init__(self, rows: int, cols: int, params: SimilarityParams = SimilarityParams()) -> None:
        self.rows, self.cols, self.params = rows, cols, params
        r, c = np.divmod(np.arange(rows * cols), cols)
        zs = np.arange(1, params.z_max + 1)[:, None]
        self._windows = np.stack([np.maximum(r - zs, 0), np.minimum(r + zs + 1, rows), np.maximum(c - zs, 0), np.minimum(c + zs + 1, cols)], axis=-1)
        sizes = (self._windows[..., 1] - self._windows[..., 0]) * (self._windows[..., 3] - self._windows[..., 2])  # |phi(z, l)|
        self._inv_lambda = np.stack([1.0 / window_shares(rows, cols, z).sum(axis=0) for z in range(1, params.z_max + 1)])  # 1 / lambda(m, z)
        self._factor = SCALE * resolution_weights(params)[:, None] / sizes

    @property
    def dimension(self) -> int:
        return self.params.z_max * self.rows * self.cols

    def embed(self, winds: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(N, L) or (L,) wind speeds -> int32 fixed-point embeddings (written into `out` if given)."""
        winds = np.asarray(winds, dtype=float)
        flat = np.ascontiguousarray(winds.reshape(-1, self.rows * self.cols))
        if out is None:
            out = np.empty((len(flat), self.dimension), dtype=np.int32)
        _embed(flat, self.rows, self.cols, self._inv_lambda, self._windows, self._factor, out.reshape(len(flat), self.dimension))
        return out.reshape(winds.shape[:-1] + (self.dimension,))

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
def _insert_seed(seeds, bounds, i):
    """Keep `seeds` the rows of the smallest bounds so far, in increasing order (-1: empty)."""
    j = seeds.shape[0] - 1
    if seeds[j] >= 0 and bounds[i] >= bounds[seeds[j]]:
        return
    while j > 0 and (seeds[j - 1] < 0 or bounds[i] < bounds[seeds[j - 1]]):
        seeds[j] = seeds[j - 1]
        j -= 1
    seeds[j] = i


@numba.njit(cache=True)
def _better(total, row, best, best_row):
    return total < best or (total == best and row < best_row)


@numba.njit(cache=True, parallel=True)
def _search(levels, exact, count, q_levels, q_exact, threads):
    """Exact argmin of the L1 distance over rows 0..count-1, pruning level by level.

    `levels` is a tuple of coarse group-sum tables, coarsest first; each gives a lower bound
    of the exact distance that the next one tightens. The rows are split into one contiguous
    part per thread: every part bounds its rows and keeps its own best seeds, the seeds of all
    parts give a first best, and every part then prunes against its own best so far. The answer
    does not depend on the split: it is the smallest distance, the lowest row among equals.
    Returns (row, distance, exact computations).
    """
    parts = max(1, min(threads, count))
    size = -(-count // parts)
    coarsest = levels[0]
    bounds = np.empty(count)
    part_seeds = np.full((parts, SEEDS), -1, dtype=np.int64)
    for t in numba.prange(parts):
        seeds = part_seeds[t]
        for i in range(t * size, min(count, (t + 1) * size)):
            bounds[i] = _l1(coarsest[i], q_levels[0])
            if seeds[SEEDS - 1] < 0 or bounds[i] < bounds[seeds[SEEDS - 1]]:
                _insert_seed(seeds, bounds, i)
    seeds = np.full(SEEDS, -1, dtype=np.int64)
    for t in range(parts):
        for k in range(SEEDS):
            if part_seeds[t, k] >= 0:
                _insert_seed(seeds, bounds, part_seeds[t, k])
    best_row = seeds[0]
    best = _l1(exact[best_row], q_exact)
    for k in range(1, SEEDS):
        i = seeds[k]
        if i >= 0:
            total = _l1_capped(exact[i], q_exact, best)
            if _better(total, i, best, best_row):
                best, best_row = total, i
    part_best = np.full(parts, best)
    part_row = np.full(parts, best_row)
    part_work = np.zeros(parts, dtype=np.int64)
    for t in numba.prange(parts):
        local_best, local_row, work = best, best_row, 0
        for i in range(t * size, min(count, (t + 1) * size)):
            if bounds[i] > local_best:
                continue
            pruned = False
            for level in range(1, len(levels)):
                if _l1_capped(levels[level][i], q_levels[level], local_best) > local_best:
                    pruned = True
                    break
            if pruned:
                continue
            total = _l1_capped(exact[i], q_exact, local_best)
            work += 1
            if _better(total, i, local_best, local_row):
                local_best, local_row = total, i
        part_best[t], part_row[t], part_work[t] = local_best, local_row, work
    for t in range(parts):
        if _better(part_best[t], part_row[t], best, best_row):
            best, best_row = part_best[t], part_row[t]
    return best_row, best, part_work.sum() + SEEDS


def square_of(rows: int, cols: int, z_max: int, block: int) -> np.ndarray:
    """For every embedding entry (z_max blocks of rows x cols regions), the index of its
    resolution block's block x block square of regions (row-major squares, clipped at the border)."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    per_row, groups = -(-cols // block), -(-rows // block) * -(-cols // block)
    square = (r // block) * per_row + c // block
    return (np.arange(z_max)[:, None] * groups + square[None, :]).ravel()


@numba.njit(cache=True, parallel=True)
def block_sums(emb, square, out):
    """out[n, g] = the sum of emb[n, k] over the entries k of square g: exact, and int32 holds it
    (the whole grid sums to at most 10 m/s x 100 regions x 2^20 < 2^31)."""
    for n in numba.prange(emb.shape[0]):
        acc = np.zeros(out.shape[1], dtype=np.int64)
        for k in range(emb.shape[1]):
            acc[square[k]] += emb[n, k]
        for g in range(out.shape[1]):
            out[n, g] = acc[g]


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

    CHUNK = 16384  # scenarios embedded per kernel call, straight into the tables

    def __init__(self, rows: int, cols: int, params: SimilarityParams = SimilarityParams()) -> None:
        self.embedder = Embedder(rows, cols, params)
        self._squares = [square_of(rows, cols, params.z_max, b) for b in level_blocks(rows, cols)]
        self._exact = np.empty((0, self.embedder.dimension), dtype=np.int32)
        self._levels = [np.empty((0, int(sq.max()) + 1), dtype=np.int32) for sq in self._squares]
        self._ids = np.empty(0, dtype=np.int64)
        self._count = 0

    def __len__(self) -> int:
        return self._count

    @property
    def ids(self) -> np.ndarray:
        return self._ids[: self._count]

    @property
    def embeddings(self) -> np.ndarray:
        """The stored fixed-point embeddings, one row per scenario in id order (a read-only view)."""
        view = self._exact[: self._count]
        view.flags.writeable = False
        return view

    @property
    def nbytes(self) -> int:
        """Memory held by the tables (capacity included)."""
        return self._exact.nbytes + self._ids.nbytes + sum(level.nbytes for level in self._levels)

    def _coarse(self, emb: np.ndarray, out: list[np.ndarray] | None = None) -> list[np.ndarray]:
        out = out or [np.empty((len(emb), level.shape[1]), dtype=np.int32) for level in self._levels]
        for square, table in zip(self._squares, out):
            block_sums(emb, square, table)
        return out

    def reserve(self, capacity: int) -> None:
        """Make room for `capacity` scenarios in all, so that loading a known count never copies."""
        if capacity > len(self._ids):
            self._exact = _grown(self._exact, capacity)
            self._levels = [_grown(level, capacity) for level in self._levels]
            self._ids = _grown(self._ids, capacity)

    def add(self, ids: np.ndarray | list[int], winds: np.ndarray) -> None:
        """Append scenarios (ids in increasing order, as the store hands them out)."""
        winds = np.atleast_2d(np.asarray(winds, dtype=float))
        ids = np.asarray(ids, dtype=np.int64).ravel()
        end = self._count + len(ids)
        if end > len(self._ids):
            self.reserve(max(end, len(self._ids) + len(self._ids) // 2, 64))
        for start in range(0, len(ids), self.CHUNK):
            rows = slice(self._count + start, self._count + min(start + self.CHUNK, len(ids)))
            emb = self.embedder.embed(winds[start : start + self.CHUNK], out=self._exact[rows])
            self._coarse(emb, [level[rows] for level in self._levels])
        self._ids[self._count : end] = ids
        self._count = end

    def nearest(self, wind: np.ndarray) -> Match | None:
        """The stored scenario closest to `wind` (lowest id among equals), or None if empty."""
        if self._count == 0:
            return None
        query = self.embedder.embed(np.asarray(wind, dtype=float))
        q_levels = tuple(level[0] for level in self._coarse(query[None, :]))
        row, best, computed = _search(tuple(self._levels), self._exact, self._count, q_levels, query, numba.get_num_threads())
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
        distances = np.abs(self.embeddings.astype(np.int64) - query).sum(axis=1)
        row = int(np.argmin(distances))  # argmin returns the first, i.e. the lowest id, of equals
        return Match(int(self._ids[row]), distances[row] / SCALE, self._count)


def _grown(array: np.ndarray, capacity: int) -> np.ndarray:
    out = np.zeros((capacity,) + array.shape[1:], dtype=array.dtype)
    out[: len(array)] = array
    return out
