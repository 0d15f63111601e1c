"""A* benchmark (issue: planner core): our compiled search against scikit-image's MCP_Geometric.

1000 m x 1000 m at beta = 1 m (10^6 cells), a seeded map with about 30% of the cells blocked in
blobs plus the paper's wind field (scenarios/paper.toml), the paper's three UAVs. MCP_Geometric
(a Cython Dijkstra) cuts corners, so for the equality check and the timed comparison ours runs
with corner cutting allowed too; our default move rule (no corner cutting) and the plain
(no jump points) A* kernel are timed as well, and all must give the same optimal length.

Run: python bench/astar.py [--repeats N]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, median_seconds, peak_rss_mb  # noqa: E402

from planner.astar import HEURISTICS, astar_kernel  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def blob_map(seed: int, shape: tuple[int, int], fraction: float) -> np.ndarray:
    noise = ndimage.gaussian_filter(np.random.default_rng(seed).standard_normal(shape), sigma=12)
    return noise > np.quantile(noise, 1.0 - fraction)


def clear_disk(blocked: np.ndarray, row: int, col: int, radius: int) -> None:
    r0, r1 = max(row - radius, 0), min(row + radius + 1, blocked.shape[0])
    c0, c1 = max(col - radius, 0), min(col + radius + 1, blocked.shape[1])
    rr, cc = np.ogrid[r0:r1, c0:c1]
    blocked[r0:r1, c0:c1] &= (rr - row) ** 2 + (cc - col) ** 2 > radius**2


def cell_path_length(cells: np.ndarray, nx: int) -> float:
    rows, cols = cells // nx, cells % nx
    return float(np.hypot(np.diff(rows), np.diff(cols)).sum())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()

    scenario = load_scenario(ROOT / "scenarios" / "paper.toml")
    wind = scenario.current_wind()
    space = scenario.world.free_space(wind, 0.6)
    grid = space.grid
    ends = [(grid.cell_of(*u.start), grid.cell_of(*u.goal)) for u in scenario.uavs]
    tasks = [(u.id, s[0] * grid.nx + s[1], g[0] * grid.nx + g[1]) for u, (s, g) in zip(scenario.uavs, ends)]
    for seed in range(args.seed, args.seed + 100):  # the first seeded map on which every UAV has a path
        blobs = blob_map(seed, space.blocked.shape, 0.30)
        for s, g in ends:
            clear_disk(blobs, *s, 3)
            clear_disk(blobs, *g, 3)
        blocked = space.blocked | blobs
        if all(len(astar_kernel(blocked, a, b, 1.0, 0, False)[0]) for _, a, b in tasks):
            break
    print(f"machine: {machine()}")
    print(f"map: {grid.ny} x {grid.nx} cells at beta = {grid.beta:g} m, {blocked.mean():.1%} blocked (blobs + {len(scenario.world.strong_regions(wind))} strong-wind regions)")

    octile = HEURISTICS["octile"]
    for search in ("jps", "astar"):  # compile / load the cache
        astar_kernel(blocked, tasks[0][1], tasks[0][2], 1.0, octile, True, search)
    rss_before_peer = peak_rss_mb()

    from skimage.graph import MCP_Geometric

    costs = np.where(blocked, -1.0, 1.0)
    print(f"{'UAV':>4} {'ours cut ms':>12} {'ours no-cut ms':>15} {'plain A* ms':>12} {'MCP ms':>9} {'MCP/ours':>9} {'length (both)':>14}")
    ours_cut, ours_rule, plain, peer = [], [], [], []
    for uav_id, start, goal in tasks:
        t_cut, (cells, _) = median_seconds(lambda: astar_kernel(blocked, start, goal, 1.0, octile, True), args.repeats)
        t_rule, _ = median_seconds(lambda: astar_kernel(blocked, start, goal, 1.0, octile, False), args.repeats)
        t_plain, (plain_cells, _) = median_seconds(lambda: astar_kernel(blocked, start, goal, 1.0, octile, True, "astar"), args.repeats)

        def run_mcp():
            mcp = MCP_Geometric(costs, fully_connected=True)
            cumulative, _ = mcp.find_costs([divmod(start, grid.nx)], [divmod(goal, grid.nx)])
            return cumulative[divmod(goal, grid.nx)]

        t_mcp, mcp_length = median_seconds(run_mcp, max(1, args.repeats // 2))
        ours = cell_path_length(cells, grid.nx)
        for label, length in (("MCP_Geometric", mcp_length), ("plain A*", cell_path_length(plain_cells, grid.nx))):
            if not math.isclose(ours, length, rel_tol=1e-6):
                raise SystemExit(f"UAV {uav_id}: lengths differ, ours {ours:.6f} vs {label} {length:.6f}")
        ours_cut.append(t_cut)
        ours_rule.append(t_rule)
        plain.append(t_plain)
        peer.append(t_mcp)
        print(f"{uav_id:>4} {t_cut * 1e3:>12.1f} {t_rule * 1e3:>15.1f} {t_plain * 1e3:>12.1f} {t_mcp * 1e3:>9.1f} {t_mcp / t_cut:>8.1f}x {ours:>14.2f}")
    med = lambda xs: float(np.median(xs))  # noqa: E731
    print(f"median per-UAV search: ours (jump points) {med(ours_cut) * 1e3:.1f} ms with corner cutting as MCP, "
          f"{med(ours_rule) * 1e3:.1f} ms with our default move rule; plain A* {med(plain) * 1e3:.1f} ms; "
          f"MCP_Geometric {med(peer) * 1e3:.1f} ms; MCP / ours = {med(peer) / med(ours_cut):.1f}x")
    print(f"peak RSS: {rss_before_peer:.0f} MB after our A* runs (before importing the peer), {peak_rss_mb():.0f} MB at the end")
    print("targets: median <= 30 ms, >= 5x faster than MCP_Geometric, peak memory < 300 MB; the paper reports 183 s for three UAVs")


if __name__ == "__main__":
    main()
