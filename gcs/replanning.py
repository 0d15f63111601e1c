"""Replanning in flight for wind that changes: conformance to each forecast, and new missions.

For every forecast the vehicles announce (``utm/wind/forecast``, ahead of the field taking
effect), the station checks each flying or holding UAV's remaining path, from where the UAV is
now through the rest of its mission, against the announced field's C_free (the UAV's radius and
clearance). An affected UAV is replanned from its position to its goal by the planning service:
the stored plan of its mission whose wind is nearest to the forecast (eq. 5), taken from its
point nearest the UAV and tuned (Algorithm 2), else A* from the position. The new mission goes up
over MAVLink while the UAV stays in AUTO.MISSION: upload, read back, then set the current item
(1: item 0 is where the UAV was), so it flies on without stopping or turning back. The plans as
flown (the mission so far, then the new rest) are stored in the database for that wind.

Where no path exists (boxed in, or the goal under strong wind) the UAV holds: PX4's AUTO.LOITER
where it is, or at the nearest point of C_free (MAV_CMD_DO_REPOSITION) when where it is will be
under strong wind; a later forecast that opens a way resumes it. A forecast on another grid, with
a sequence number that does not follow or jumps further than the time since the last one allows
(the fleet announces one forecast per update period), or taking effect in the past or more than two
periods ahead is rejected with its reason; one with regions the wind model (eq. 1) cannot produce from the last trusted forecast is
flagged and planned on with the stronger of the old and the announced speed there; an upload the vehicle refuses or does not answer is retried once, then reported, and the
UAV keeps its old mission, held if that one is unsafe. No forecast for three update periods is
reported as a lost forecast.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np

from gcs.history import History
from gcs.link import LinkError, MavlinkClient
from gcs.mission import frame_of, mission_items
from gcs.monitor import Monitor
from gcs.transfers import MissionJob
from planner.astar import NoPathError
from planner.geometry import polyline_length
from planner.scenario import Scenario
from planner.service import PlanningService, UavPlan
from planner.wind import implausible_regions
from utm_protocol.messages import Forecast

PAST_TOLERANCE_S = 1.0  # a forecast may arrive this late (simulated s) and still be planned on
SEQ_SLACK = 3  # forecasts beyond one per update period that a sequence number may jump (a late announcement, a lost one)


class ForecastGate:
    """Accepts the forecasts the station can plan on, says why it refuses the others, and flags the
    regions of an accepted one that the wind model (eq. 1) cannot produce from the last forecast
    that was not flagged (``implausible``)."""

    def __init__(self, scenario: Scenario, last_seq: int = -1, field: np.ndarray | None = None) -> None:
        self.scenario, self.last_seq = scenario, last_seq
        self.last_at = 0.0  # simulated time the latest forecast was accepted (the fleet's clock starts at 0)
        self.trusted = (last_seq, None if field is None else np.asarray(field, dtype=float))  # (seq, speeds)

    def implausible(self, forecast: Forecast) -> np.ndarray:
        """Regions of `forecast` beyond what eq. (1) allows since the last trusted forecast (none: it becomes that)."""
        seq, speeds = self.trusted
        if speeds is None:
            self.trusted = (forecast.seq, np.asarray(forecast.speeds, dtype=float))
            return np.zeros(0, dtype=np.int64)
        regions = implausible_regions(self.scenario.wind, self.scenario.regions, speeds, forecast.speeds, max(forecast.seq - seq, 1))
        if not len(regions):
            self.trusted = (forecast.seq, np.asarray(forecast.speeds, dtype=float))
        return regions

    def refusal(self, forecast: Forecast, now: float) -> str | None:
        """Why `forecast` cannot be used at simulated time `now`, or None (and it becomes the latest)."""
        w = self.scenario.wind
        if (forecast.rows, forecast.cols) != (w.rows, w.cols):
            return f"forecast {forecast.seq}: a {forecast.rows} x {forecast.cols} grid, not the scenario's {w.rows} x {w.cols}"
        if forecast.seq <= self.last_seq:
            return f"forecast {forecast.seq}: its sequence number does not follow {self.last_seq}"
        if forecast.t_effective < now - PAST_TOLERANCE_S:
            return f"forecast {forecast.seq}: takes effect at t = {forecast.t_effective:.1f} s, in the past (now {now:.1f} s)"
        period = w.update_period_s
        if period > 0 and forecast.t_effective > now + 2 * period + PAST_TOLERANCE_S:
            return f"forecast {forecast.seq}: takes effect at t = {forecast.t_effective:.1f} s, more than two update periods ahead (now {now:.1f} s)"
        possible = SEQ_SLACK + (math.ceil(max(now - self.last_at, 0.0) / period) if period > 0 else 0)
        if forecast.seq - self.last_seq > possible:
            return (f"forecast {forecast.seq}: its sequence number jumps from {self.last_seq}, where at most {possible} "
                    f"forecasts can have been announced since")
        self.last_seq, self.last_at = forecast.seq, now
        return None


@dataclass
class ReplanRecord:
    """One UAV's answer to one forecast, as the report lists it."""

    uav: int
    forecast_seq: int
    flight_time_s: float
    cause: str  # which regions changed, and why this UAV was affected
    source: str  # "database + tuning", "A*", "hold", "resume", "failed"
    latency_s: float | None  # forecast arrival to the new mission accepted (or the hold commanded)
    length_m: float | None = None
    detail: str = ""


