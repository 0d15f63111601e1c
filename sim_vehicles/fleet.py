"""A software-in-the-loop fleet: a scenario's vehicles and dynamic obstacles in one process.

One loop steps everything at the scenario's control rate in simulated time. Between steps it
serves the vehicles' MAVLink links, and during a step (and its telemetry) it answers the requests
that arrived at least every ``LOOK_EVERY_S``, as PX4's MAVLink thread does beside its
controllers, so that a mission upload's round trip never waits for a whole step of a large fleet; at every step it drains the states heard on the zenoh bus
into the vehicles' tracks and the movers, steps them, and publishes their new states. Vehicles
in one process still hear each other only over zenoh. The fleet also provides the world side
of the bus: the wind.

With ``[wind] update_period_s`` set, the wind truth changes during the flight: every period of
simulated time one step of the influence model (eq. 1, ``planner.wind.WindTimeline``) takes
effect, and each snapshot is announced on ``utm/wind/forecast`` ``forecast_lead_s`` before (with
``forecast_error`` noise on the announced speeds). The wind's clock starts when the first UAV
takes off (its own or one heard on the bus), so that a run reproduces however long the set-up took. The crash rule and the strong-wind boundaries
the avoiders see always use the field in force. The queryable answers with the field in force
and the announced one.
"""

from __future__ import annotations

import collections
import selectors
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from planner.scenario import Scenario
from planner.wind import WindTimeline
from sim_vehicles.clock import SimClock
from sim_vehicles.dynamics import Status
from sim_vehicles.endpoint import Endpoint, convert_positions
from sim_vehicles.obstacles import Mover
from sim_vehicles.tracks import MAX_AHEAD_S
from sim_vehicles.vehicle import Vehicle
from utm_protocol.bus import DEFAULT_ENDPOINT, Bus, make_config
from utm_protocol.credentials import Credentials
from utm_protocol.messages import Forecast, Mission, State, decode_state, implausible
from utm_protocol.ports import Ports, networks_for


TICK_S = 0.01  # telemetry is sent at most 50 Hz (SET_MESSAGE_INTERVAL's cap): sending checked every 10 ms
LOOK_EVERY_S = 2e-4  # at most this long between two looks for MAVLink requests during a step (a look costs microseconds)


@dataclass
class FleetOptions:
    speedup: float = 1.0
    ports: Ports = field(default_factory=Ports)
    avoider: str = "drl"
    listen: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    connect: list[str] = field(default_factory=list)
    wind_seed: int | None = None
    only: list[int] | None = None  # UAV ids to run here (None: all)
    obstacles: bool = True
    epoch: float | None = None
    serve_forecast: bool = True
    signing_secret: bytes | None = None  # MAVLink 2 signing with the fleet key (None: unsigned)
    credentials: Credentials | None = None  # zenoh TLS and access control as this member (None: plain loopback TCP)


@dataclass
class FleetStats:
    steps: int = 0
    sim_time: float = 0.0
    wall_time: float = 0.0
    late_steps: int = 0
    endpoint_failures: int = 0  # MAVLink work of a vehicle that raised (a bug: said on stderr)

    @property
    def real_time_factor(self) -> float:
        return self.sim_time / self.wall_time if self.wall_time > 0 else 0.0


