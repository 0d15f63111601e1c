"""The secured multi-host recipe of docs/scale.md, rehearsed on network namespaces: the station's host (a
zenoh router and `gcs fly`) and two fleet hosts, each with its own member certificate and UAVs,
signed MAVLink and zenoh over mutual TLS between them. It flies the paper's IV.C."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.helpers import netns
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import stop_process
from utm_protocol import credentials
from utm_protocol.signing import new_key

pytestmark = [pytest.mark.fleet, pytest.mark.skipif(netns.available() is not None, reason=str(netns.available()))]

PAPER = SCENARIOS / "paper.toml"


def start(host: netns.Host, *args: str) -> subprocess.Popen:
    return subprocess.Popen(host.command(sys.executable, *args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


# 20x: every host keeps the shared clock on two cores (hosts are not in lockstep; one that could not
# keep up would fall behind the others' simulated time)
def fleet_host(host: netns.Host, member: str, only: list[int], router: str, station: str, keys, key, epoch: float, *extra: str):
    return start(host, "-m", "sim_vehicles", "fly", str(PAPER), "--speedup", "20", "--only", *map(str, only), "--epoch", f"{epoch:.3f}",
                 "--mavlink-host", station, "--signing-key", str(key), "--quiet", "--zenoh-tls", str(keys), "--zenoh-member", member,
                 "--zenoh-listen", f"tls/{host.address}:7447", "--zenoh-connect", router, *extra)


def test_the_paper_iv_c_flight_across_three_hosts_signed_and_over_mutual_tls(tmp_path):
    keys, key = tmp_path / "zenoh", tmp_path / "fleet.key"
    credentials.init(keys)
    credentials.issue(keys, "fleet-east", "fleet", [1, 2])
    credentials.issue(keys, "fleet-west", "fleet", [3])
    new_key(key)
    processes: list[subprocess.Popen] = []
    with netns.hosts(3) as (station_host, east, west):
        router = f"tls/{station_host.address}:7447"
        try:
            processes.append(start(station_host, "-m", "sim_vehicles", "router", "--listen", router, "--zenoh-tls", str(keys)))
            assert "access control" in processes[0].stdout.readline()
            epoch = time.time() + 4.0  # one simulated clock on both fleet hosts
            processes.append(fleet_host(east, "fleet-east", [1, 2], router, station_host.address, keys, key, epoch))
            processes.append(fleet_host(west, "fleet-west", [3], router, station_host.address, keys, key, epoch, "--no-obstacles"))
            out = tmp_path / "out"
            flown = subprocess.run(station_host.command(
                sys.executable, "-m", "gcs", "fly", str(PAPER), "--gcs-listen", station_host.address, "--signing-key", str(key),
                "--zenoh-tls", str(keys), "--zenoh-connect", router, "--speedup", "20", "--db", str(tmp_path / "h.sqlite"),
                "--out", str(out), "--quiet"), cwd=ROOT, capture_output=True, text=True, timeout=300)
            if flown.returncode != 0:
                for process in processes:
                    stop_process(process)
                said = [process.communicate() for process in processes]
                raise AssertionError(flown.stdout[-1500:] + flown.stderr[-1000:] + "".join(f"\n--- {o[-1500:]} {e[-1500:]}" for o, e in said))
            report = json.loads((out / "report.json").read_text())
            assert report["all_reached"] and {u["id"] for u in report["uavs"]} == {1, 2, 3}
            assert all(u["separation_violations"] == 0 and not u["entered_strong_wind"] for u in report["uavs"])
            assert report["bus_rejected"] == 0
        finally:
            for process in reversed(processes):
                stop_process(process)
                process.communicate()
