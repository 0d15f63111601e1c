"""Similarity search benchmark (issue: data-driven planning): exact pruned search vs a full scan.

Stores 10^3, 10^4 and 10^5 wind scenarios of the paper's 10 x 10 grid (successive snapshots of
the wind model over many seeds), then answers queries (new random snapshots, and perturbed
copies of stored ones) with our index and with brute-force scans over the same embeddings: a
numpy scan (chunked, so it is not slowed by a huge temporary) and scipy's cdist (cityblock).
Every answer is checked equal (same id, same distance); medians and ratios are printed.

Run: python bench/similarity.py [--sizes 1000 10000 100000] [--queries 60]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.distance import cdist

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, median_seconds, peak_rss_mb  # noqa: E402

from planner.similarity import SimilarityIndex  # noqa: E402
from planner.wind import RegionGrid, WindParams, scenarios  # noqa: E402

GRID = RegionGrid(10, 10, 0.0, 1000.0, 0.0, 1000.0)


def stored_scenarios(count: int) -> np.ndarray:
    return np.vstack([scenarios(WindParams(seed=s), GRID, 100) for s in range(-(-count // 100))])[:count]


def queries(stored: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    fresh = [scenarios(WindParams(seed=10**6 + i), GRID, int(rng.integers(1, 60)))[-1] for i in range(count // 2)]
    near = stored[rng.integers(0, len(stored), count - count // 2)].copy()
    near += rng.integers(-1, 2, near.shape) * (rng.random(near.shape) < 0.05)
    return np.vstack([fresh, np.clip(near, 0, 9)])


def numpy_scan(table: np.ndarray, query: np.ndarray) -> tuple[int, float]:
    best, best_row = np.inf, -1
    for start in range(0, len(table), 8192):
        d = np.abs(table[start : start + 8192] - query).sum(axis=1)
        row = int(np.argmin(d))
        if d[row] < best:
            best, best_row = d[row], start + row
    return best_row, best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    parser.add_argument("--queries", type=int, default=60)
    args = parser.parse_args()
    rng = np.random.default_rng(7)
    print(f"machine: {machine()}")
    print(f"{'stored':>8} {'ours ms':>9} {'numpy ms':>9} {'cdist ms':>9} {'best peer / ours':>17} {'exact dists':>12} {'build s':>8}")
    for size in args.sizes:
        stored = stored_scenarios(size)
        index = SimilarityIndex(10, 10)
        build_s, _ = median_seconds(lambda: None, 1)
        import time

        began = time.perf_counter()
        index.add(np.arange(1, size + 1), stored)
        build_s = time.perf_counter() - began
        table = index.embedder.embed(stored).astype(np.float64)  # the peers scan the same fixed-point embeddings
        index.nearest(stored[0])  # compiled kernels loaded
        ours_t, numpy_t, cdist_t, work = [], [], [], []
        for q in queries(stored, args.queries, rng):
            emb = index.embedder.embed(q).astype(np.float64)
            t_ours, match = median_seconds(lambda: index.nearest(q), 3)
            t_np, (row_np, d_np) = median_seconds(lambda: numpy_scan(table, emb), 1)
            t_cd, d_cd = median_seconds(lambda: cdist(emb[None, :], table, "cityblock")[0], 1)
            row_cd = int(np.argmin(d_cd))
            if not (match.id == row_np + 1 == row_cd + 1 and match.distance * index_scale() == d_np == d_cd[row_cd]):
                raise SystemExit(f"answers differ at {size}: ours {match}, numpy row {row_np} {d_np}, cdist row {row_cd} {d_cd[row_cd]}")
            ours_t.append(t_ours)
            numpy_t.append(t_np)
            cdist_t.append(t_cd)
            work.append(match.computed)
        med = lambda xs: float(np.median(xs))  # noqa: E731
        peer = min(med(numpy_t), med(cdist_t))
        print(f"{size:>8} {med(ours_t) * 1e3:>9.3f} {med(numpy_t) * 1e3:>9.2f} {med(cdist_t) * 1e3:>9.2f} {peer / med(ours_t):>16.1f}x "
              f"{np.mean(work) / size:>11.1%} {build_s:>8.2f}")
    print(f"peak RSS {peak_rss_mb():.0f} MB; target at 10^5 scenarios: under 5 ms per query and at least 10x faster than the scan")


def index_scale() -> float:
    from planner.similarity import SCALE

    return SCALE


if __name__ == "__main__":
    main()