def _enough_files(wanted: int) -> None:
    """Raise this process's soft limit of open files towards `wanted` (many desktops start at 1024), up to the hard limit."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < wanted:
        resource.setrlimit(resource.RLIMIT_NOFILE, (wanted if hard == resource.RLIM_INFINITY else min(wanted, hard), hard))


class Fleet:
    def __init__(self, scenario: Scenario, options: FleetOptions = FleetOptions()) -> None:
        self.scenario, self.options = scenario, options
        self.timeline = WindTimeline(scenario.wind, scenario.regions, options.wind_seed)
        self.wind = self.timeline.speeds  # the truth in force
        self.in_force = self._forecast(0, 0.0, self.timeline.forecast(self.wind))
        self.announced: tuple[Forecast, np.ndarray] | None = None  # (as announced, the truth it will be)
        self.next_update: float | None = None  # when the next snapshot takes effect; None until the first take-off
        self.clock = SimClock(options.speedup, options.epoch if options.epoch is not None else time.time())
        self.dt = 1.0 / scenario.vehicles.control_rate_hz
        chosen = [(i, u) for i, u in enumerate(scenario.uavs) if options.only is None or u.id in options.only]
        options.ports.check(max((i for i, _ in chosen), default=0) + 1, networks_for([u.id for _, u in chosen]))
        _enough_files(2 * len(chosen) + 256)  # two UDP sockets a vehicle, and zenoh's
        self.bus = Bus(make_config(options.listen, options.connect, credentials=options.credentials))
        self.vehicles = [Vehicle(scenario, uav, self.wind, options.avoider) for _, uav in chosen]
        self.endpoints = [Endpoint(v, i, self.clock, options.ports, options.signing_secret) for (i, _), v in zip(chosen, self.vehicles)]
        self.movers = [Mover(spec, scenario) for spec in scenario.dynamic_obstacles] if options.obstacles else []
        self._heard: collections.deque[State] = collections.deque()
        self._missions: collections.deque[Mission] = collections.deque()
        self.bus.on_states(self._heard.append)
        self.bus.on_missions(self._missions.append)
        for v in self.vehicles:
            self.bus.declare_alive("vehicle", v.id)
        for m in self.movers:
            self.bus.declare_alive("obstacle", m.id)
        if options.serve_forecast:
            self.bus.serve_wind_forecast(self.forecast)
        self.stats = FleetStats()
        self._failed_endpoints: set[int] = set()
        self.profile: collections.Counter[str] = collections.Counter()  # wall s spent per part of the steps (bench/scale.py)
        self._someone_flying = False
        self.stop_event = threading.Event()
        self._next_mission_publish = 0.0
        self._published_mission: dict[int, int] = {}
        self._selector = selectors.DefaultSelector()  # epoll on Linux: no limit of 1024 sockets, a look costs the same for 10 or 3000
        for e in self.endpoints:
            for link in e.links:
                self._selector.register(link.sock, selectors.EVENT_READ, e)
        self._next_tick = 0.0
        self._answered_s = 0.0  # wall s of MAVLink answered inside the part of a step being timed
        self._next_look = 0.0  # perf_counter() after which the work in hand looks for MAVLink requests

    def _forecast(self, seq: int, t_effective: float, speeds: np.ndarray) -> Forecast:
        w = self.scenario.wind
        return Forecast(self.scenario.name, self.scenario.bounds, w.rows, w.cols, w.zeta, speeds, seq, t_effective)

    def forecast(self) -> list[Forecast]:
        """What the utm/wind/forecast queryable answers: the field in force, then the announced one."""
        announced = self.announced
        return [self.in_force] + ([announced[0]] if announced else [])

    def _advance_wind(self, t: float) -> None:
        """Announce the next snapshot `forecast_lead_s` before it is due, and put it in force when it is."""
        params = self.scenario.wind
        if not params.dynamic:
            return
        if self.next_update is None:
            if not self._someone_flying:
                return
            self.next_update = t + params.update_period_s  # the weather's clock starts with the first take-off
        for _ in range(2):  # a lead of one period announces the next snapshot in the step the last takes effect
            if self.announced is None and t >= self.next_update - params.lead - 1e-9:
                truth = self.timeline.advance()
                self.announced = (self._forecast(self.timeline.index, self.next_update, self.timeline.forecast(truth)), truth)
                if self.options.serve_forecast:
                    self.bus.publish_forecast(self.announced[0])
            if self.announced is not None and t >= self.announced[0].t_effective - 1e-9:
                self.in_force, self.wind = self.announced
                self.announced = None
                self.next_update += params.update_period_s
                for v in self.vehicles:
                    v.set_wind(self.wind)

    def close(self) -> None:
        self._selector.close()
        for e in self.endpoints:
            e.close()
        self.bus.close()

    def all_finished(self) -> bool:
        """Every vehicle done or crashed (and every mover that was due to move, done)."""
        return all(v.body.status in (Status.DONE, Status.CRASHED) for v in self.vehicles)

    def _serve(self, until_wall: float) -> None:
        """Answer MAVLink traffic until the wall-clock instant of the next step: a request is answered
        as soon as it arrives; telemetry, heartbeats and re-requests go out every ``TICK_S``."""
        timeout = 0.0
        while True:
            wall = self._answer(timeout)
            if wall >= self._next_tick:
                self._next_tick = wall + TICK_S
                convert_positions(self.endpoints, wall)
                for e in self._answering(self.endpoints):
                    self._guarded(e, e.tick, wall)
            remaining = until_wall - time.time()
            if remaining <= 0:
                return
            timeout = max(min(remaining, self._next_tick - time.time()), 0.0)
            if not self.endpoints:
                time.sleep(timeout)

    def _answer(self, timeout: float = 0.0) -> float:
        """Handle what arrived on the links (waiting up to `timeout` for something); the wall time."""
        ready = self._selector.select(timeout) if self.endpoints else []
        wall = time.time()
        for endpoint in {key.data for key, _ in ready}:
            self._guarded(endpoint, endpoint.poll, wall)
        self._next_look = time.perf_counter() + LOOK_EVERY_S
        return wall

    def _answering(self, items: list):
        """`items`, handling the MAVLink requests that arrived whenever ``LOOK_EVERY_S`` has passed since the last look."""
        for item in items:
            yield item
            began = time.perf_counter()
            if began >= self._next_look:
                self._answer()
                spent = time.perf_counter() - began
                self.profile["mavlink"] += spent
                self._answered_s += spent

    def _guarded(self, endpoint: Endpoint, work, wall: float) -> None:
        """One vehicle's MAVLink work; a failure of its own is said once and never takes the other vehicles down."""
        try:
            work(wall)
        except Exception as exc:
            self.stats.endpoint_failures += 1
            if endpoint.vehicle.id not in self._failed_endpoints:
                self._failed_endpoints.add(endpoint.vehicle.id)
                print(f"warning: UAV {endpoint.vehicle.id}'s MAVLink endpoint failed ({exc.__class__.__name__}: {exc}); "
                      "the fleet flies on", file=sys.stderr, flush=True)

    def step(self, t: float) -> None:
        lap = time.perf_counter()
        self._someone_flying = self._someone_flying or any(v.body.status == Status.FLYING for v in self.vehicles)
        self._advance_wind(t)
        while self._missions:  # before the states: a mission is accepted before its vehicle flies it
            mission = self._missions.popleft()
            for m in self.movers:
                m.hear_mission(mission.id, mission.waypoints)
        heard = []
        while self._heard:
            heard.append(self._heard.popleft())
        for s in heard:
            for m in self.movers:
                m.hear_state(s)
        self._someone_flying = self._someone_flying or any(s.kind == "vehicle" and s.status == "flying" for s in heard)
        lap = self._lap("other", lap)
        self._deliver(heard, t)
        lap = self._lap("tracks", lap)
        for v in self._answering(self.vehicles):
            v.step(t, self.dt)
        lap = self._lap("vehicles", lap)
        for m in self.movers:
            m.step(t, self.dt)
        lap = self._lap("other", lap)
        for v in self._answering(self.vehicles):
            self._publish(v.state())
        for m in self.movers:
            self._publish(m.state())
        wall = time.time()
        periodic = wall >= self._next_mission_publish  # for late joiners
        for v in self._answering(self.vehicles):
            if periodic or self._published_mission.get(v.id) != v.mission_version:
                self._published_mission[v.id] = v.mission_version
                self.bus.publish_mission(Mission(v.id, v.waypoints()))
        if periodic:
            self._next_mission_publish = wall + 1.0
        self._lap("bus", lap)

    def _publish(self, s: State) -> None:
        """Put a state of this process's own on the bus for the others, and hear it as they do: decoded from
        the same payload, never more exact than a vehicle of another process is heard."""
        payload = self.bus.publish_state(s, remote_only=True)
        if payload is not None:
            self._heard.append(decode_state(payload))

    def _lap(self, part: str, since: float) -> float:
        """Add the time since `since` to `part` of the step's cost (``profile``), less the requests
        answered meanwhile (counted as MAVLink's); the time now."""
        now = time.perf_counter()
        self.profile[part] += now - since - self._answered_s
        self._answered_s = 0.0
        return now

    def _deliver(self, heard: list[State], t: float) -> None:
        """Hand each vehicle the sightings it can sense or already tracks (the rest it would drop)."""
        if not heard or not self.vehicles:
            return
        index = {(s.kind, s.id): i for i, s in enumerate(heard)}  # the latest sighting of each object
        heard = [heard[i] for i in sorted(index.values())]
        index = {(s.kind, s.id): i for i, s in enumerate(heard)}
        where = np.array([s.position for s in heard])
        reach = np.array([s.radius for s in heard])
        believable = [implausible(s, t, MAX_AHEAD_S) is None for s in heard]  # the same for every vehicle here
        here = np.array([(v.body.x, v.body.y) for v in self.vehicles])
        ranges = np.array([v.tracks.sensing_range for v in self.vehicles])
        near = np.hypot(where[:, 0] - here[:, 0, None], where[:, 1] - here[:, 1, None]) <= ranges[:, None] + reach  # (vehicles, heard)
        for v, sensed in zip(self._answering(self.vehicles), near):
            tracked = [index[key] for key in v.tracks.keys if key in index]
            if tracked:
                sensed = sensed.copy()
                sensed[tracked] = True
            picked = np.flatnonzero(sensed).tolist()
            if picked:
                v.observe_many([heard[i] for i in picked], t, [believable[i] for i in picked])

    def run(self, duration: float | None = None, until_finished: bool = False, on_second=None) -> FleetStats:
        """Run until `duration` simulated seconds, everything finished, or stop_event."""
        began = time.time()
        k = max(int(np.ceil(self.clock.now() / self.dt)), 0)
        t0 = k * self.dt
        next_report = began + 1.0
        while not self.stop_event.is_set():
            t = k * self.dt
            if duration is not None and t > duration:
                break
            target = self.clock.wall_of(t)
            if time.time() > target + self.dt / self.clock.speedup:
                self.stats.late_steps += 1
            lap = time.perf_counter()
            self._serve(target)
            self._lap("mavlink", lap)
            self.step(t)
            self.stats.steps += 1
            self.stats.sim_time = t - t0
            k += 1
            if on_second is not None and time.time() >= next_report:
                next_report = time.time() + 1.0
                on_second(self)
            if until_finished and self.all_finished():
                self._serve(time.time() + 0.3)  # let the last reports go out
                break
        self.stats.wall_time = time.time() - began
        return self.stats


