"""The station's monitor: separations of every pair of one instant, and the alerts when two discs overlap."""

from __future__ import annotations

import time
import types

import numpy as np
import pytest

from gcs.link import VehicleState
from gcs.monitor import MAX_EVENTS, Monitor
from planner.scenario import load_scenario
from tests.helpers.paths import SCENARIOS
from utm_protocol.messages import State

SCENARIO = SCENARIOS / "paper.toml"


def test_a_loss_of_separation_is_an_event_once_per_encounter():
    scenario = load_scenario(SCENARIO)
    client = types.SimpleNamespace(vehicles={u.id: VehicleState(u.id) for u in scenario.uavs})
    monitor = Monitor(scenario, {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}, client, scenario.current_wind())
    gaps = [5.0, 0.8, 0.7, 0.9, 3.0, 1.0]  # centre distances; the discs (0.6 m each) overlap below 1.2 m
    for k, distance in enumerate(gaps):
        t = 10.0 + 1.0 * k  # a second apart: moves a UAV can make
        monitor.on_state(State("vehicle", 1, t, np.array([100.0, 100.0]), np.zeros(2), 0.6, "flying"))
        monitor.on_state(State("vehicle", 2, t, np.array([100.0 + distance, 100.0]), np.zeros(2), 0.6, "flying"))
    alerts = [e["text"] for e in monitor.events if e["text"].startswith("separation lost")]
    assert alerts == ["separation lost: UAV 1 and UAV 2 overlap by 0.40 m", "separation lost: UAV 1 and UAV 2 overlap by 0.20 m"]


def _separations_by_pairs(states_by_tick, uavs):
    """The minimum separations as the station computed them before: every pair of one instant, in Python."""
    best = {u: [np.inf, np.inf, 0] for u in uavs}
    for states in states_by_tick:
        for i, a in enumerate(states):
            for b in states[i + 1:]:
                if a.kind == b.kind == "obstacle":
                    continue
                gap = float(np.hypot(*(a.position - b.position))) - a.radius - b.radius
                for x, y in ((a, b), (b, a)):
                    if x.kind == "vehicle" and x.id in best:
                        slot = 0 if y.kind == "vehicle" else 1
                        best[x.id][slot] = min(best[x.id][slot], gap)
                        best[x.id][2] += gap < 0
    return best


def _paper_monitor() -> tuple[Monitor, list[int]]:
    """A monitor of the paper's three UAVs, with no MAVLink behind it; and their ids."""
    scenario = load_scenario(SCENARIO)
    uavs = [u.id for u in scenario.uavs]
    client = types.SimpleNamespace(vehicles={u: VehicleState(u) for u in uavs})
    return Monitor(scenario, {u.id: np.array([u.start, u.goal], float) for u in scenario.uavs}, client, scenario.current_wind()), uavs


def test_the_separations_in_one_numpy_pass_equal_every_pair_of_the_instant():
    monitor, uavs = _paper_monitor()
    rng = np.random.default_rng(5)
    ticks = []
    for k in range(40):
        t = 1.0 + 1.0 * k  # a second apart: random moves a UAV can make
        states = [State("vehicle", u, t, rng.uniform(0, 4, 2), np.zeros(2), 0.6, "flying") for u in uavs]
        states += [State("vehicle", 99, t, rng.uniform(0, 4, 2), np.zeros(2), 0.5, "flying"),  # another flight's UAV: counted as a neighbour
                   State("obstacle", 1, t, rng.uniform(0, 4, 2), np.zeros(2), 1.0, "moving"),
                   State("obstacle", 2, t, rng.uniform(0, 4, 2), np.zeros(2), 1.0, "moving")]
        for s in rng.permutation(len(states)):
            monitor.on_state(states[s])
        ticks.append(states)
    expected = _separations_by_pairs(ticks, uavs)
    for u in uavs:
        r = monitor.uavs[u]
        assert (r.min_separation_uav, r.min_separation_obstacle) == pytest.approx(tuple(expected[u][:2]))
        assert r.separation_violations == expected[u][2] > 0


