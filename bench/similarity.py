"""Similarity search benchmark (data-driven planning, the scale issue): exact pruned search vs a full scan.

Stores 10^3 ... 10^6 wind scenarios of the paper's 10 x 10 grid (successive snapshots of the
wind model over many seeds), then answers queries (new snapshots of unseen seeds, and perturbed
copies of stored ones) with our index and with brute-force scans over the same embeddings: a
numpy scan (chunked, so it is not slowed by a huge temporary) and scipy's cdist (cityblock) up
to 10^5, and at 10^6, where a float64 copy of the table for cdist would take 6.4 GB, the numpy
scan of the index's own int32 table. Every answer is checked equal (same id, same distance).
Memory: the index's tables, and this process's resident set after building (the scenarios are
not kept: a stored one is regenerated from its seed when a query needs it).

Run: python bench/similarity.py [--sizes 1000 10000 100000 1000000] [--queries 60]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numba
import numpy as np
from scipy.spatial.distance import cdist

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, median_seconds, peak_rss_mb  # noqa: E402

from planner.similarity import SCALE, SimilarityIndex  # noqa: E402
from planner.wind import RegionGrid, WindParams, scenarios  # noqa: E402

GRID = RegionGrid(10, 10, 0.0, 1000.0, 0.0, 1000.0)
PER_SEED = 100  # snapshots per seed of the wind model
CDIST_UP_TO = 100_000


def seed_scenarios(seed: int) -> np.ndarray:
    return scenarios(WindParams(seed=seed), GRID, PER_SEED)


def build(size: int) -> tuple[SimilarityIndex, float]:
    """An index of the first `size` stored scenarios (ids 1..size), and the seconds its adds took."""
    index = SimilarityIndex(GRID.rows, GRID.cols)
    index.reserve(size)
    spent = 0.0
    for seed in range(-(-size // PER_SEED)):
        batch = seed_scenarios(seed)[: size - seed * PER_SEED]
        began = time.perf_counter()
        index.add(np.arange(seed * PER_SEED + 1, seed * PER_SEED + len(batch) + 1), batch)
        spent += time.perf_counter() - began
    return index, spent


def queries(size: int, count: int, rng: np.random.Generator) -> np.ndarray:
    fresh = [scenarios(WindParams(seed=10**7 + i), GRID, int(rng.integers(1, 60)))[-1] for i in range(count // 2)]
    near = []
    for row in rng.integers(0, size, count - count // 2):
        stored = seed_scenarios(int(row) // PER_SEED)[int(row) % PER_SEED]
        near.append(np.clip(stored + rng.integers(-1, 2, stored.shape) * (rng.random(stored.shape) < 0.05), 0, 9))
    return np.vstack(fresh + near)


def numpy_scan(table: np.ndarray, query: np.ndarray) -> tuple[int, float]:
    best, best_row = np.inf, -1
    for start in range(0, len(table), 8192):
        d = np.abs(table[start : start + 8192].astype(np.int64) - query).sum(axis=1)
        row = int(np.argmin(d))
        if d[row] < best:
            best, best_row = d[row], start + row
    return best_row, float(best)


def resident_mb() -> float:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS")) / 1024.0


def measure(size: int, count: int, rng: np.random.Generator) -> str:
    """One row of the table: build an index of `size` scenarios, answer `count` queries with it and the peers."""
    index, build_s = build(size)
    rss = resident_mb()
    table = index.embeddings
    as_float = table.astype(np.float64) if size <= CDIST_UP_TO else None
    ours_t, numpy_t, cdist_t, work = [], [], [], []
    for q in queries(size, count, rng):
        emb = index.embedder.embed(q).astype(np.int64)
        t_ours, match = median_seconds(lambda: index.nearest(q), 3)
        t_np, (row_np, d_np) = median_seconds(lambda: numpy_scan(table, emb), 1)
        if not (match.id == row_np + 1 and match.distance * SCALE == d_np):
            raise SystemExit(f"answers differ at {size}: ours {match}, numpy row {row_np} {d_np}")
        if as_float is not None:
            t_cd, d_cd = median_seconds(lambda: cdist(emb[None, :].astype(np.float64), as_float, "cityblock")[0], 1)
            if not (int(np.argmin(d_cd)) == row_np and d_cd[row_np] == d_np):
                raise SystemExit(f"cdist differs at {size}: row {int(np.argmin(d_cd))} {d_cd.min()}")
            cdist_t.append(t_cd)
        ours_t.append(t_ours)
        numpy_t.append(t_np)
        work.append(match.computed)
    med = lambda xs: float(np.median(xs))  # noqa: E731
    peer = min(med(numpy_t), med(cdist_t)) if cdist_t else med(numpy_t)
    cd = f"{med(cdist_t) * 1e3:>9.2f}" if cdist_t else f"{'-':>9}"
    return (f"{size:>8} {med(ours_t) * 1e3:>8.2f} {np.percentile(ours_t, 90) * 1e3:>7.2f} {med(numpy_t) * 1e3:>9.1f} {cd} "
            f"{peer / med(ours_t):>16.1f}x {np.mean(work) / size:>11.1%} {build_s:>6.2f} {index.nbytes / 2**20:>10.0f} {rss:>7.0f}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--queries", type=int, default=60)
    args = parser.parse_args()
    rng = np.random.default_rng(7)
    print(f"machine: {machine()}; numba threads: {numba.get_num_threads()}")
    print(f"{'stored':>8} {'ours ms':>8} {'p90 ms':>7} {'numpy ms':>9} {'cdist ms':>9} {'best peer / ours':>17} "
          f"{'exact dists':>12} {'add s':>6} {'tables MB':>10} {'RSS MB':>7}")
    SimilarityIndex.warm_up()
    for size in args.sizes:
        print(measure(size, args.queries, rng), flush=True)
    print(f"peak RSS {peak_rss_mb():.0f} MB; targets: 10^5 under 5 ms per query and at least 10x the scan; "
          "10^6 at most 20 ms per query and 4 GB resident")


if __name__ == "__main__":
    main()
