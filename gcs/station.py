"""The ground station: the paper's Figure 1 end to end over MAVLink and zenoh.

connect -> current wind (zenoh forecast or the scenario) -> plan (database query -> tuning ->
insert, fresh A* fallback) -> missions (WGS84 items) uploaded to every vehicle in parallel and
read back to verify -> arm and start (PX4 mission mode) -> monitor until every UAV has reached
its target, crashed or gone silent -> report, picture, telemetry logs and .plan files.

``direct=True`` skips planning: each mission is the goal alone, so the onboard avoider steers
straight at it (the "DRL alone" runs of paper IV.D, Figures 7 and 8).
"""

from __future__ import annotations

import errno
import queue
import shutil
import struct
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from gcs.history import FIRST_PLAN, History
from gcs.link import LinkError, MavlinkClient, mavlink
from gcs.mission import mission_items, write_plans
from gcs.monitor import Monitor
from gcs.transfers import MissionJob
from gcs.replanning import Replanner
from gcs.report import report, timeline, trajectory_figure, write_report
from planner import exits
from planner.database import open_store
from planner.exits import CliError
from planner.outputs import say_created
from planner.geometry import polyline_length
from planner.scenario import Scenario
from planner.service import PlanningService, PlanResult
from planner.world import Raster
from utm_protocol.bus import DEFAULT_ENDPOINT, Bus, make_config, zenoh_error
from utm_protocol.credentials import Credentials
from utm_protocol.liveness import FIRST_HEARTBEAT_S, heartbeat_period
from utm_protocol.messages import Forecast, Mission, State
from utm_protocol.ports import SYSTEMS_PER_NETWORK, networks_for
from utm_protocol.signing import read_key


@dataclass
class StationOptions:
    db: str | None = None
    gcs_port: int = 14550
    gcs_listen: str = "127.0.0.1"  # the address the station's MAVLink port is bound on
    zenoh_connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    out: Path = Path("gcs-output")
    wind_source: str = "auto"  # "auto" (forecast if it answers, else the scenario), "forecast", "scenario"
    lost_after: float = 3.0  # seconds of the vehicles' clock without a heartbeat (utm_protocol.liveness)
    heartbeat_timeout: float = FIRST_HEARTBEAT_S  # wall seconds to wait for the vehicles' first heartbeats
    spawned_failures: Callable[[], list[str]] | None = None  # for vehicles this station started: what those that exited said
    live: bool = True
    speedup: float = 1.0
    signing_key: Path | None = None  # the fleet key file: MAVLink 2 signing (None: unsigned)
    zenoh_credentials: Credentials | None = None  # zenoh TLS + access control as this member (None: plain TCP)
    replan: bool = True  # answer forecasts of new wind in flight (False: `--no-replan`, fly the first plan regardless)


def id_list(ids: list[int], shown: int = 12) -> str:
    """UAV ids for a message: all of a few, or how many and the range of many."""
    return str(list(ids)) if len(ids) <= shown else f"{len(ids)} UAVs, ids {min(ids)}-{max(ids)}"


STALL_S = 20.0  # wall seconds without the vehicles' clock moving after which a flight is given up
FULL_DISK_WAIT_S = 60.0  # how long the outputs wait for space on a full disk
SILENT_FLEET_S = 120.0  # ... at least, while every UAV is silent at once (a paused fleet): its clock is waited for
PARALLEL_LINKS = 32  # vehicles set up at once (threads waiting on their answers); missions go up through gcs.transfers
UNREAD_STREAMS = (  # telemetry a UTM station does not read: positions come from the zenoh bus, progress from MISSION_CURRENT
    mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
)


def quiet_streams(client: MavlinkClient, ids: list[int]) -> int:
    """Turn off, on this station's link only, the streams it does not read (SET_MESSAGE_INTERVAL -1, as
    QGroundControl sets the ones it wants): about 9 messages a second per vehicle instead of 25, on both
    sides. Best effort: a vehicle that refuses keeps streaming. The number of settings refused."""
    def one(uav_id: int) -> int:
        refused = 0
        for msg_id in UNREAD_STREAMS:
            try:
                refused += client.command(uav_id, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1) != mavlink.MAV_RESULT_ACCEPTED
            except LinkError:
                refused += 1
        return refused

    with ThreadPoolExecutor(max_workers=max(min(len(ids), PARALLEL_LINKS), 1)) as pool:
        return sum(pool.map(one, ids))


