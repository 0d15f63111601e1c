"""More than 250 vehicles: MAVLink networks of 250 system ids, each on a station port of its own."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from pymavlink import mavutil

from tests.helpers.paths import ROOT, SCENARIOS
from utm_protocol.ports import Ports, network_of, networks_for, system_id_of, uav_id_of


def test_a_uav_id_is_a_system_id_on_its_network_and_back():
    for uav_id in (1, 2, 250, 251, 500, 501, 1000):
        network, system = network_of(uav_id), system_id_of(uav_id)
        assert 1 <= system <= 250 and uav_id_of(network, system) == uav_id
    assert [network_of(k) for k in (1, 250, 251, 1000)] == [0, 0, 1, 3]
    assert networks_for([3, 251, 7]) == 2 and networks_for(range(1, 1001)) == 4


def test_each_network_has_its_station_port_and_the_layout_checks_them():
    ports = Ports.from_base(20000, 1000)
    assert ports.gcs_port(0) == ports.gcs_remote and ports.gcs_port(3) == ports.gcs_remote + 3
    assert ports.for_instance(500, network=2)[0][2] == ports.gcs_port(2)
    ports.check(1000, networks=4)  # the moved layout has room for them
    assert {ports.gcs_port(n) for n in range(4)} <= ports.all_ports(1000, 4)
    Ports(api_remote_base=14560).check(1, networks=2)
    with pytest.raises(ValueError, match="network 1 and the api clients of vehicle 1"):
        Ports(api_remote_base=14551).check(1, networks=2)  # network 1's station port is vehicle 1's API port


@pytest.mark.fleet
def test_uav_1_and_uav_251_are_both_system_1_and_fly_on_their_own_networks(write_scenario, tmp_path):
    text = (SCENARIOS / "small.toml").read_text().replace("id = 3\n", "id = 251\n")
    scenario = write_scenario(text, "two-networks.toml")
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "gcs", "fly", str(scenario), "--spawn-sitl", "--speedup", "10", "--quiet",
                           "--db", str(tmp_path / "history.sqlite"), "--build-db", "4", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "2 MAVLink networks of 250" in done.stdout
    report = json.loads((out / "report.json").read_text())
    named = {u["id"]: (u["mavlink"]["network"], u["mavlink"]["system_id"], u["outcome"]) for u in report["uavs"]}
    assert named == {1: (0, 1, "completed"), 2: (0, 2, "completed"), 251: (1, 1, "completed")}
    for uav_id, system in ((1, 1), (251, 1)):  # each log holds its own vehicle's packets, both from system 1
        log = mavutil.mavlink_connection(str(out / f"uav{uav_id}.tlog"))
        beat = log.recv_match(type="GLOBAL_POSITION_INT")
        assert beat is not None and beat.get_srcSystem() == system
        log.close()
