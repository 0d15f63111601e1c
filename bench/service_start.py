"""Starting the planning service over a big history (the scale issue): 10^6 scenarios in PostgreSQL.

Fills a fresh schema of a PostgreSQL database with N plans of the paper's mission (IV.C), each
with its own wind scenario of the wind model (successive snapshots over many seeds), written with
COPY. Then, each in a fresh process, the first query of a planning service (store opened, the
mission's index loaded, the nearest scenario found) and its resident memory, two ways:
  - ours: the service as shipped (the store streams the scenarios in batches from a server-side
    cursor, the index is reserved for the count and embeds batch by batch);
  - peer: the previous release's loading (every row fetched at once, one array per scenario,
    stacked, then added), into the same index.
Both must find the same nearest plan. The schema is dropped at the end.

Run: python bench/service_start.py [--url postgresql://postgres@127.0.0.1:5432/test] [--plans 1000000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "paper.toml"
PER_SEED = 100

FIRST_QUERY = """
import json, resource, sys, time
import numpy as np
began = time.perf_counter()
from planner.database import open_store
from planner.scenario import load_scenario
from planner.service import PlanningService
from planner.similarity import SimilarityIndex
url, how, wind = sys.argv[1], sys.argv[2], np.array(json.loads(sys.argv[3]))
scenario = load_scenario(sys.argv[4])
store = open_store(url, create=False)
service = PlanningService(store)
if how == "peer":
    mission = store.find_mission(service.mission_key(scenario)[0])
    rows = store._batches(store._PLANS + " ORDER BY p.id", (mission, 0), 10**9)  # everything at once
    fresh = [(pid, np.frombuffer(bytes(blob), dtype="<f8").copy()) for batch in rows for pid, r, c, blob in batch]
    index = SimilarityIndex(scenario.wind.rows, scenario.wind.cols)
    index.add([pid for pid, _ in fresh], np.vstack([s for _, s in fresh]))
    del fresh
    match = index.nearest(wind)
else:
    _, match = service.query(scenario, wind)
first = time.perf_counter() - began
again = time.perf_counter()
(index.nearest(wind) if how == "peer" else service.query(scenario, wind)[1])
with open("/proc/self/status") as status:
    rss = next(int(line.split()[1]) for line in status if line.startswith("VmRSS")) / 1024
print(json.dumps({"id": match.id, "distance": match.distance, "first_s": first, "again_s": time.perf_counter() - again,
                  "rss_mb": rss, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def fill(url: str, plans: int) -> np.ndarray:
    """Write `plans` plans of the paper's mission; returns a wind to query with."""
    from planner.database import open_store
    from planner.scenario import load_scenario
    from planner.service import mission_key
    from planner.wind import scenarios

    import psycopg

    scenario = load_scenario(SCENARIO)
    grid, params = scenario.regions, scenario.wind
    with open_store(url) as store:
        key, description = mission_key(scenario)
        mission = store.mission_id(key, description)
    now = time.time()
    with psycopg.connect(url, autocommit=True) as conn, conn.cursor() as cur:
        with cur.copy("COPY scenarios (rows, cols, speeds, created_at) FROM STDIN") as copy:
            for seed in range(-(-plans // PER_SEED)):
                for speeds in scenarios(params, grid, PER_SEED, seed)[: plans - seed * PER_SEED]:
                    copy.write_row((grid.rows, grid.cols, np.ascontiguousarray(speeds, dtype="<f8").tobytes(), now))
        cur.execute("INSERT INTO plans (mission_id, scenario_id, method, seconds, created_at) "
                    "SELECT %s, id, 'astar', 0.0, %s FROM scenarios ORDER BY id", (mission, now))
        cur.execute("ANALYZE")
    return scenarios(params, grid, 37, 10**7)[-1]


def first_query(url: str, how: str, wind: np.ndarray) -> dict:
    out = subprocess.run([sys.executable, "-c", FIRST_QUERY, url, how, json.dumps(wind.tolist()), str(SCENARIO)],
                         cwd=ROOT, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"the {how} process failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--url", default="postgresql://postgres@127.0.0.1:5432/test")
    parser.add_argument("--plans", type=int, default=1_000_000)
    args = parser.parse_args()
    import psycopg

    schema = f"bench_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(args.url, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    url = f"{args.url}?options=-csearch_path%3D{schema}"
    try:
        print(f"machine: {machine()}")
        began = time.perf_counter()
        wind = fill(url, args.plans)
        print(f"filled {args.plans} plans in {time.perf_counter() - began:.0f} s", flush=True)
        # numba's on-disk cache of the kernels, compiled once after an install or an edit, is not what this measures
        subprocess.run([sys.executable, "-c", "from planner.similarity import SimilarityIndex; SimilarityIndex.warm_up()"], cwd=ROOT, check=True)
        ours, peer = first_query(url, "ours", wind), first_query(url, "peer", wind)
        if (ours["id"], ours["distance"]) != (peer["id"], peer["distance"]):
            raise SystemExit(f"answers differ: ours {ours}, peer {peer}")
        print(f"{'':>6} {'first query s':>14} {'next ms':>8} {'RSS MB':>7} {'peak MB':>8}")
        for name, r in (("ours", ours), ("peer", peer)):
            print(f"{name:>6} {r['first_s']:>14.1f} {r['again_s'] * 1e3:>8.1f} {r['rss_mb']:>7.0f} {r['peak_mb']:>8.0f}")
        print(f"start: peer / ours {peer['first_s'] / ours['first_s']:.1f}x, peak memory ours / peer {ours['peak_mb'] / peer['peak_mb']:.2f}; "
              f"nearest plan {ours['id']} at D = {ours['distance']:.3f}; target: start at most 30 s, 4 GB resident")
    finally:
        with psycopg.connect(args.url, autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA {schema} CASCADE")


if __name__ == "__main__":
    main()