class StationError(CliError):
    """The flight cannot go on; the message says why."""

    status = exits.LINK


def link_errors(ids: list[int], work: Callable[[int], object]) -> list[str]:
    """`work(uav_id)` for every vehicle, PARALLEL_LINKS at once (each waits on its own vehicle's answers,
    which one after another a thousand vehicles would add up); what failed, as messages, in id order."""
    errors = []
    with ThreadPoolExecutor(max_workers=max(min(len(ids), PARALLEL_LINKS), 1)) as pool:
        for future in [pool.submit(work, uav_id) for uav_id in ids]:
            try:
                future.result()
            except LinkError as exc:
                errors.append(str(exc))
    return errors


def _failed(errors: list[str], total: int, what: str) -> StationError:
    shown = "; ".join(errors[:5]) + (f"; and {len(errors) - 5} more vehicles" if len(errors) > 5 else "")
    return StationError(f"{len(errors)} of {total} {what}: {shown}")


class NoVehiclesError(StationError):
    """No heartbeat, or no state on the bus, from some vehicle within the wait."""

    status = exits.NO_VEHICLES


class ScenarioMismatchError(StationError):
    """The vehicles fly another world than the station's scenario."""

    status = exits.BAD_INPUT


def scenario_mismatch(scenario: Scenario, forecast: Forecast) -> list[str]:
    """How the world the vehicles fly (their wind forecast) differs from the station's scenario."""
    differences = []
    if forecast.scenario != scenario.name:
        differences.append(f"scenario {forecast.scenario!r}, not {scenario.name!r}")
    if not np.allclose(forecast.bounds, scenario.bounds):
        differences.append(f"bounds {list(forecast.bounds)}, not {list(scenario.bounds)}")
    if (forecast.rows, forecast.cols) != (scenario.wind.rows, scenario.wind.cols):
        differences.append(f"a {forecast.rows} x {forecast.cols} wind grid, not {scenario.wind.rows} x {scenario.wind.cols}")
    return differences


def direct_paths(scenario: Scenario) -> dict[int, np.ndarray]:
    """One straight leg from each UAV's start to its goal: no path planning (paper IV.D)."""
    return {u.id: np.array([u.start, u.goal], dtype=float) for u in scenario.uavs}


def flight_time_limit(scenario: Scenario, paths: dict[int, np.ndarray]) -> float:
    """Simulated seconds a flight may take: 3x the longest mission at its UAV's top speed, plus 10 s."""
    speed = {u.id: u.max_speed for u in scenario.uavs}
    longest = max(polyline_length(p) / speed[i] for i, p in paths.items())
    return 3.0 * longest + 10.0


