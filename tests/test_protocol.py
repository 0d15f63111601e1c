"""The contract package: strict decoding, formatter/parser pairs, and the import boundary."""

from __future__ import annotations

import ast
import json
import time

import numpy as np
import pytest

from tests.helpers.mavlink import wait_for
from tests.helpers.processes import resident_mb
from tests.helpers.paths import ROOT, SCENARIOS
from utm_protocol import modes, statustext
from utm_protocol.messages import (Forecast, MessageError, Mission, State, _decode_state_checked, decode_forecast, decode_mission, decode_state,
                                   encode_forecast, encode_mission, encode_state)

GOOD_STATE = {"v": 1, "kind": "vehicle", "id": 2, "t": 1.5, "p": [1.0, 2.0], "vel": [0.5, -0.5], "r": 0.6,
              "status": "flying", "tracked": [["vehicle", 1], ["obstacle", 1]]}


def test_state_round_trip():
    s = State("vehicle", 3, 12.25, np.array([1.5, -2.0]), np.array([0.1, 0.2]), 0.6, "flying", (("obstacle", 1),))
    back = decode_state(encode_state(s))
    assert (back.kind, back.id, back.t, back.radius, back.status, back.tracked) == ("vehicle", 3, 12.25, 0.6, "flying", (("obstacle", 1),))
    assert back.position.tolist() == [1.5, -2.0] and back.velocity.tolist() == [0.1, 0.2]


def test_state_encoding_is_the_json_of_its_object_rounded():
    rng = np.random.default_rng(5)
    for k in range(300):
        position, velocity = rng.normal(0.0, 10.0 ** rng.integers(-6, 6), 2), rng.normal(0.0, 3.0, 2)
        tracked = tuple(("vehicle" if j % 3 else "obstacle", int(j)) for j in range(k % 7))
        s = State("vehicle", k, float(rng.uniform(0, 1e5)), position, velocity, 0.6, "flying", tracked)
        expected = {"v": 1, "kind": "vehicle", "id": k, "t": round(s.t, 4), "p": [round(float(x), 4) for x in position],
                    "vel": [round(float(x), 4) for x in velocity], "r": 0.6, "status": "flying", "tracked": [list(p) for p in tracked]}
        assert json.loads(encode_state(s)) == expected
    odd = State("vehicle", np.int64(1), 0.0, np.zeros(2), np.zeros(2), 0.6, 'say "hi"\n', (("vehicle", np.int64(2)),))
    assert json.loads(encode_state(odd))["status"] == 'say "hi"\n' and json.loads(encode_state(odd))["tracked"] == [["vehicle", 2]]


def test_the_fast_state_decoder_accepts_only_what_the_checked_one_does():
    """decode_state's compiled pass must never accept what ``_decode_state_checked`` (the definition) refuses,
    nor read a field differently."""
    rng = np.random.default_rng(9)
    values = [None, True, False, 0, 1, -1, 2**31, 2**63, 1.5, -0.0, 1e308, "x", "flying", "vehicle", "obstacle", [], [1.0],
              [1.0, 2.0], [1.0, 2.0, 3.0], [["vehicle", 1]], [["bird", 1]], [["vehicle", 1.0]], {}, "moving"]
    for _ in range(3000):
        data = dict(GOOD_STATE)
        for _ in range(int(rng.integers(1, 3))):
            field = str(rng.choice(list(GOOD_STATE) + ["extra"]))
            if rng.random() < 0.2:
                data.pop(field, None)
            else:
                data[field] = values[int(rng.integers(len(values)))]
        payload = json.dumps(data).encode()
        try:
            checked = _decode_state_checked(payload)
        except MessageError:
            checked = None
        try:
            fast = decode_state(payload)
        except MessageError:
            fast = None
        assert (checked is None) == (fast is None), payload
        if fast is not None:
            assert (fast.kind, fast.id, fast.t, fast.radius, fast.status, fast.tracked) == \
                (checked.kind, checked.id, checked.t, checked.radius, checked.status, checked.tracked)
            assert fast.position.tolist() == checked.position.tolist() and fast.velocity.tolist() == checked.velocity.tolist()


@pytest.mark.parametrize("change, field", [
    ({"p": [1.0]}, "p"),  # one coordinate: once enough to kill the whole fleet
    ({"p": [1.0, 2.0, 3.0]}, "p"),
    ({"p": "here"}, "p"),
    ({"vel": [1.0, "fast"]}, "vel"),
    ({"id": "2"}, "id"),
    ({"id": True}, "id"),
    ({"id": -1}, "id"),
    ({"t": None}, "t"),
    ({"t": -5.0}, "t"),
    ({"r": 1e999}, "r"),  # overflows to infinity
    ({"kind": "bird"}, "kind"),
    ({"status": "teleporting"}, "status"),
    ({"status": 7}, "status"),
    ({"tracked": [["vehicle"]]}, "tracked"),
    ({"tracked": "everyone"}, "tracked"),
    ({"v": 2}, "version"),
    ({"v": "1"}, "version"),
])
def test_state_decode_rejects_bad_fields(change, field):
    with pytest.raises(MessageError, match=field):
        decode_state(json.dumps({**GOOD_STATE, **change}).encode())