def counters_line(fleet: Fleet) -> str:
    """The fleet's counters at the end of a run (`sim-vehicles --stats`)."""
    links = [link for e in fleet.endpoints for link in e.links]
    reasons = fleet.bus.rejected.most_common(3)
    rejected = f"rejected on the bus: {fleet.bus.rejected_total}" + (f" ({'; '.join(f'{n} x {r}' for r, n in reasons)})" if reasons else "")
    return (f"stats: MAVLink {sum(e.handled for e in fleet.endpoints)} messages handled, {sum(link.sent for link in links)} sent, "
            f"{sum(link.bad_packets for link in links)} bad datagrams skipped; zenoh {rejected}; "
            f"separation lost {sum(v.separation_losses for v in fleet.vehicles)} times; "
            f"refused {sum(e.refused for e in fleet.endpoints)} malformed and {sum(e.unsigned_refused for e in fleet.endpoints)} unsigned; "
            f"disbelieved {sum(v.tracks.disbelieved for v in fleet.vehicles)} states (ahead of the clock or too fast)")


def status_line(fleet: Fleet) -> str:
    parts = [f"t={fleet.clock.now():7.1f}s"]
    for v in fleet.vehicles:
        b = v.body
        wp = f"{min(v.current + 1, len(v.items))}/{len(v.items)}" if v.items else "-"
        extra = f" ({b.crash_reason})" if b.status == Status.CRASHED else ""
        parts.append(f"UAV{v.id} {b.status.value:<7} wp {wp:>5} ({b.x:7.1f},{b.y:7.1f}) {np.hypot(b.vx, b.vy):4.1f} m/s"
                     f" trk {len(v.tracks)}{extra}")
    for m in fleet.movers:
        parts.append(f"OBS{m.id} ({m.position[0]:7.1f},{m.position[1]:7.1f})")
    return " | ".join(parts)