class GroundStation:
    def __init__(self, scenario: Scenario, options: StationOptions, say: Callable[[str], None] = print) -> None:
        self.scenario, self.options, self.say = scenario, options, say
        self.client: MavlinkClient | None = None
        self.bus: Bus | None = None
        self.monitor: Monitor | None = None
        self.planned_wind: np.ndarray | None = None  # the field the first plan was made for (the live map shows it before take-off)
        self._pending: list = []
        self._forecasts: list[Forecast] = []  # heard before the flight; the replanner takes them at the start
        self.replanner: Replanner | None = None
        self.planned_seq = 0  # the sequence number of the forecast the plan was made for
        self._tlogs: dict[int, Any] = {}
        self._lock = threading.Lock()
        self.history = History(scenario)  # the plans this flight stores, and the forecasts they were made from
        self._states: queue.SimpleQueue[State | None] = queue.SimpleQueue()  # heard on the bus, for ``_monitor_states``
        self._state_thread: threading.Thread | None = None

    # -- connections ---------------------------------------------------------------------
    def connect(self) -> None:
        try:
            secret = read_key(self.options.signing_key) if self.options.signing_key is not None else None
            self.client = MavlinkClient(self.options.gcs_port, self.options.gcs_listen, secret=secret,
                                        networks=networks_for(u.id for u in self.scenario.uavs))
            self.client.heartbeat_period = heartbeat_period(self.options.speedup)  # 1 Hz on the vehicles' clock
        except ValueError as exc:  # the key file
            raise CliError(f"--signing-key {exc}") from None
        except OSError as exc:
            raise StationError(f"cannot listen for vehicles on UDP port {self.options.gcs_port}: {exc}") from None
        self.client.on_message(self._log_tlog)
        try:
            self.bus = Bus(make_config([], self.options.zenoh_connect, credentials=self.options.zenoh_credentials))
        except ValueError as exc:
            raise CliError(str(exc)) from None
        except zenoh.ZError as exc:
            raise StationError(f"cannot open the zenoh session: {zenoh_error(exc)}") from None
        Monitor.warm_up()  # before any state comes in
        self._state_thread = threading.Thread(target=self._monitor_states, name="station-states", daemon=True)
        self._state_thread.start()
        self.bus.on_states(self._states.put)
        self.bus.on_liveliness(self._on_liveliness)
        self.bus.on_forecasts(self._on_forecast)
        self.bus.on_missions(self._on_mission)
        ids = [u.id for u in self.scenario.uavs]
        self.say(f"waiting up to {self.options.heartbeat_timeout:g} s for the heartbeats of vehicle(s) {id_list(ids)} on {self.udp_ports()}")
        try:
            self.client.wait_heartbeats(ids, self.options.heartbeat_timeout, self._still_waiting)
        except LinkError as exc:
            raise NoVehiclesError(str(exc)) from None
        self._wait_for_states(ids)
        self._quiet_streams(ids)
        forecast = self.bus.get_wind_forecast(timeout=3.0)
        if forecast is not None and (differences := scenario_mismatch(self.scenario, forecast)):
            raise ScenarioMismatchError(f"the vehicles fly another world than {self.scenario.path}: theirs has {'; '.join(differences)}")
        networks = len(self.client.ports)
        naming = f"system ids {id_list(ids)}" if networks == 1 else (
            f"{networks} MAVLink networks of {SYSTEMS_PER_NETWORK}: UAV k is system (k - 1) % {SYSTEMS_PER_NETWORK} + 1 "
            f"of network (k - 1) // {SYSTEMS_PER_NETWORK}")
        self.say(f"connected to {len(ids)} vehicles on {self.udp_ports()} ({naming}) and on zenoh")

    def _still_waiting(self, missing: list[int], left: float) -> None:
        """Once a second while the heartbeats are awaited: say so, and give up at once on spawned vehicles that exited."""
        failures = self.options.spawned_failures() if self.options.spawned_failures is not None else []
        if failures:
            raise NoVehiclesError(f"the vehicles exited before their first heartbeat: {'; '.join(failures)}")
        self.say(f"  still waiting for the heartbeat of vehicle(s) {id_list(missing)}: {left:.0f} s left")

    def udp_ports(self) -> str:
        ports = self.client.ports
        return f"UDP {ports[0]}" if len(ports) == 1 else f"UDP {ports[0]}-{ports[-1]} (one per MAVLink network)"

    def _quiet_streams(self, ids: list[int]) -> None:
        refusals = quiet_streams(self.client, ids)
        if refusals:
            self.say(f"{refusals} stream settings were refused or not answered: those vehicles stream all their telemetry")

    def _wait_for_states(self, ids: list[int]) -> None:
        where = ", ".join(self.options.zenoh_connect)
        deadline = time.time() + self.options.heartbeat_timeout
        next_word = time.time() + 1.0
        missing = set(ids)
        while time.time() < deadline:
            with self._lock:
                missing = set(ids) - {s.id for s in self._pending if s.kind == "vehicle"}
            if not missing:
                return
            if time.time() >= next_word:
                next_word += 1.0
                self.say(f"  waiting for the states of vehicle(s) {sorted(missing)} on zenoh ({where}): {deadline - time.time():.0f} s left")
            time.sleep(0.05)
        raise NoVehiclesError(f"no state on the zenoh bus ({where}) from vehicle(s) {sorted(missing)} within {self.options.heartbeat_timeout:g} s")

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
        if self._state_thread is not None:
            self._states.put(None)
            self._state_thread.join(timeout=5.0)
        if self.client is not None:
            self.client.close()
        for f in self._tlogs.values():
            f.close()

    def _monitor_states(self) -> None:
        """The states heard on the bus, in the order heard, monitored on a thread of the station's own: zenoh's
        callback only queues them, so the station's work never holds up zenoh's thread (and its links)."""
        while (s := self._states.get()) is not None:
            try:
                self._on_state(s)
            except Exception as exc:  # a bug of ours: said, and the states after it still monitored
                print(f"error: monitoring the state of {s.kind} {s.id} failed: {exc!r}", file=sys.stderr)

    def _on_state(self, s: State) -> None:
        """A state heard on the bus (from ``_monitor_states``): held until the flight starts, then monitored."""
        with self._lock:
            if self.monitor is None:
                self._pending.append(s)
                return
        self.monitor.on_state(s)

    def _on_mission(self, mission: Mission) -> None:
        monitor = self.monitor
        if monitor is not None:
            monitor.on_mission(mission.id, mission.waypoints)

    def _on_forecast(self, forecast: Forecast) -> None:
        """A forecast announced on the bus (zenoh's thread): to the replanner, or kept until it exists."""
        with self._lock:
            if self.replanner is None:
                self._forecasts.append(forecast)
                return
        self.replanner.hear(forecast)

    def _on_liveliness(self, kind: str, ident: int, alive: bool) -> None:
        """A vehicle's liveliness token appeared or vanished (zenoh's thread): noted as an event during the flight."""
        monitor = self.monitor
        if monitor is not None and kind == "vehicle" and ident in monitor.uavs:
            monitor.note(f"UAV {ident} {'joined' if alive else 'left'} the zenoh bus (liveliness token {'declared' if alive else 'gone'})")

    def _log_tlog(self, system_id: int, msg: Any) -> None:
        """MAVProxy's .tlog: each packet after its receive time as big-endian microseconds."""
        f = self._tlogs.get(system_id)
        if f is None:
            if system_id not in {u.id for u in self.scenario.uavs}:
                return
            self.options.out.mkdir(parents=True, exist_ok=True)
            f = self._tlogs[system_id] = open(self.options.out / f"uav{system_id}.tlog", "wb")
        f.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())

    # -- planning ------------------------------------------------------------------------
    def current_wind(self) -> tuple[np.ndarray, str]:
        source = self.options.wind_source
        if source in ("auto", "forecast") and self.bus is not None:
            answers = self.bus.get_wind(timeout=3.0)
            if answers and not scenario_mismatch(self.scenario, answers[0]):
                self.planned_seq = answers[0].seq
                with self._lock:
                    self._forecasts.extend(answers[1:])  # an announced field: checked as soon as the UAVs fly
                return answers[0].speeds, f"zenoh forecast (utm/wind/forecast, seq {answers[0].seq})"
            if source == "forecast":
                raise StationError("no wind forecast answered on utm/wind/forecast")
        return self.scenario.current_wind(), f"scenario file (seed {self.scenario.wind.seed})"

    def plan(self, wind: np.ndarray) -> PlanResult:
        with open_store(self.options.db) as store:
            say_created(store, self.say)
            result = PlanningService(store).plan(self.scenario, wind)
        m = result.match
        self.history.forecast(0.0, self.planned_seq, wind)
        self.history.stored(result.plan_id, self.planned_seq, FIRST_PLAN)
        where = f"retrieved plan {m.id} at distance {m.distance:.3f}" if m else "no stored plan for this mission"
        t = result.timings
        self.say(f"plan: {where}; query {t['query_s'] * 1e3:.1f} ms, tuning {t['tuning_s'] * 1e3:.1f} ms, "
                 f"fresh A* {t['fresh_s'] * 1e3:.1f} ms; stored as plan {result.plan_id}")
        for u in result.uavs:
            how = f"tuned from plan {u.retrieved_plan}, {u.repaired} repaired" if u.method == "tuned" else f"fresh A* ({u.fresh_reason})"
            self.say(f"  UAV {u.uav_id}: {len(u.waypoints)} waypoints, {u.length:.1f} m, {how}")
        return result

    # -- missions ------------------------------------------------------------------------
    def upload(self, paths: dict[int, np.ndarray]) -> None:
        """Every vehicle's mission uploaded and read back, all side by side (``gcs.transfers``)."""
        jobs = {uav_id: MissionJob(mission_items(self.client.encoder, uav_id, paths[uav_id], self.scenario)) for uav_id in paths}
        results = self.client.transfer_missions(jobs)
        errors = [results[uav_id].error for uav_id in sorted(results) if results[uav_id].error is not None]
        if errors:
            raise _failed(errors, len(paths), "missions not uploaded")
        self.say(f"missions uploaded and verified on {len(paths)} vehicles")

    def start(self) -> None:
        def one(uav_id: int) -> None:
            self.client.arm(uav_id)
            self.client.set_mission_mode(uav_id)

        errors = link_errors([u.id for u in self.scenario.uavs], one)
        if errors:
            raise _failed(errors, len(self.scenario.uavs), "vehicles not armed and started")
        self.say("armed; missions started (PX4 AUTO.MISSION)")

    # -- the whole mission ----------------------------------------------------------------
    def run(self, direct: bool = False, time_limit: float | None = None,
            on_tick: Callable[[Monitor], None] | None = None) -> dict:
        """Wind -> plan (or the direct legs) -> upload -> fly -> outputs; returns the report.

        The flight ends when every UAV has finished, or after `time_limit` simulated seconds
        (default `flight_time_limit`), when the unfinished ones are reported so.
        """
        wind, source = self.current_wind()
        self.planned_wind = wind
        self.say(f"wind: {source}; {len(self.scenario.world.strong_regions(wind))} regions above zeta = {self.scenario.wind.zeta:g} m/s")
        if direct:
            paths = direct_paths(self.scenario)
            planning = {"wind_source": source, "method": "direct: no path planning, the avoider steers straight at each goal"}
            self.say("no path planning (direct): each mission is its goal alone")
        else:
            result = self.plan(wind)
            paths = {u.uav_id: u.waypoints for u in result.uavs}
            planning = planning_record(result, source)
        self.upload(paths)
        limit = time_limit if time_limit is not None else flight_time_limit(self.scenario, paths)
        monitor = self.fly(paths, wind, limit, on_tick, replan=self.options.replan and not direct)
        return self.outputs(monitor, monitor.wind_at(monitor.sim_time), paths, planning, direct)

    # -- flight --------------------------------------------------------------------------
    def fly(self, paths: dict[int, np.ndarray], wind: np.ndarray, time_limit: float,
            on_tick: Callable[[Monitor], None] | None = None, replan: bool = False) -> Monitor:
        """Start the missions and monitor them until all have finished or `time_limit` simulated
        seconds have passed (or, should the vehicles' clock stall, that long in wall time plus 20 s).
        Forecasts of new wind are answered in flight (``replanning``); with `replan` False they are
        still checked and reported, and nothing is replanned."""
        store = open_store(self.options.db) if self.scenario.wind.dynamic else None
        monitor = Monitor(self.scenario, paths, self.client, wind, self.options.lost_after, self.options.speedup)
        # made (and its kernels compiled) outside the lock: zenoh's callbacks must never wait on it
        replanner = None if store is None else Replanner(self.scenario, self.client, monitor, PlanningService(store), self.planned_seq,
                                                         self.say, enabled=replan, history=self.history)
        with self._lock:
            self.monitor = monitor
            self._pending = []  # states from before the flight are not part of it
            self.replanner = replanner
            for forecast in self._forecasts if replanner is not None else ():
                replanner.hear(forecast)
            self._forecasts = []
        try:
            self.start()
            self._watch(time_limit, on_tick)
            time.sleep(0.3)  # the last states
        except KeyboardInterrupt:  # Ctrl-C: what has been flown is still reported
            self.monitor.interrupted = True
            self.monitor.note("interrupted (Ctrl-C): the flight was not finished; the report is partial")
        finally:
            if store is not None:
                store.close()
        self.monitor.check_links()
        self._check_wind_reports()
        self._keep_history()
        for event in self.monitor.events:
            self.say(f"  event at {event['flight_time_s'] if event['flight_time_s'] is not None else '-'} s: {event['text']}")
        return self.monitor

    def _watch(self, time_limit: float, on_tick: Callable[[Monitor], None] | None) -> None:
        """Until every UAV has finished or `time_limit` simulated seconds of flight, or the vehicles' clock
        stalls for ``STALL_S`` of wall time. A fleet that runs behind its speed-up (a loaded machine) is
        waited for as long as its clock moves: a deadline in wall time cut such flights short. A fleet whose
        every vehicle is silent at once (paused, or its link stalled) is waited for ``_silent_wait``."""
        monitor = self.monitor
        progress_at, progress = time.time(), monitor.flight_time()
        silent_since: float | None = None  # wall time every UAV went silent at once (a paused fleet)
        next_line = 0.0
        while True:
            now = time.time()
            if monitor.flight_time() > progress:
                progress_at, progress = now, monitor.flight_time()
            if monitor.all_silent():  # its clock is waited for, not judged stalled: it goes on where it stopped
                silent_since = silent_since if silent_since is not None else now
                progress_at = now
                if now - silent_since > (wait := self._silent_wait(time_limit - progress)):
                    self.say(f"every vehicle silent for {wait:.0f} s at {progress:.0f} s of flight: unfinished UAVs stay so")
                    return
            else:
                silent_since = None
                if now - progress_at > STALL_S:
                    self.say(f"the vehicles' clock stalled at {progress:.0f} s of flight for {STALL_S:.0f} s: unfinished UAVs stay so")
                    return
            monitor.check_links()
            self._check_wind_reports()
            if self.replanner is not None:
                self.replanner.poll(self.options.speedup)
            if on_tick is not None:
                on_tick(monitor)
            if monitor.finished():
                return
            if monitor.flight_time() >= time_limit:
                self.say(f"time limit: {time_limit:.0f} s of flight, unfinished UAVs stay so")
                return
            if self.options.live and time.time() >= next_line:
                next_line = time.time() + 1.0
                self.say(monitor.live_line())
            time.sleep(0.05)

    def _silent_wait(self, flight_left: float) -> float:
        """Wall seconds a fleet silent at once is waited for: as long as the rest of the flight would take, and
        at least ``SILENT_FLEET_S``."""
        return max(SILENT_FLEET_S, flight_left / self.options.speedup)

    def _check_wind_reports(self) -> None:
        """The vehicles' wind measurements (WIND_COV) against the forecasts planned on."""
        for uav_id, state in list(self.client.vehicles.items()):
            position = self.monitor.position(uav_id) if uav_id in self.monitor.uavs else None
            while state.wind_reports:
                t, speed = state.wind_reports.popleft()
                if position is not None:
                    proved = self.history.measured(uav_id, t, position, speed)
                    if proved:
                        self.monitor.note(proved)

    def _keep_history(self) -> None:
        """Take out of the store this flight's plans made from forecasts the vehicles proved false."""
        if not self.history.disproved:
            return
        try:
            with open_store(self.options.db) as store:
                self.history.settle(PlanningService(store))
        except Exception as exc:  # the store went away: the flight is still reported
            self.monitor.note(f"the plans of forecasts proved false could not be taken out ({exc.__class__.__name__}: {exc})")
        for e in self.history.dropped:
            self.monitor.note(f"history: plan {e['plan_id']} ({e['what']}) taken out: forecast {e['forecast_seq']} proved false")

    def _copy_scenario(self, out: Path) -> Path:
        """The scenario (and the rasters it names) beside the report: with the tlogs, all that `gcs replay` needs."""
        copy = out / "scenario.toml"
        source = self.scenario.path
        if not source.is_file() or source.resolve() == copy.resolve():
            return copy
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, copy)
        for raster in (o for o in self.scenario.obstacles if isinstance(o, Raster)):
            if raster.source and not Path(raster.source).is_absolute() and (source.parent / raster.source).is_file():
                (out / raster.source).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source.parent / raster.source, out / raster.source)
        return copy

    def outputs(self, monitor: Monitor, wind: np.ndarray, paths: dict[int, np.ndarray], planning: dict, direct: bool = False) -> dict:
        out = self.options.out
        data = report(monitor, self.scenario, planning)
        data["bus_rejected"] = self.bus.rejected_total if self.bus is not None else 0
        if self.replanner is not None:
            data["replanning"] = self.replanner.report()
        data["history"] = self.history.report()
        if "stored_plan" in data.get("planning", {}):
            data["planning"]["stored_plan"] = self.history.initial_plan_id
        for f in self._tlogs.values():
            f.flush()
        title = "flown trajectories, no path planning (direct)" if direct else "flown trajectories (planned dashed)"
        if monitor.interrupted:
            title += ", interrupted"
        data["timeline"] = timeline(monitor)
        data["files"] = {"report": str(out / "report.json")}
        self._written(out / "report.json", lambda: write_report(out / "report.json", data))  # the report first: it matters most
        data["files"].update({
            "scenario": str(self._written(out / "scenario.toml", lambda: self._copy_scenario(out))),
            "figure": str(self._written(out / "trajectories.png",
                                        lambda: trajectory_figure(out / "trajectories.png", monitor, self.scenario, wind, title))),
            "plans": [str(p) for p in self._written(out, lambda: write_plans(out, self.scenario, paths))],
            "tlogs": [str(out / f"uav{i}.tlog") for i in sorted(self._tlogs)],
        })
        self._written(out / "report.json", lambda: write_report(out / "report.json", data))
        return data

    def _written(self, where: Path, write: Callable[[], Any]) -> Any:
        """`write()`, again each second while the disk is full (for up to ``FULL_DISK_WAIT_S``), said once; past that,
        or on any other failure to write, one line naming where (``StationError``)."""
        deadline, said = time.time() + FULL_DISK_WAIT_S, False
        while True:
            try:
                return write()
            except OSError as exc:
                if exc.errno != errno.ENOSPC or time.time() > deadline:
                    raise StationError(f"cannot write {where}: {exc.strerror or exc} (the flight is over; its outputs "
                                       f"written before are in {self.options.out})") from None
                if not said:
                    said = True
                    self.say(f"{where}: the disk is full; trying again each second for {FULL_DISK_WAIT_S:g} s (free some space)")
                time.sleep(1.0)


