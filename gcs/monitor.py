"""Flight monitoring: progress, trajectories, separation, conformance, crashes and lost links.

Positions come from the UTM state bus (zenoh, every control step in simulated time), so
separations and deviations are measured at the vehicles' own rate; mission progress, crash
reports and liveness come over MAVLink. A vehicle whose heartbeat has been silent for
``lost_after`` seconds of the vehicles' clock (``utm_protocol.liveness``) is marked lost, found
again when its heartbeat returns, and the others carry on; lost is not finished.

Separation is the gap between two discs: centre distance minus both radii (negative: they
overlap). Clearance to static obstacles and to regions of wind above zeta is the gap between the
UAV's disc and the shape. Times in events are flight time: simulated seconds since the first
state heard after the missions started, the clock of the report's table.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import MavlinkClient
from planner.geometry import distance_to_polyline, distance_to_rectangles, polyline_length
from planner.scenario import Scenario
from utm_protocol import modes, statustext
from utm_protocol.liveness import silence_limit
from utm_protocol.messages import State, implausible

MAX_AHEAD_S = 2.0  # simulated seconds a state may lead the vehicles' clock as the station reckons it (plus one wall second)
TRACK_WINDOW_S = 5.0  # a state is checked against the UAV's track when the last one believed is at most this old (simulated s)
TRACK_SLACK = 1.5  # x the fastest a UAV can go (its top speed plus the strongest wind), plus ARRIVAL_SLACK_M
ARRIVAL_SLACK_M = 1.0  # beyond the acceptance radius: how far from its goal a state may say "done"
MAX_EVENTS = 2000  # events kept in full; past this, each kind is counted (a flood of forged input cannot fill memory)

BUS_CRASH = "crashed (reported on the bus)"  # until the vehicle's own STATUSTEXT says why


INSTANT_S = 1e-6  # states whose times differ by less are of one instant (one control step of the fleet)


@numba.njit(cache=True)
def _instant_gaps(xy, t, radius, vehicle, least, n, me, x, y, r, at, obstacle):
    """Gaps (centre distance minus both radii) from the object of row `me`, at (x, y) with radius r heard
    at time `at`, to every other object of rows 0..n-1 heard at that instant (for an obstacle, the
    vehicles only: two obstacles keep no separation). Returns the rows and their gaps, the positions
    (into those) of the records the gap lowers (`least` below -inf: no record), of the overlaps,
    and the nearest gaps to a vehicle and to an obstacle."""
    rows = np.empty(n, np.int64)
    gaps = np.empty(n)
    lowered = np.empty(n, np.int64)
    negative = np.empty(n, np.int64)
    m = n_low = n_neg = 0
    nearest_uav = nearest_obstacle = np.inf
    for row in range(n):
        if row == me or abs(t[row] - at) > INSTANT_S or (obstacle and not vehicle[row]):
            continue
        gap = np.hypot(xy[row, 0] - x, xy[row, 1] - y) - r - radius[row]
        rows[m], gaps[m] = row, gap
        if vehicle[row]:
            nearest_uav = min(nearest_uav, gap)
        else:
            nearest_obstacle = min(nearest_obstacle, gap)
        if least[row] > -np.inf and (gap < least[row] or gap < 0):
            lowered[n_low] = m
            n_low += 1
        if gap < 0:
            negative[n_neg] = m
            n_neg += 1
        m += 1
    return rows[:m], gaps[:m], lowered[:n_low], negative[:n_neg], nearest_uav, nearest_obstacle


@dataclass
class UavRecord:
    id: int
    radius: float
    planned: np.ndarray
    trajectory: list[tuple[float, float, float]] = field(default_factory=list)
    status: str = "idle"
    started: float | None = None
    finished: float | None = None
    crash_reason: str = ""
    crash_confirmed: bool = False  # by the vehicle's own MAVLink (its crash STATUSTEXT or an emergency heartbeat)
    lost: bool = False
    lost_at: float | None = None  # wall time it was marked lost
    min_separation_uav: float = math.inf  # centre distance minus both radii
    min_separation_obstacle: float = math.inf  # to dynamic obstacles
    min_clearance_static: float = math.inf  # disc to static obstacles
    min_clearance_strong_wind: float = math.inf  # disc to regions with wind above zeta
    separation_violations: int = 0
    max_cross_track: float = 0.0
    cross_track_sum: float = 0.0
    cross_track_count: int = 0
    entered_strong_wind: bool = False
    filter_override_pct: float | None = None  # from the vehicle's own report at the end of its mission
    superseded: list[np.ndarray] = field(default_factory=list)  # plans replaced in flight, oldest first
    replans: int = 0
    holding_since: float | None = None  # flight time a hold began, while it lasts
    expected: np.ndarray | None = None  # a mission being uploaded by this station (a replan), not yet its plan
    foreign: set = field(default_factory=set)  # what others changed that was reported already
    hold_seconds: float = 0.0
    status_log: list[tuple[float, str]] = field(default_factory=list)  # (flight time, ``activity``) at each change
    plan_log: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (flight time, plan) at each (re)plan

    @property
    def activity(self) -> str:
        """What the UAV is doing, as the map and the replay say it: on ground, flying, holding, arrived, crashed or lost."""
        if self.crash_confirmed or self.status == "crashed":
            return "crashed"
        if self.lost:
            return "lost"
        if self.finished is not None or self.status == "done":
            return "arrived"
        if self.holding_since is not None:
            return "holding"
        return "flying" if self.started is not None and self.status in ("flying", "armed") else "on ground"

    @property
    def outcome(self) -> str:
        if self.crash_confirmed:
            return "crashed"
        if self.lost:
            return "lost"
        return "completed" if self.finished is not None else "unfinished"

    @property
    def flight_time(self) -> float | None:
        if self.started is None or self.finished is None:
            return None
        return self.finished - self.started

    def flown_length(self) -> float:
        return polyline_length(np.asarray(self.trajectory).reshape(-1, 3)[:, 1:])


class Monitor:
    def __init__(self, scenario: Scenario, plans: dict[int, np.ndarray], client: MavlinkClient, wind: np.ndarray, lost_after: float = 3.0,
                 speedup: float = 1.0) -> None:
        self.scenario, self.client, self.wind, self.lost_after = scenario, client, wind, lost_after
        self.uavs = {u.id: UavRecord(u.id, u.radius, np.asarray(plans[u.id])) for u in scenario.uavs if u.id in plans}
        # the farthest each UAV can move in a second, whatever the wind (``_impossible``, on every state)
        self._fastest = {u.id: TRACK_SLACK * (u.max_speed + scenario.wind.w_max) for u in scenario.uavs if u.id in plans}
        for record in self.uavs.values():
            record.plan_log.append((0.0, record.planned))
            record.status_log.append((0.0, record.activity))
        self.winds: list[tuple[float, np.ndarray]] = [(0.0, np.asarray(wind, dtype=float))]  # (simulated t it takes effect, speeds)
        self.obstacles: dict[int, list[tuple[float, float, float]]] = {}
        self._latest: dict[tuple[str, int], State] = {}
        self._lock = threading.Lock()
        self.events: list[dict] = []  # {"flight_time_s", "text"}, the first MAX_EVENTS
        self.events_beyond: collections.Counter[str] = collections.Counter()  # the kind of each later one -> how many
        self.sim_time = 0.0  # the latest simulated time heard
        self.began: float | None = None  # simulated time of the first state of the flight
        self.interrupted = False
        self.speedup = speedup
        self._clock: tuple[float, float] | None = None  # (simulated t, wall time) of the latest state believed
        self._overlapping: set[frozenset] = set()  # pairs whose discs overlap now (``_clear_alerts``)
        self._rows: dict[tuple[str, int], int] = {}  # each object's row in the arrays below (``_separations``)
        self._keys: list = []
        self._xy, self._t, self._radius = np.zeros((0, 2)), np.zeros(0), np.zeros(0)
        self._vehicle = np.zeros(0, bool)
        # each row's UAV record's minimum separations (mirrored, so that a state finds in one numpy pass the few
        # records it lowers): without it every state looped in Python over every object of its instant
        self._least = {name: np.zeros(0) for name in ("min_separation_uav", "min_separation_obstacle")}
        self.disbelieved = 0  # states claiming a time ahead of the vehicles' clock, or an impossible speed

    @staticmethod
    def warm_up() -> None:
        """Load (or compile, the first time after an install) the compiled kernels a state goes through,
        before a flight: compiled inside the first state's callback, they held up the station for
        seconds, which at 50x is minutes of flight without states or heartbeats."""
        row = np.zeros(1)
        _instant_gaps(np.zeros((1, 2)), row, row, np.zeros(1, bool), row, 1, 0, 0.0, 0.0, 0.5, 0.0, False)
        distance_to_polyline(np.zeros(2), np.zeros((2, 2)))
        distance_to_rectangles(0.0, 0.0, np.zeros((1, 4)))

    def add_wind(self, t_effective: float, speeds: np.ndarray) -> None:
        """A forecast field, from the simulated time it takes effect (strong-wind checks follow it)."""
        with self._lock:
            self.winds.append((t_effective, np.asarray(speeds, dtype=float)))
            self.winds.sort(key=lambda pair: pair[0])

    def flight_winds(self) -> list[tuple[float, np.ndarray]]:
        """The wind snapshots with the flight time each takes effect (the first one, and any before take-off, at 0)."""
        began = self.began if self.began is not None else 0.0
        return [(max(t - began, 0.0) if t > 0 else 0.0, speeds) for t, speeds in self.winds]

    def wind_at(self, t: float) -> np.ndarray:
        """The field in force at simulated time t, as the station knows it."""
        return next((speeds for since, speeds in reversed(self.winds) if since <= t), self.winds[0][1])

    def position(self, uav_id: int) -> np.ndarray | None:
        s = self._latest.get(("vehicle", uav_id))
        return None if s is None else np.asarray(s.position, dtype=float)

    def replace_plan(self, uav_id: int, waypoints: np.ndarray) -> None:
        """A replan accepted by the vehicle: the old plan is kept as superseded."""
        with self._lock:
            record = self.uavs[uav_id]
            record.superseded.append(record.planned)
            record.planned = np.asarray(waypoints, dtype=float)
            record.replans += 1
            record.plan_log.append((round(self.flight_time(), 2), record.planned))

    def expect_mission(self, uav_id: int, waypoints: np.ndarray | None) -> None:
        """This station is about to upload `waypoints` to the UAV (a replan): that mission is not someone else's."""
        self.uavs[uav_id].expected = None if waypoints is None else np.asarray(waypoints, dtype=float)

    def on_mission(self, uav_id: int, waypoints: np.ndarray) -> None:
        """The mission a vehicle says it accepted (zenoh's thread): one this station did not upload is reported."""
        record = self.uavs.get(uav_id)
        if record is None or record.started is None:
            return
        ours = [p for p in (record.planned, record.expected) if p is not None]
        if any(p.shape == waypoints.shape and np.allclose(p, waypoints, atol=0.05) for p in ours):
            return
        key = ("mission", waypoints.shape[0], round(float(np.abs(waypoints).sum()), 1))
        if key not in record.foreign:
            record.foreign.add(key)
            self.note(f"UAV {uav_id} flies a mission this station did not upload ({len(waypoints)} waypoints)")

    def _foreign_changes(self, uav_id: int, record: UavRecord, state) -> None:
        """Mode and parameter changes the station did not make, reported once each."""
        for mode in tuple(state.foreign_modes):
            key = ("mode", mode)
            if key not in record.foreign:
                record.foreign.add(key)
                main, sub = modes.split_custom_mode(mode)
                self.note(f"UAV {uav_id} switched to PX4 mode {main}.{sub}, which this station did not ask for")
        for name, value in tuple(state.param_values):
            key = ("param", name, value)
            if key not in record.foreign:
                record.foreign.add(key)
                self.note(f"UAV {uav_id}: parameter {name} was set to {value:g} (not by this station)")

    def set_holding(self, uav_id: int, holding: bool) -> None:
        with self._lock:
            record, now = self.uavs[uav_id], self.flight_time()
            if holding and record.holding_since is None:
                record.holding_since = now
            elif not holding and record.holding_since is not None:
                record.hold_seconds += now - record.holding_since
                record.holding_since = None
            self._log_activity(record)

    def _log_activity(self, record: UavRecord) -> None:
        """Keep the UAV's activity when it changes (the replay's statuses)."""
        activity = record.activity
        if record.status_log[-1][1] != activity:
            record.status_log.append((round(self.flight_time(), 2), activity))

    def hold_seconds(self, uav_id: int) -> float:
        record = self.uavs[uav_id]
        return record.hold_seconds + (self.flight_time() - record.holding_since if record.holding_since is not None else 0.0)

    def flight_time(self) -> float:
        """Simulated seconds since the flight began (0 before any state)."""
        return 0.0 if self.began is None else self.sim_time - self.began

    def note(self, text: str, t: float | None = None) -> None:
        """An event at simulated time t (default: now), kept with its flight time."""
        if len(self.events) >= MAX_EVENTS:
            self.events_beyond[text.split(":")[0][:80]] += 1
            return
        at = self.sim_time if t is None else t
        self.events.append({"flight_time_s": None if self.began is None else round(at - self.began, 2), "text": text})

    def vehicles_time(self) -> float | None:
        """The vehicles' simulated time now, as the states heard so far and the wall clock since tell it."""
        if self._clock is None:
            return None
        t, wall = self._clock
        return t + (time.time() - wall) * self.speedup

    def on_state(self, s: State) -> None:
        """Called for every state heard on the bus (from the station's state thread)."""
        with self._lock:
            key = (s.kind, s.id)
            previous = self._latest.get(key)
            if previous is not None and s.t <= previous.t:
                return
            now = self.vehicles_time()
            if implausible(s, now if now is not None else s.t, MAX_AHEAD_S + self.speedup) is not None:
                self.disbelieved += 1  # e.g. a forged state stamped far in the future, which would end the flight
                return
            if (why := self._impossible(s, previous)) is not None:
                self.disbelieved += 1  # e.g. forged "done" states, which once ended a flight as "all reached"
                self._report_forged(s, why)
                return
            self._clock = (max(s.t, self._clock[0]) if self._clock else s.t, time.time())
            self._latest[key] = s
            self._row(s)
            self.sim_time = max(self.sim_time, s.t)
            if self.began is None:
                self.began = s.t
            if s.kind == "obstacle":
                self.obstacles.setdefault(s.id, []).append((s.t, float(s.position[0]), float(s.position[1])))
                self._separations(s)
                return
            record = self.uavs.get(s.id)
            if record is None:
                self._separations(s)  # another flight's UAV: a neighbour to keep separation from, whenever its state comes
                return
            if s.status == "flying" and record.started is None:
                record.started = s.t
            first_crash = s.status == "crashed" and record.status != "crashed"  # where it came down is part of the flight
            if record.started is not None and (s.status in ("flying", "done") or first_crash):
                record.trajectory.append((s.t, float(s.position[0]), float(s.position[1])))
                deviation = distance_to_polyline(s.position, record.planned)
                record.max_cross_track = max(record.max_cross_track, deviation)
                record.cross_track_sum += deviation
                record.cross_track_count += 1
                self._clearances(record, s)
            if s.status == "done" and record.finished is None:
                record.finished = s.t
                self.note(f"UAV {s.id} reached its target", s.t)
            if s.status == "crashed" and not record.crash_reason:
                record.crash_reason = BUS_CRASH  # not an outcome until the vehicle's own MAVLink confirms it
            record.status = s.status
            self._log_activity(record)
            self._separations(s)

    def _impossible(self, s: State, previous: State | None) -> str | None:
        """Why a state of one of this flight's UAVs cannot be true, or None: "done" away from its goal, or a
        move from its last believed state faster than any UAV flies in the strongest wind."""
        record = self.uavs.get(s.id) if s.kind == "vehicle" else None
        if record is None:
            return None
        x, y = float(s.position[0]), float(s.position[1])
        if s.status == "done" and record.finished is None and len(record.planned):
            off = math.hypot(x - float(record.planned[-1][0]), y - float(record.planned[-1][1]))
            if off > self.scenario.vehicles.acceptance_radius + ARRIVAL_SLACK_M:
                return f"claims done {off:.1f} m from its goal"
        if previous is not None and s.t - previous.t <= TRACK_WINDOW_S:
            moved = math.hypot(x - float(previous.position[0]), y - float(previous.position[1]))
            if moved > self._fastest[s.id] * (s.t - previous.t) + ARRIVAL_SLACK_M:
                return f"moved {moved:.1f} m in {s.t - previous.t:.2f} s"
        return None

    def _report_forged(self, s: State, why: str) -> None:
        """An event for the first impossible state of each kind from a UAV (they are counted in ``disbelieved``)."""
        record = self.uavs[s.id]
        key = ("impossible state", why.split()[0])
        if key not in record.foreign:
            record.foreign.add(key)
            self.note(f"UAV {s.id}: a state at t = {s.t:.1f} s {why}: not believed (forged or impossible)")

    def _clearances(self, record: UavRecord, s: State) -> None:
        x, y = float(s.position[0]), float(s.position[1])
        world = self.scenario.world
        wind = self.wind_at(s.t)
        if wind[self.scenario.regions.region_index(x, y)] > self.scenario.wind.zeta:
            record.entered_strong_wind = True
        record.min_clearance_static = min(record.min_clearance_static, world.obstacle_distance(x, y) - record.radius)
        record.min_clearance_strong_wind = min(record.min_clearance_strong_wind, world.strong_wind_distance(x, y, wind) - record.radius)

    def _row(self, s: State) -> int:
        """The row of `s`'s object in the position arrays (``_separations``), its latest state written in."""
        key = (s.kind, s.id)
        row = self._rows.get(key)
        if row is None:
            row = self._rows[key] = len(self._rows)
            if row == len(self._t):
                grow = max(16, len(self._t))
                self._xy = np.vstack([self._xy, np.zeros((grow, 2))])
                self._t, self._radius = np.append(self._t, np.full(grow, np.nan)), np.append(self._radius, np.zeros(grow))
                self._vehicle, self._keys = np.append(self._vehicle, np.zeros(grow, bool)), self._keys + [None] * grow
                self._least = {name: np.append(least, np.full(grow, -np.inf)) for name, least in self._least.items()}
            self._vehicle[row], self._keys[row] = s.kind == "vehicle", key
            record = self.uavs.get(s.id) if s.kind == "vehicle" else None
            for name, least in self._least.items():  # -inf: not a UAV of this flight, never updated
                least[row] = getattr(record, name) if record is not None else -np.inf
        self._xy[row] = s.position
        self._t[row], self._radius[row] = s.t, s.radius
        return row

    def _separations(self, s: State) -> None:
        """Gaps between `s` and every object heard at the same instant, in one compiled pass (linear in the
        objects, and Python work only for the few records it lowers): each UAV's minimum separations,
        losses of separation, alerts."""
        me = self._rows[(s.kind, s.id)]
        name = "min_separation_uav" if s.kind == "vehicle" else "min_separation_obstacle"
        least = self._least[name]
        rows, gaps, lowered, negative, nearest_uav, nearest_obstacle = _instant_gaps(
            self._xy, self._t, self._radius, self._vehicle, least, len(self._rows), me,
            float(s.position[0]), float(s.position[1]), float(s.radius), float(s.t), s.kind == "obstacle")
        mine = self._tracked(s)
        if mine is not None and len(rows):  # `s` against everyone
            for nearest, mine_name in ((nearest_uav, "min_separation_uav"), (nearest_obstacle, "min_separation_obstacle")):
                if nearest < math.inf:
                    setattr(mine, mine_name, min(getattr(mine, mine_name), nearest))
                    self._least[mine_name][me] = getattr(mine, mine_name)
            if s.status in ("flying", "armed") and mine.started is not None:
                mine.separation_violations += len(negative)
        for k in lowered.tolist():  # everyone against `s`: only the few it comes close to
            row, gap = int(rows[k]), float(gaps[k])
            key = self._keys[row]
            record = self.uavs[key[1]]
            other = self._latest[key]
            if other.status in ("crashed", "idle"):
                continue  # a wreck on the ground keeps no separation
            setattr(record, name, min(getattr(record, name), gap))
            least[row] = getattr(record, name)
            if gap < 0 and other.status in ("flying", "armed") and record.started is not None:
                record.separation_violations += 1  # holding and loitering in the air count as flying
        self._clear_alerts(s, [(self._keys[int(rows[k])], float(gaps[k])) for k in negative.tolist()])

    def _tracked(self, s: State) -> UavRecord | None:
        """The record of a UAV of this flight that keeps separation now (not a wreck on the ground)."""
        if s.kind != "vehicle" or s.status in ("crashed", "idle"):
            return None
        return self.uavs.get(s.id)

    def _clear_alerts(self, s: State, overlaps: list[tuple[tuple[str, int], float]]) -> None:
        """An event when two objects in the air begin to overlap (once per encounter): `overlaps` are the
        objects heard at the instant of `s` whose discs overlap its, with their (negative) gaps."""
        me = (s.kind, s.id)
        for pair in [p for p in self._overlapping if me in p]:  # pairs that this instant shows apart again
            (other,) = pair - {me}
            row = self._rows[other]
            if abs(self._t[row] - s.t) <= INSTANT_S and all(key != other for key, _ in overlaps):
                self._overlapping.discard(pair)
        for key, gap in overlaps:
            self._overlap(s, key, gap)

    def _overlap(self, s: State, key: tuple[str, int], gap: float) -> None:
        """`s` and the object `key` overlap by -gap: an event if it begins an encounter with one of this flight's UAVs in the air."""
        pair = frozenset(((s.kind, s.id), key))
        other = self._latest[key]
        flying = [x for x in (s, other) if x.kind == "vehicle" and x.id in self.uavs and x.status in ("flying", "armed")]
        if flying and pair not in self._overlapping:
            self._overlapping.add(pair)
            names = " and ".join(f"{'UAV' if x.kind == 'vehicle' else 'obstacle'} {x.id}"
                                 for x in sorted((s, other), key=lambda x: (x.kind, x.id)))
            self.note(f"separation lost: {names} overlap by {-gap:.2f} m", s.t)

    def check_links(self) -> None:
        """Mark silent vehicles lost; note crashes the vehicles reported over MAVLink."""
        now = time.time()
        limit = silence_limit(self.lost_after, self.speedup)
        with self._lock:
            for uav_id, record in self.uavs.items():
                state = self.client.vehicles.get(uav_id)
                if state is None:
                    continue
                for _, text in tuple(state.texts):  # a copy: the receiver thread appends meanwhile
                    if (report := statustext.parse_filter_report(text)) is not None and report[0] == uav_id:
                        record.filter_override_pct = report[1]
                    crash = statustext.parse_crash(text)
                    if crash is not None and crash[0] == uav_id and not record.crash_confirmed:
                        record.crash_reason, record.crash_confirmed = crash[1], True
                        self.note(text)
                # its heartbeat says so; on an unsigned link anyone can send that heartbeat, so the bus must agree
                corroborated = getattr(self.client, "secret", None) is not None or record.status == "crashed"
                if (not record.crash_confirmed and state.system_status == mavlink.MAV_STATE_EMERGENCY and state.last_heartbeat > 0
                        and corroborated):
                    record.crash_confirmed = True  # its heartbeat says so (the STATUSTEXT with the reason may follow)
                    record.crash_reason = record.crash_reason if record.crash_reason != BUS_CRASH else "crashed (heartbeat: emergency)"
                self._foreign_changes(uav_id, record, state)
                silent = now - state.last_heartbeat
                if not record.lost and record.finished is None and silent > limit:
                    record.lost = True
                    record.lost_at = now
                    self.note(f"UAV {uav_id} lost: no heartbeat for {silent * self.speedup:.1f} s of the vehicles' clock ({silent:.1f} s wall)")
                elif record.lost and silent <= limit:
                    record.lost = False  # its heartbeat is back: the flight goes on for it
                    self.note(f"UAV {uav_id} back: its heartbeat came again after {now - record.lost_at:.1f} s")
                self._log_activity(record)

    def finished(self) -> bool:
        """Every UAV arrived or crashed. A lost one is not finished: it may come back (a fleet paused, a link
        that stalls), so it stays lost until its heartbeat returns or the time limit ends the flight."""
        return all(r.outcome in ("completed", "crashed") for r in self.uavs.values())

    def all_silent(self) -> bool:
        """Every UAV still in the air lost at once: the fleet (or the link to it) is stalled, not the vehicles gone."""
        waiting = [r for r in self.uavs.values() if r.outcome not in ("completed", "crashed")]
        return bool(waiting) and all(r.lost for r in waiting)

    def live_line(self, shown: int = 12) -> str:
        """The live view's line: each UAV of a few, or counts of what many are doing."""
        if len(self.uavs) > shown:
            counts = collections.Counter(r.activity for r in self.uavs.values())
            closest = min((r.min_separation_uav for r in self.uavs.values()), default=math.inf)
            return (f"t {self.flight_time():6.1f} s: " + ", ".join(f"{n} {what}" for what, n in sorted(counts.items()))
                    + (f"; closest approach {closest:.1f} m" if math.isfinite(closest) else ""))
        parts = []
        for uav_id, r in sorted(self.uavs.items()):
            state = self.client.vehicles.get(uav_id)
            progress = f"{state.mission_seq + 1}/{state.mission_total}" if state and state.mission_total else "-"
            where = f"({r.trajectory[-1][1]:6.1f},{r.trajectory[-1][2]:6.1f})" if r.trajectory else "(  -  )"
            sep = f"{r.min_separation_uav:5.1f}" if math.isfinite(r.min_separation_uav) else "  inf"
            doing = "holding" if r.holding_since is not None else r.status
            parts.append(f"UAV{uav_id} {r.outcome if r.outcome != 'unfinished' else doing:<9} wp {progress:>5} {where} sep {sep} m")
        return " | ".join(parts)
