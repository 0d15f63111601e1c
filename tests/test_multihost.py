"""The README's secured multi-host recipe on two network namespaces: a station host (zenoh router and
`gcs fly`) and a fleet host (`sim-vehicles`), signed MAVLink and zenoh over mutual TLS between them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.helpers import netns
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import free_base_port, free_port, stop_process
from utm_protocol import credentials
from utm_protocol.ports import Ports
from utm_protocol.signing import new_key

pytestmark = [pytest.mark.fleet, pytest.mark.skipif(netns.available() is not None, reason=str(netns.available()))]

SMALL = SCENARIOS / "small.toml"


def start(host: netns.Host, *args: str) -> subprocess.Popen:
    return subprocess.Popen(host.command(sys.executable, *args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_fleet_on_another_host_flies_for_the_station_signed_and_over_mutual_tls(tmp_path):
    keys, key = tmp_path / "zenoh", tmp_path / "fleet.key"
    credentials.init(keys)
    credentials.issue(keys, "fleet-b", "fleet", [1, 2, 3])
    new_key(key)
    base = free_base_port()
    ports = Ports.from_base(base, 3)
    router_port, fleet_port = free_port(), free_port()
    processes: list[subprocess.Popen] = []
    with netns.two_hosts() as (station_host, fleet_host):
        router = f"tls/{station_host.address}:{router_port}"
        try:
            processes.append(start(station_host, "-m", "sim_vehicles", "router", "--listen", router, "--zenoh-tls", str(keys)))
            assert "access control" in processes[0].stdout.readline()
            processes.append(start(fleet_host, "-m", "sim_vehicles", "fly", str(SMALL), "--speedup", "20", "--base-port", str(base),
                                   "--mavlink-host", station_host.address, "--signing-key", str(key), "--quiet",
                                   "--zenoh-tls", str(keys), "--zenoh-member", "fleet-b",
                                   "--zenoh-listen", f"tls/{fleet_host.address}:{fleet_port}", "--zenoh-connect", router))
            out = tmp_path / "out"
            flown = subprocess.run(station_host.command(
                sys.executable, "-m", "gcs", "fly", str(SMALL), "--gcs-port", str(ports.gcs_remote), "--gcs-listen", station_host.address,
                "--signing-key", str(key), "--zenoh-tls", str(keys), "--zenoh-connect", router, "--speedup", "20",
                "--db", str(tmp_path / "h.sqlite"), "--out", str(out), "--quiet"), cwd=ROOT, capture_output=True, text=True, timeout=240)
            assert flown.returncode == 0, flown.stdout[-2000:] + flown.stderr[-2000:]
            report = json.loads((out / "report.json").read_text())
            assert report["all_reached"] and {u["id"] for u in report["uavs"]} == {1, 2, 3}
            assert report["bus_rejected"] == 0
        finally:
            for process in reversed(processes):
                stop_process(process)
                process.communicate()