def planning_record(result: PlanResult, wind_source: str) -> dict:
    """What the report says of the planning: where the wind came from, the plan retrieved and stored, timings."""
    return {
        "wind_source": wind_source,
        "method": "database query, tuning, A*",
        "retrieved_plan": result.match.id if result.match else None,
        "distance": round(result.match.distance, 6) if result.match else None,
        "stored_plan": result.plan_id,
        "timings": {k: round(v, 6) for k, v in result.timings.items()},
        "methods": {str(u.uav_id): u.method for u in result.uavs},
    }


def summary_table(data: dict) -> str:
    """The report as a table: separations are disc-to-disc gaps, clearances disc-to-shape gaps (m)."""
    columns = [("UAV", 4), ("outcome", 10), ("time s", 8), ("length m", 9), ("sep UAV", 8), ("sep dyn obst", 13),
               ("clear static", 13), ("clear wind", 11), ("max xtrack", 11)]
    keys = ["flight_time_s", "flown_length_m", "min_separation_to_uavs_m", "min_separation_to_dynamic_obstacles_m",
            "min_clearance_to_static_obstacles_m", "min_clearance_to_strong_wind_m", "max_cross_track_m"]
    fmt = lambda v, w: f"{v:>{w}.1f}" if isinstance(v, (int, float)) else f"{'-':>{w}}"  # noqa: E731
    lines = [" ".join(f"{name:>{w}}" for name, w in columns)]
    for u in data["uavs"]:
        cells = [f"{u['id']:>4}", f"{u['outcome']:>10}"] + [fmt(u[k], w) for k, (_, w) in zip(keys, columns[2:])]
        lines.append(" ".join(cells))
    j = data["J_total_flight_time_s"]
    lines.append(f"J = sum of flight times = {j:.1f} s" if j is not None else "J undefined: not every UAV reached its target")
    if data.get("interrupted"):
        lines.append("interrupted: the flight did not finish; this report is partial")
    return "\n".join(lines)
