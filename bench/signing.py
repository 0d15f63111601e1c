"""MAVLink 2 signing's cost (issue: trust): mission uploads and the fleet's real-time factor, signed and unsigned.

The peer is the same system without signing, measured in the same run: a `sim-vehicles` fleet
process (3 vehicles, MAVLink on loopback) and the station's client uploading, and reading back,
a 20-item mission to vehicle 1 again and again; then the fleet run flat out (straight avoider,
30 vehicles, every state on zenoh, telemetry streaming) for its real-time factor.

Run: python bench/signing.py [--uploads N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from sim import run_ours  # noqa: E402

from gcs.link import MavlinkClient  # noqa: E402
from gcs.mission import mission_items  # noqa: E402
from gcs.sitl import SpawnedFleet  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from utm_protocol.signing import new_key, read_key, secret_of  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def upload_times(key: Path | None, uploads: int) -> list[float]:
    scenario = load_scenario(ROOT / "scenarios" / "paper.toml")
    fleet = SpawnedFleet(scenario.path, 1.0, count=3, avoider="straight", extra=["--no-obstacles"], signing_key=key).start()
    client = MavlinkClient(fleet.gcs_port, secret=read_key(key) if key else None)
    try:
        client.wait_heartbeats([1], timeout=20)
        points = [(10.0 + 40 * k, 10.0 + 30 * k) for k in range(20)]
        items = mission_items(client.encoder, 1, points, scenario)
        times = []
        for _ in range(uploads):
            began = time.perf_counter()
            client.upload_mission(1, items)
            client.download_mission(1)
            times.append(time.perf_counter() - began)
        return times
    finally:
        client.close()
        fleet.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--uploads", type=int, default=30)
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds of each flat-out fleet run")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "fleet.key"
        new_key(key)
        unsigned, signed = upload_times(None, args.uploads), upload_times(key, args.uploads)
    print(f"20-item mission upload + read back: unsigned median {statistics.median(unsigned) * 1e3:.1f} ms, "
          f"signed {statistics.median(signed) * 1e3:.1f} ms ({statistics.median(signed) / statistics.median(unsigned):.2f}x)")
    plain, _ = run_ours(30, args.seconds, 1000.0, False)
    keyed, _ = run_ours(30, args.seconds, 1000.0, False, signing_secret=secret_of("bench signing key"))
    print(f"fleet of 30 flat out: real-time factor unsigned {plain:.1f}x, signed {keyed:.1f}x ({keyed / plain:.2f})")


if __name__ == "__main__":
    main()