@pytest.mark.parametrize("payload", [b"", b"\xff\xfe", b"[1, 2]", b'"state"', b"{" * 100000,
                                     json.dumps(GOOD_STATE).replace("1.5", "NaN").encode(),
                                     json.dumps(GOOD_STATE).replace("1.5", "-Infinity").encode()])
def test_state_decode_rejects_what_is_not_a_state_object(payload):
    with pytest.raises(MessageError):
        decode_state(payload)


@pytest.mark.parametrize("payload, says", [
    (b'{"v":1,"x":' + b"[" * 30_000 + b"]" * 30_000 + b"}", "nested deeper"),  # msgspec raised RecursionError here
    (b'{"v":1,"x":' + b"{" * 50 + b"}" * 50 + b"}", "nested deeper"),
    (json.dumps({**GOOD_STATE, "tracked": [["vehicle", k] for k in range(10**6)]}).encode(), "over the 65536"),
    (b"{" + b" " * 10_000_000 + b"}", "over the 65536"),
])
def test_a_state_payload_is_bounded_before_it_is_parsed(payload, says):
    started = time.perf_counter()
    with pytest.raises(MessageError, match=says):
        decode_state(payload)
    assert time.perf_counter() - started < 0.5  # a 10^6-pair list once cost 955 ms a decode


def test_mission_and_forecast_payloads_are_bounded_too():
    with pytest.raises(MessageError, match="nested deeper"):
        decode_mission(b'{"v":1,"id":1,"waypoints":' + b"[" * 5000 + b"]" * 5000 + b"}")
    with pytest.raises(MessageError, match="over the"):
        decode_forecast(b"{" + b" " * 5_000_000 + b"}")
    with pytest.raises(MessageError, match="regions, over"):
        decode_forecast(json.dumps({"v": 1, "rows": 1000, "cols": 1000, "speeds": []}).encode())


def test_missing_field_is_named():
    data = dict(GOOD_STATE)
    del data["vel"]
    with pytest.raises(MessageError, match="'vel' is missing"):
        decode_state(json.dumps(data).encode())


def test_encoding_a_non_finite_state_is_refused():
    s = State("vehicle", 1, 0.0, np.array([np.nan, 0.0]), np.zeros(2), 0.6, "flying")
    with pytest.raises(MessageError):
        encode_state(s)


def test_forecast_round_trip_and_strict_decode():
    f = Forecast("paper", (0.0, 1000.0, 0.0, 1000.0), 2, 3, 7.0, np.arange(6, dtype=float))
    back = decode_forecast(encode_forecast(f))
    assert back.scenario == "paper" and back.bounds == f.bounds and (back.rows, back.cols) == (2, 3)
    assert back.speeds.tolist() == list(range(6))
    good = json.loads(encode_forecast(f))
    for change, field in (({"speeds": [1.0] * 5}, "speeds"), ({"speeds": [-1.0] * 6}, "speeds"), ({"rows": 0}, "rows"),
                          ({"bounds": [0, 1, 0]}, "bounds"), ({"bounds": [5, 1, 0, 1]}, "bounds"), ({"zeta": "7"}, "zeta")):
        with pytest.raises(MessageError, match=field):
            decode_forecast(json.dumps({**good, **change}).encode())


def test_mission_round_trip_and_strict_decode():
    back = decode_mission(encode_mission(Mission(4, np.array([[0.0, 1.0], [2.5, 3.0]]))))
    assert back.id == 4 and back.waypoints.tolist() == [[0.0, 1.0], [2.5, 3.0]]
    with pytest.raises(MessageError, match="waypoints"):
        decode_mission(json.dumps({"v": 1, "id": 4, "waypoints": [[0.0, 1.0], [2.0]]}).encode())


def test_statustext_formatters_round_trip_within_50_characters():
    assert statustext.parse_crash(statustext.crash(3, "wind 9 m/s exceeds zeta 7 m/s")) == (3, "wind 9 m/s exceeds zeta 7 m/s")
    long = statustext.crash(12, "a reason far longer than any STATUSTEXT can carry in one message")
    assert len(long) <= statustext.MAX_LENGTH and statustext.parse_crash(long)[0] == 12
    assert statustext.parse_filter_report(statustext.filter_report(2, 0.125, 800)) == (2, 12.5, 800)
    assert statustext.parse_separation_lost(statustext.separation_lost(1, "obstacle", 1)) == (1, "obstacle", 1)
    assert statustext.parse_crash("UAV 1 mission complete") is None
    assert statustext.parse_filter_report("UAV 1 crashed: x") is None


def test_px4_mode_encoding():
    assert modes.split_custom_mode(modes.MISSION) == (modes.MAIN_AUTO, modes.AUTO_MISSION)
    assert modes.MISSION == 4 << 16 | 4 << 24 and modes.LOITER == 4 << 16 | 3 << 24


def _imports(package: str) -> set[str]:
    names = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith(("gcs.", "sim_vehicles.")):
                names.add(node.value.split(".")[0])  # __import__("...") and the like
    return names