def changed_regions(old: np.ndarray, new: np.ndarray, zeta: float) -> tuple[list[int], list[int], list[int]]:
    """(regions whose speed changed, regions turning strong, regions calming below zeta)."""
    changed = np.flatnonzero(np.abs(new - old) > 1e-9)
    strong = np.flatnonzero((new > zeta) & (old <= zeta))
    calm = np.flatnonzero((new <= zeta) & (old > zeta))
    return changed.tolist(), strong.tolist(), calm.tolist()


class Replanner:
    """Takes forecasts from zenoh's thread and answers them in the station's loop (``poll``)."""

    def __init__(self, scenario: Scenario, client: MavlinkClient, monitor: Monitor, service: PlanningService, planned_seq: int,
                 say: Callable[[str], None], enabled: bool = True, history: History | None = None) -> None:
        self.scenario, self.client, self.monitor, self.service, self.say = scenario, client, monitor, service, say
        self.enabled = enabled
        self.history = history if history is not None else History(scenario)  # the plans stored, by forecast
        self.retrieve = True  # plan through the database (False: fresh A* only, the benchmark's peer)
        self.last_planning_s = 0.0  # the planning service's share of the last answer
        self.last_accepted_at = 0.0  # perf_counter() when the last answer's missions were all accepted
        self.field = np.asarray(monitor.wind, dtype=float)  # the wind the station believes is coming
        self.gate = ForecastGate(scenario, planned_seq, self.field)
        self.records: list[ReplanRecord] = []
        self.rejected: list[str] = []
        self.flagged: list[dict] = []  # forecasts with regions the wind model cannot produce
        self._inbox: collections.deque[tuple[Forecast, float]] = collections.deque()
        self._last_forecast_at = time.time()
        self._lost_reported = False
        self._lock = threading.Lock()
        # each UAV's way so far before its current mission: with the current mission, the plan as flown
        self._before: dict[int, np.ndarray] = {uav_id: np.zeros((0, 2)) for uav_id in monitor.uavs}
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the tuning and search kernels before the flight (the first call can take seconds,
        which at a speed-up of 50 is minutes of flight): one replan of one UAV from its start, not flown."""
        if not self.enabled:
            return
        uav = self.scenario.uavs[0]
        field = self.field.copy()  # with one region on its plan turned strong, so that tuning repairs a stretch too
        regions = self.scenario.regions
        path = self.monitor.uavs[uav.id].planned if uav.id in self.monitor.uavs else np.array([uav.start, uav.goal])
        samples = np.vstack([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])]) if len(path) > 1 else path
        ends = {regions.region_index(*uav.start), regions.region_index(*uav.goal)}
        crossed = [r for r in dict.fromkeys(regions.region_index(*q) for q in samples) if r not in ends]
        if crossed:
            field[crossed[len(crossed) // 2]] = self.scenario.wind.zeta + 1.0
        try:
            for wind in (self.field, field):
                self.service.replan(self.scenario, wind, {uav.id: tuple(uav.start)})
            self.service.replan(self.scenario, field, {uav.id: tuple(uav.start)}, retrieve=False)
        except Exception as exc:  # a warm-up must never stop a flight
            self.say(f"replanning warm-up failed ({exc.__class__.__name__}: {exc})")

    def hear(self, forecast: Forecast) -> None:
        """A forecast from the bus (zenoh's thread): queued with its arrival time."""
        self._inbox.append((forecast, time.perf_counter()))

    # -- the station's loop --------------------------------------------------------------
    def poll(self, speedup: float) -> None:
        while self._inbox:
            forecast, arrived = self._inbox.popleft()
            reason = self.gate.refusal(forecast, self.monitor.sim_time)
            if reason is not None:
                if not reason.endswith(f"does not follow {forecast.seq}"):  # the same forecast again (several fleet processes)
                    self.rejected.append(reason)
                    self.monitor.note(f"rejected {reason}")
                continue
            self._last_forecast_at = time.time()
            self._lost_reported = False
            self.answer(self.believed(forecast), arrived)
        period = self.scenario.wind.update_period_s
        if period > 0 and not self._lost_reported and time.time() - self._last_forecast_at > 3 * period / speedup:
            self._lost_reported = True
            self.monitor.note(f"forecast lost: no wind forecast for three update periods ({3 * period:g} s)")

    def believed(self, forecast: Forecast) -> Forecast:
        """The forecast the station plans on: as announced, except in regions the wind model cannot
        reach from the last trusted forecast; there the stronger of what it believed and what is
        announced (a forecast of calm must not lure a UAV into strong wind; one of storm only costs a detour)."""
        regions = self.gate.implausible(forecast)
        if not len(regions):
            return forecast
        speeds = np.asarray(forecast.speeds, dtype=float).copy()
        speeds[regions] = np.maximum(speeds[regions], self.field[regions])
        shown = ", ".join(f"{r}: {self.field[r]:.0f} -> {forecast.speeds[r]:.0f} m/s" for r in regions[:5])
        detail = (f"forecast {forecast.seq} flagged: {len(regions)} region(s) changed beyond what the wind model allows "
                  f"({shown}{', ...' if len(regions) > 5 else ''}); planning on the stronger of the two there")
        self.flagged.append({"seq": forecast.seq, "regions": regions.tolist(), "detail": detail})
        self.monitor.note(detail)
        return dataclasses.replace(forecast, speeds=speeds)

    def affected_by(self, speeds: np.ndarray) -> dict[int, np.ndarray]:
        """The UAVs in the air whose remaining path leaves the C_free of `speeds` (and those holding), with their positions."""
        space_for = self.scenario.world.free_spaces(speeds)
        affected: dict[int, np.ndarray] = {}
        for uav_id, record in self.monitor.uavs.items():
            position = self.monitor.position(uav_id)
            if record.outcome != "unfinished" or record.started is None or position is None:
                continue
            holding = record.holding_since is not None
            if holding or not space_for(record.radius).path_is_free(self.remaining(uav_id, position)):
                affected[uav_id] = position
        return affected

    def answer(self, forecast: Forecast, arrived: float, affected: dict[int, np.ndarray] | None = None) -> None:
        """Conformance of every UAV in the air to `forecast`, then replans, holds and resumes."""
        zeta = self.scenario.wind.zeta
        changed, strong, calm = changed_regions(self.field, forecast.speeds, zeta)
        self.field = np.asarray(forecast.speeds, dtype=float)
        self.monitor.add_wind(forecast.t_effective, forecast.speeds)
        self.history.forecast(forecast.t_effective, forecast.seq, forecast.speeds)
        space_for = self.scenario.world.free_spaces(forecast.speeds)
        affected = self.affected_by(forecast.speeds) if affected is None else affected
        cause = (f"forecast {forecast.seq} (effective t = {forecast.t_effective:.1f} s): {len(changed)} regions changed, "
                 f"{strong or 'none'} turning strong, {calm or 'none'} calming")
        if not affected:
            self.monitor.note(f"{cause}; no UAV affected")
            return
        self.monitor.note(f"{cause}; UAV(s) {sorted(affected)} affected")
        if not self.enabled:
            for uav_id in affected:
                self._record(ReplanRecord(uav_id, forecast.seq, self.monitor.flight_time(), cause, "not replanned (--no-replan)", None))
            return
        began = time.perf_counter()
        transfers = self.client.transfers()
        before: dict[int, tuple[np.ndarray, bool]] = {}  # UAV id -> (its way so far, holding), as its upload began

        def upload(uav_id: int, plan: UavPlan | NoPathError) -> None:  # a planning thread: the UAV's upload begins at once
            if isinstance(plan, UavPlan):
                before[uav_id] = (self._passed(uav_id), self.monitor.uavs[uav_id].holding_since is not None)
                self.monitor.expect_mission(uav_id, plan.waypoints)
                transfers.start(uav_id, self._job(uav_id, plan.waypoints, before[uav_id][1]))

        plans = self.service.replan(self.scenario, forecast.speeds, {k: tuple(v) for k, v in affected.items()}, self.retrieve, upload)
        self.last_planning_s = time.perf_counter() - began
        results = transfers.wait()
        retried = {uav_id: self._job(uav_id, plans[uav_id].waypoints, before[uav_id][1]) for uav_id, r in results.items() if r.error}
        if retried:  # refused or unanswered: once more, then reported
            results.update(self.client.transfer_missions(retried))
        self.last_accepted_at = max((r.ended for r in results.values()), default=time.perf_counter())
        accepted = {}
        for uav_id, result in results.items():
            if result.error is None:
                self._accepted(uav_id, plans[uav_id], forecast, cause, result.ended - arrived, *before[uav_id])
                accepted[uav_id] = plans[uav_id]
        refused = {uav_id: r.error for uav_id, r in results.items() if r.error is not None}
        unplanned = {uav_id: plan for uav_id, plan in plans.items() if isinstance(plan, NoPathError)}
        if refused or unplanned:  # holds: one command each, side by side
            with ThreadPoolExecutor(max_workers=min(len(refused) + len(unplanned), 32)) as pool:
                jobs = [pool.submit(self._refused, uav_id, error, forecast, cause, arrived, space_for) for uav_id, error in refused.items()]
                jobs += [pool.submit(self._hold, uav_id, forecast, cause, arrived, space_for, f"no path: {plan.reason}")
                         for uav_id, plan in unplanned.items()]
                for job in jobs:
                    job.result()
            self.last_accepted_at = time.perf_counter()  # every affected UAV's new mission accepted, or its hold commanded
        if self.retrieve:
            self._store(forecast, accepted)

    def _current_item(self, uav_id: int) -> int:
        """The item of its mission the UAV flies to (MISSION_CURRENT), within the mission."""
        state = self.client.vehicles.get(uav_id)
        return min(max(state.mission_seq if state else 0, 0), len(self.monitor.uavs[uav_id].planned) - 1)

    def remaining(self, uav_id: int, position: np.ndarray) -> np.ndarray:
        """Where the UAV will still fly: from its position through its mission's items from the current one."""
        return np.vstack([position, self.monitor.uavs[uav_id].planned[self._current_item(uav_id):]])

    # -- one UAV ------------------------------------------------------------------------
    def _job(self, uav_id: int, waypoints: np.ndarray, resume: bool) -> MissionJob:
        """Upload, read back, fly on from item 1 (item 0 is where the UAV was), and AUTO.MISSION again after a hold."""
        return MissionJob(mission_items(self.client.encoder, uav_id, waypoints, self.scenario), current=1, resume=resume)

    def _accepted(self, uav_id: int, plan: UavPlan, forecast: Forecast, cause: str, latency: float, passed: np.ndarray,
                  holding: bool) -> None:
        self._before[uav_id] = passed
        self.monitor.replace_plan(uav_id, plan.waypoints)
        self.monitor.expect_mission(uav_id, None)
        if holding:
            self.monitor.set_holding(uav_id, False)
        source = "database + tuning" if plan.method == "tuned" else "A*"
        detail = plan.fresh_reason or (f"tuned from plan {plan.retrieved_plan}, {plan.repaired} repaired" if plan.method == "tuned" else "")
        self._record(ReplanRecord(uav_id, forecast.seq, self.monitor.flight_time(), cause, "resume" if holding else source, latency,
                                  round(plan.length, 1), detail))

    def _refused(self, uav_id: int, error: str, forecast: Forecast, cause: str, arrived: float, space_for) -> None:
        """A replan the vehicle refused or did not answer, twice: reported; the UAV keeps its mission, held if that is unsafe."""
        self.monitor.expect_mission(uav_id, None)
        self.monitor.note(f"UAV {uav_id}: replan for forecast {forecast.seq} not accepted ({error}); it keeps its mission")
        self._record(ReplanRecord(uav_id, forecast.seq, self.monitor.flight_time(), cause, "failed", time.perf_counter() - arrived,
                                  detail=error))
        position = self.monitor.position(uav_id)
        if position is not None and not space_for(self.monitor.uavs[uav_id].radius).path_is_free(self.remaining(uav_id, position)):
            self._hold(uav_id, forecast, cause, arrived, space_for, "its old mission is unsafe")

    def _passed(self, uav_id: int) -> np.ndarray:
        """The way a UAV has come: before its current mission, then that mission's items it has passed."""
        return np.vstack([self._before[uav_id], self.monitor.uavs[uav_id].planned[:self._current_item(uav_id)]])

    def as_flown(self, uav_id: int) -> np.ndarray:
        """The UAV's plan as flown: its way so far, then its current mission."""
        return np.vstack([self._before[uav_id], self.monitor.uavs[uav_id].planned])

    def _hold(self, uav_id: int, forecast: Forecast, cause: str, arrived: float, space_for, why: str) -> None:
        """AUTO.LOITER where the UAV is, or at the nearest point of C_free when where it is will be unsafe."""
        record = self.monitor.uavs[uav_id]
        position = self.monitor.position(uav_id)
        space = space_for(record.radius)
        if record.holding_since is not None and position is not None and space.point_is_free(*position):
            self._record(ReplanRecord(uav_id, forecast.seq, self.monitor.flight_time(), cause, "hold", time.perf_counter() - arrived,
                                      detail=f"still holding: {why}"))
            return  # already held at a point that stays free: nothing to command
        try:
            if position is not None and not space.point_is_free(*position):
                spot = space.nearest_free(*position)
                if spot is None:
                    raise LinkError("no free point to hold at")
                lat, lon, _ = frame_of(self.scenario).to_geodetic(*spot)
                self.client.reposition(uav_id, lat, lon)
                where = f"at ({spot[0]:.0f}, {spot[1]:.0f})"
            else:
                self.client.hold(uav_id)
                where = "where it is"
        except LinkError as exc:
            self.monitor.note(f"UAV {uav_id}: hold for forecast {forecast.seq} failed ({exc})")
            self._record(ReplanRecord(uav_id, forecast.seq, self.monitor.flight_time(), cause, "failed", None, detail=str(exc)))
            return
        if record.holding_since is None:
            self.monitor.note(f"UAV {uav_id} holds {where} (AUTO.LOITER): {why}")
        self.monitor.set_holding(uav_id, True)
        self._record(ReplanRecord(uav_id, forecast.seq, self.monitor.flight_time(), cause, "hold", time.perf_counter() - arrived, detail=why))

    def _record(self, record: ReplanRecord) -> None:
        with self._lock:
            self.records.append(record)
        latency = "-" if record.latency_s is None else f"{record.latency_s * 1e3:.0f} ms"
        self.say(f"  replan: UAV {record.uav} for forecast {record.forecast_seq}: {record.source}, {latency}"
                 + (f", {record.length_m} m" if record.length_m else "") + (f" ({record.detail})" if record.detail else ""))

    def _store(self, forecast: Forecast, accepted: dict[int, UavPlan]) -> None:
        """The plans as flown for this wind: each UAV's mission so far, then what it flies now (taken out
        again when the flight ends if the vehicles prove the forecast false: ``history``)."""
        if not accepted:
            return
        plans = []
        for uav in self.scenario.uavs:
            if uav.id not in self.monitor.uavs:
                continue
            path = self.as_flown(uav.id)
            method = accepted[uav.id].method if uav.id in accepted else "tuned"
            plans.append(UavPlan(uav.id, path, polyline_length(path), method))
        try:
            plan_id = self.service.insert(self.scenario, forecast.speeds, plans, 0.0)
        except Exception as exc:  # the store went away: the flight goes on, the plan is not kept
            self.monitor.note(f"the replans for forecast {forecast.seq} were not stored ({exc.__class__.__name__}: {exc})")
            return
        self.history.stored(plan_id, forecast.seq, f"the replans for forecast {forecast.seq}")

    def report(self) -> dict:
        return {"replans": [asdict(r) for r in self.records], "rejected_forecasts": list(self.rejected),
                "flagged_forecasts": list(self.flagged), "enabled": self.enabled}
