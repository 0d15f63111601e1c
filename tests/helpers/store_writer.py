"""A separate process that writes plans into a store: `python -m tests.helpers.store_writer URL COUNT TAG [PATHS]`.

COUNT < 0 writes until killed. Each plan carries PATHS paths (default 3), all of the same mission.
"""

from __future__ import annotations

import sys

import numpy as np

from planner.database import PathRecord, open_store


def main() -> None:
    url, count, tag = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    paths_per_plan = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    rng = np.random.default_rng(abs(hash(tag)) % 2**32)
    with open_store(url) as store:
        mission = store.mission_id("shared-mission", {"name": "concurrency", "beta": 1.0, "uavs": []})
        print("ready", flush=True)
        i = 0
        while count < 0 or i < count:
            paths = [PathRecord(u, rng.random((50, 2)) * 100, 1.0, "astar") for u in range(1, paths_per_plan + 1)]
            store.insert_plan(mission, 10, 10, rng.integers(0, 10, 100).astype(float), paths, 0.01)
            i += 1


if __name__ == "__main__":
    main()
