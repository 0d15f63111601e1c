"""Zenoh credentials (`gcs keys init` / `issue`) and the access control made from their roster."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys

import pytest

from tests.helpers.paths import ROOT, SCENARIOS
from utm_protocol import access, credentials
from utm_protocol.bus import make_config


def run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env={**os.environ, **(env or {})})


def one_clear_line(result: subprocess.CompletedProcess, *words: str) -> None:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    for word in words:
        assert word in result.stderr, result.stderr


def test_init_makes_a_ca_and_the_default_members_with_private_keys(tmp_path):
    members = credentials.init(tmp_path / "z")
    assert [(m.name, m.role, m.vehicles) for m in members] == [("station", "station", None), ("fleet", "fleet", None), ("router", "router", None)]
    for name in ("ca", "station", "fleet", "router"):
        assert stat.S_IMODE((tmp_path / "z" / f"{name}.key").stat().st_mode) == 0o600
    creds = credentials.load(tmp_path / "z", "fleet")
    assert creds.certificate.name == "fleet.pem" and creds.member.role == "fleet"
    with pytest.raises(FileExistsError):
        credentials.init(tmp_path / "z")


def test_a_certificate_must_be_the_members_own_and_of_this_ca(tmp_path):
    credentials.init(tmp_path / "z")
    credentials.init(tmp_path / "other")
    with pytest.raises(ValueError, match="no member 'nobody'"):
        credentials.load(tmp_path / "z", "nobody")
    shutil.copy(tmp_path / "z" / "fleet.pem", tmp_path / "z" / "station.pem")  # fleet's certificate as the station's
    with pytest.raises(ValueError, match="issued to \\['fleet'\\]"):
        credentials.load(tmp_path / "z", "station")
    shutil.copy(tmp_path / "other" / "fleet.pem", tmp_path / "z" / "fleet.pem")  # right name, another CA
    with pytest.raises(ValueError, match="not issued by"):
        credentials.load(tmp_path / "z", "fleet")
    with pytest.raises(ValueError, match="is a router, not a fleet"):
        credentials.for_tool(tmp_path / "z", "router", "fleet")
    (tmp_path / "z" / "members.toml").write_text("[members.x]\nrole = 'pilot'\n")
    with pytest.raises(ValueError, match="role must be one of"):
        credentials.load(tmp_path / "z", "x")


def test_a_fleet_member_may_publish_only_its_own_vehicles(tmp_path):
    credentials.init(tmp_path / "z")
    member = credentials.issue(tmp_path / "z", "fleet-b", "fleet", [6, 4])
    assert member.vehicles == (4, 6)
    assert credentials.load(tmp_path / "z", "fleet-b").member == member  # the roster keeps it
    rules = {r["id"]: r for r in access.rules_for(member)}
    assert rules["fleet-b: its vehicles"]["key_exprs"] == ["utm/vehicle/4/**", "utm/vehicle/6/**", "utm/obstacle/**"]
    assert rules["fleet-b: its liveliness"]["key_exprs"][:2] == ["utm/alive/vehicle/4", "utm/alive/vehicle/6"]
    station_rules = access.rules_for(credentials.Member("station", "station"))
    assert not any("put" in r["messages"] and any(k.startswith("utm/vehicle") for k in r["key_exprs"]) for r in station_rules)
    config = access.acl_config(credentials.read_roster(tmp_path / "z"))
    assert config["default_permission"] == "deny"
    assert {s["cert_common_names"][0] for s in config["subjects"]} == {"station", "fleet", "router", "fleet-b"}
    with pytest.raises(ValueError, match="only a fleet"):
        credentials.issue(tmp_path / "z", "s2", "station", [1])


def test_listening_beyond_loopback_needs_credentials_and_credentials_need_tls(tmp_path):
    with pytest.raises(ValueError, match="listens beyond loopback"):
        make_config(["tcp/0.0.0.0:7447"])
    make_config(["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"])  # loopback: fine
    credentials.init(tmp_path / "z")
    creds = credentials.load(tmp_path / "z", "station")
    with pytest.raises(ValueError, match="every endpoint is tls/"):
        make_config([], ["tcp/127.0.0.1:7447"], credentials=creds)
    make_config(["tls/0.0.0.0:7447"], credentials=creds)  # secured: any interface


def test_keys_commands_write_once_and_say_what_is_wrong(tmp_path):
    key, directory = tmp_path / "fleet.key", tmp_path / "zenoh"
    made = run("-m", "gcs", "keys", "init", "--key", str(key), "--zenoh-dir", str(directory))
    assert made.returncode == 0 and key.is_file() and (directory / "members.toml").is_file(), made.stderr
    one_clear_line(run("-m", "gcs", "keys", "init", "--key", str(key), "--zenoh-dir", str(directory)), "exists already", "--force")
    issued = run("-m", "gcs", "keys", "issue", "fleet-b", "--role", "fleet", "--vehicles", "4", "--zenoh-dir", str(directory))
    assert issued.returncode == 0 and "fleet-b" in (directory / "members.toml").read_text(), issued.stderr
    one_clear_line(run("-m", "gcs", "keys", "issue", "fleet-b", "--role", "fleet", "--zenoh-dir", str(directory)), "exists already")
    one_clear_line(run("-m", "gcs", "keys", "issue", "Bad_Name", "--role", "fleet", "--zenoh-dir", str(directory)), "member name")
    one_clear_line(run("-m", "sim_vehicles", "fly", str(SCENARIOS / "small.toml"), "--zenoh-tls", str(tmp_path / "nope")),
                   "--zenoh-tls", "members.toml")
    one_clear_line(run("-m", "sim_vehicles", "fly", str(SCENARIOS / "small.toml"), "--zenoh-listen", "tcp/0.0.0.0:7447"),
                   "beyond loopback")
    one_clear_line(run("-m", "gcs", "fly", str(SCENARIOS / "small.toml"), "--zenoh-tls", str(directory), "--zenoh-member", "fleet"),
                   "is a fleet, not a station")


def test_mavlink_beyond_loopback_needs_signing(tmp_path):
    small = str(SCENARIOS / "small.toml")
    one_clear_line(run("-m", "sim_vehicles", "fly", small, "--mavlink-host", "10.0.0.2"), "beyond loopback", "--signing-key")
    one_clear_line(run("-m", "gcs", "fly", small, "--gcs-listen", "0.0.0.0", "--no-signing"), "beyond loopback", "signing")
    from utm_protocol.ports import Ports, is_loopback

    assert Ports().towards("10.0.0.2").bind == "0.0.0.0" and Ports().towards("127.0.0.2").bind == "127.0.0.1"
    assert is_loopback("localhost") and is_loopback("::1") and not is_loopback("10.0.0.2") and not is_loopback("0.0.0.0")