def test_the_station_and_the_vehicles_never_import_each_other():
    assert "sim_vehicles" not in _imports("gcs")
    assert "gcs" not in _imports("sim_vehicles")
    assert not _imports("utm_protocol") & {"gcs", "sim_vehicles", "planner"}
    assert not _imports("planner") & {"gcs", "sim_vehicles", "utm_protocol"}


@pytest.mark.fleet
def test_bad_states_on_the_bus_are_counted_and_the_fleet_flies_on(sitl):
    """Forged states with a wrong shape, NaN or an unknown version reach every vehicle's
    subscriber; the fleet drops them, counts them and keeps publishing its own states."""
    from utm_protocol.bus import Bus, make_config

    fleet = sitl(SCENARIOS / "small.toml", "--stats")
    listener = Bus(make_config([], [fleet.zenoh]))
    heard: list[State] = []
    listener.on_states(heard.append)
    try:
        wait_for(lambda: any(s.kind == "vehicle" for s in heard), 20, "the fleet's states")
        forged = [json.dumps({**GOOD_STATE, "p": [3.0]}), json.dumps({**GOOD_STATE, "v": 9}),
                  json.dumps(GOOD_STATE).replace("1.5", "NaN"), "not json"]
        for payload in forged:
            listener.session.put("utm/vehicle/9/state", payload.encode())
        time.sleep(1.0)
        assert listener.rejected_total >= len(forged)  # the same forged samples, seen from this side
        heard.clear()
        time.sleep(1.0)
        assert fleet.process.poll() is None, fleet.process.communicate()[1][-2000:]
        assert {s.id for s in heard if s.kind == "vehicle"} == {1, 2, 3}
    finally:
        listener.close()
    out, _ = fleet.stop()
    assert "rejected on the bus: 4 (" in out, out[-2000:]


@pytest.mark.fleet
def test_malformed_zenoh_payloads_take_no_vehicle_down(sitl, fuzz_count):
    """Wrong shapes, non-finite values, wrong types, huge and random payloads on every key the fleet listens to."""
    import random

    from utm_protocol.bus import Bus, make_config

    fleet = sitl(SCENARIOS / "small.toml", "--stats")
    attacker = Bus(make_config([], [fleet.zenoh]))
    heard: list[State] = []
    attacker.on_states(heard.append)
    rng = random.Random(14)
    values = [None, True, "x", [], {}, [1.0], [1.0, 2.0, 3.0], float("nan"), 1e308, -1, 2**70, "NaN"]
    keys = ["utm/vehicle/{}/state", "utm/obstacle/{}/state", "utm/vehicle/{}/mission", "utm/wind/forecast"]
    try:
        wait_for(lambda: any(s.id == 1 for s in heard), 20, "the fleet's states")
        before = resident_mb(fleet.process.pid)
        for k in range(fuzz_count):
            kind = rng.randrange(4)
            if kind == 0:  # a state with one field made wrong
                payload = json.dumps({**GOOD_STATE, rng.choice(list(GOOD_STATE)): rng.choice(values)}).encode()
            elif kind == 1:
                payload = json.dumps({"v": 1, "id": rng.randrange(10), "waypoints": rng.choice(values)}).encode()
            elif kind == 2:
                payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 200)))
            else:
                payload = b"[" * rng.choice([1, 1000, 100_000]) if rng.random() < 0.5 else b"{" + b" " * 1_000_000 + b"}"
            attacker.session.put(rng.choice(keys).format(rng.randrange(10)), payload)
            if k % 200 == 199:
                time.sleep(0.05)
        heard.clear()
        time.sleep(1.0)
        assert fleet.process.poll() is None, fleet.process.communicate()[1][-2000:]
        assert {s.id for s in heard if s.kind == "vehicle"} >= {1, 2, 3}  # still flying for everyone else
        grown = resident_mb(fleet.process.pid) - before
        print(f"fleet resident memory grew {grown:.1f} MB over {fuzz_count} fuzzed inputs")
        assert grown < 100.0
    finally:
        attacker.close()
    out, _ = fleet.stop()
    rejected = int(__import__("re").search(r"rejected on the bus: (\d+)", out).group(1))
    assert rejected >= fuzz_count // 4, out[-600:]


def test_liveness_counts_silence_on_the_vehicles_clock_within_wall_bounds():
    from utm_protocol.liveness import MIN_SILENCE_S, heartbeat_period, silence_limit

    assert heartbeat_period(1.0) == 1.0 and heartbeat_period(5.0) == 0.2  # once a simulated second
    assert heartbeat_period(50.0) == 0.1 and heartbeat_period(0.25) == 1.0  # ten a second at most, one at least
    assert silence_limit(3.0, 1.0) == 3.0 and silence_limit(10.0, 2.0) == 5.0  # the same simulated silence at any speed-up...
    assert silence_limit(3.0, 0.5) == 6.0
    assert silence_limit(3.0, 50.0) == MIN_SILENCE_S  # ...but never shorter than a busy host's scheduling