def test_every_encounter_among_many_objects_is_one_alert_when_it_begins():
    monitor, uavs = _paper_monitor()
    rng = np.random.default_rng(9)
    overlapping, expected = set(), []
    for k in range(60):
        t = 1.0 + 1.0 * k  # a second apart: random moves a UAV can make
        states = [State("vehicle", u, t, rng.uniform(0, 6, 2), np.zeros(2), 0.6, "flying") for u in uavs + [41, 42]]  # 41, 42: another flight's
        states += [State("obstacle", o, t, rng.uniform(0, 6, 2), np.zeros(2), 0.8, "moving") for o in (1, 2)]
        heard = []
        for s in (states[i] for i in rng.permutation(len(states))):
            monitor.on_state(s)
            for other in heard:  # the reference: each pair once per instant, when its second state comes
                if s.kind == other.kind == "obstacle":
                    continue
                pair = frozenset(((s.kind, s.id), (other.kind, other.id)))
                if float(np.hypot(*(s.position - other.position))) - s.radius - other.radius >= 0:
                    overlapping.discard(pair)
                elif pair not in overlapping and any(x.kind == "vehicle" and x.id in uavs for x in (s, other)):
                    overlapping.add(pair)
                    expected.append(" and ".join(f"{'UAV' if x.kind == 'vehicle' else 'obstacle'} {x.id}"
                                                 for x in sorted((s, other), key=lambda x: (x.kind, x.id))))
            heard.append(s)
    alerts = [e["text"].split(": ")[1].split(" overlap")[0] for e in monitor.events if e["text"].startswith("separation lost")]
    assert len(expected) > 20 and sorted(alerts) == sorted(expected)  # within one state, in row order


def _flying_monitor(goal_of=lambda u: u.goal) -> tuple[Monitor, object]:
    scenario = load_scenario(SCENARIO)
    client = types.SimpleNamespace(vehicles={u.id: VehicleState(u.id, last_heartbeat=time.time()) for u in scenario.uavs})
    monitor = Monitor(scenario, {u.id: np.array([u.start, goal_of(u)], float) for u in scenario.uavs}, client, scenario.current_wind())
    for u in scenario.uavs:
        monitor.on_state(State("vehicle", u.id, 10.0, np.asarray(u.start, float), np.zeros(2), 0.6, "flying"))
    return monitor, scenario


def test_a_state_that_says_done_away_from_the_goal_is_not_believed():
    """Nine forged "done" states once ended a 1,364 m flight as "all reached" after 58 m."""
    monitor, scenario = _flying_monitor()
    for u in scenario.uavs:
        monitor.on_state(State("vehicle", u.id, 10.5, np.asarray(u.start, float) + 0.5, np.zeros(2), 0.6, "done"))
    assert not monitor.finished() and all(r.finished is None for r in monitor.uavs.values())
    assert monitor.disbelieved == 3
    texts = [e["text"] for e in monitor.events]
    assert sum("claims done" in t and "not believed" in t for t in texts) == 3, texts
    near, _ = _flying_monitor(goal_of=lambda u: np.asarray(u.start, float) + (3.0, 0.0))  # a genuine arrival still counts
    uav = scenario.uavs[0]
    near.on_state(State("vehicle", uav.id, 10.5, np.asarray(uav.start, float) + (2.4, 0.0), np.zeros(2), 0.6, "done"))
    assert near.uavs[uav.id].finished == 10.5 and near.disbelieved == 0


def test_a_state_that_jumps_further_than_a_uav_can_fly_is_not_believed():
    monitor, scenario = _flying_monitor()
    uav = scenario.uavs[0]
    goal = np.asarray(uav.goal, float)
    monitor.on_state(State("vehicle", uav.id, 10.6, goal, np.zeros(2), 0.6, "done"))  # at the goal, 1 km away in 0.6 s
    assert monitor.uavs[uav.id].finished is None and monitor.position(uav.id).tolist() == list(uav.start)
    assert any("moved" in e["text"] and "not believed" in e["text"] for e in monitor.events)
    monitor.on_state(State("vehicle", uav.id, 10.7, np.asarray(uav.start, float) + 0.2, np.zeros(2), 0.6, "flying"))
    assert monitor.position(uav.id).tolist() != list(uav.start)  # its true track goes on


def test_lost_is_not_finished():
    monitor, scenario = _flying_monitor()
    for state in monitor.client.vehicles.values():
        state.last_heartbeat -= 60.0  # every vehicle silent at once: a paused fleet
    monitor.check_links()
    assert all(r.outcome == "lost" for r in monitor.uavs.values())
    assert not monitor.finished() and monitor.all_silent()


def test_the_event_list_is_bounded_and_counts_what_it_leaves_out():
    monitor, _ = _flying_monitor()
    for k in range(MAX_EVENTS + 500):
        monitor.note(f"UAV 1: forged thing {k}")
    assert len(monitor.events) == MAX_EVENTS and monitor.events_beyond == {"UAV 1": 500}


def test_an_unsigned_emergency_heartbeat_alone_is_no_crash():
    """On an unsigned flight a forged EMERGENCY heartbeat once marked UAV 3 crashed; the bus must agree."""
    monitor, scenario = _flying_monitor()
    monitor.client.secret = None
    monitor.client.vehicles[3].system_status = 6  # MAV_STATE_EMERGENCY
    monitor.check_links()
    assert monitor.uavs[3].outcome != "crashed"
    monitor.on_state(State("vehicle", 3, 10.5, np.asarray(scenario.uav(3).start, float), np.zeros(2), 0.6, "crashed"))
    monitor.check_links()
    assert monitor.uavs[3].outcome == "crashed"
