"""The secure default: both sides use the user's keys once `gcs keys init` made them; without keys they
run open on loopback only and say so in one line; a key others may read is refused."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest

from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import free_base_port, free_port, stop_process
from utm_protocol.ports import Ports

SMALL = SCENARIOS / "small.toml"


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_keys_init_force_makes_every_key_private_again(user_home):
    assert run("gcs", "keys", "init").returncode == 0
    config = user_home / "xdg_config_home" / "utm-groundstation"
    secrets = [config / "fleet.key", *(config / "zenoh").glob("*.key")]
    for path in [*secrets, config, config / "zenoh"]:
        os.chmod(path, 0o755 if path.is_dir() else 0o644)
    result = run("gcs", "keys", "init", "--force")
    assert result.returncode == 0, result.stderr
    assert all(mode(p) == 0o600 for p in secrets) and len(secrets) == 5
    assert mode(config) == 0o700 and mode(config / "zenoh") == 0o700


def test_a_key_file_others_may_read_is_refused_in_one_line(user_home, tmp_path):
    key = tmp_path / "fleet.key"
    key.write_text("a passphrase\n")
    os.chmod(key, 0o644)
    for command in (("gcs", "fly", str(SMALL), "--signing-key", str(key), "--quiet", "--connect-timeout", "1"),
                    ("sim_vehicles", "fly", str(SMALL), "--signing-key", str(key), "--quiet")):
        result = run(*command)
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and "readable by others (mode 0644)" in result.stderr, result.stderr


@pytest.mark.fleet
def test_without_keys_the_vehicles_run_open_and_say_so_once(user_home):
    base = free_base_port()
    command = [sys.executable, "-m", "sim_vehicles", "fly", str(SMALL), "--base-port", str(base), "--quiet", "--duration", "1",
               "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    said = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=120)
    quiet = subprocess.run([*command, "--insecure"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert said.returncode == quiet.returncode == 0, said.stderr + quiet.stderr
    warnings = [line for line in said.stderr.splitlines() if "runs open on loopback" in line]
    assert len(warnings) == 1 and "MAVLink unsigned and zenoh without TLS" in warnings[0] and "gcs keys init" in warnings[0]
    assert "runs open" not in quiet.stderr


@pytest.mark.fleet
def test_the_two_terminal_recipe_flies_signed_with_the_users_keys(user_home, tmp_path):
    """`gcs keys init`, then `sim-vehicles fly` in one terminal and `gcs fly` in another: both sign and use TLS
    without being told (once, the station dropped the vehicles' unsigned heartbeats: "no heartbeat within 20 s")."""
    assert run("gcs", "keys", "init").returncode == 0
    base, zenoh = free_base_port(), f"tls/127.0.0.1:{free_port()}"
    vehicles = subprocess.Popen([sys.executable, "-m", "sim_vehicles", "fly", str(SMALL), "--speedup", "20", "--base-port", str(base),
                                 "--zenoh-listen", zenoh, "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        station = run("gcs", "fly", str(SMALL), "--gcs-port", str(Ports.from_base(base, 3).gcs_remote), "--zenoh-connect", zenoh,
                      "--db", str(tmp_path / "h.sqlite"), "--out", str(tmp_path / "out"), "--quiet", "--speedup", "20", timeout=300)
    finally:
        stop_process(vehicles)
    out, err = vehicles.communicate()
    assert station.returncode == 0, station.stdout[-2000:] + station.stderr[-2000:]
    assert "runs open" not in station.stderr and "runs open" not in err
    assert "TLS as member 'fleet'" in out
