"""Replays of finished flights on the live map (issue: live map; ``gcs replay OUT_DIR``).

A flight's output directory holds all a replay needs: ``scenario.toml`` (the world), the station's
telemetry logs ``uav<N>.tlog`` (MAVProxy's format: each UAV's GLOBAL_POSITION_INT, whose
``time_boot_ms`` is the vehicles' clock) and ``report.json``, whose ``timeline`` gives the
vehicles' clock at flight time 0, the wind snapshots, each UAV's activities and plans as they
changed and the dynamic obstacles' tracks, and whose ``events`` the events. ``ReplaySource`` plays
them back as ``gcs.mapview`` frames at a chosen speed.

A directory may come from anywhere, so what is read is bounded and checked before it is used: the
report's and the logs' sizes, the report's shape (``_ReportShape``: every field the replay reads,
with its type), and the scenario's raster files, which must lie inside the directory. Anything else
is one line (``ReplayError``) and exit 2.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from gcs.mapview import FlightFrame, UavView, merged, replan_events, world_view
from gcs.mission import frame_of
from planner.exits import CliError
from planner.scenario import Scenario, ScenarioError, load_scenario


MAX_REPORT_BYTES = 256 * 1024 * 1024
MAX_TLOG_BYTES = 128 * 1024 * 1024  # a UAV's log of hours of flight; a larger file is no log of this station's


class ReplayError(CliError):
    """The directory does not hold a finished flight."""


class _Wind(msgspec.Struct):
    t: float
    speeds: list[float]


class _Plan(msgspec.Struct):
    t: float
    waypoints: list[tuple[float, float]]


class _UavTimeline(msgspec.Struct):
    activity: list[tuple[float, str]] = []
    plans: list[_Plan] = []


class _Timeline(msgspec.Struct):
    flight_start_vehicle_s: float | None = None
    flight_end_s: float | None = None
    winds: list[_Wind] = []
    uavs: dict[str, _UavTimeline] = {}
    obstacles: dict[str, list[tuple[float, float, float]]] = {}


class _Event(msgspec.Struct):
    text: str
    flight_time_s: float | None = None


class _Replan(msgspec.Struct):
    uav: int | None = None
    forecast_seq: int | None = None
    source: str = ""
    flight_time_s: float | None = None
    latency_s: float | None = None
    length_m: float | None = None
    detail: str = ""


class _Replanning(msgspec.Struct):
    replans: list[_Replan] = []


class _ReportShape(msgspec.Struct):
    """What the replay reads of a report, and of what type (other fields are not looked at)."""

    timeline: _Timeline
    events: list[_Event] = []
    replanning: _Replanning | None = None


def _checked_report(path: Path) -> dict:
    """The report at `path` as a dict, once its size and shape are those of a flight report."""
    try:
        size = path.stat().st_size
        if size > MAX_REPORT_BYTES:
            raise ReplayError(f"{path}: {size} bytes, over the {MAX_REPORT_BYTES} a report may have")
        raw = path.read_bytes()
        msgspec.json.decode(raw, type=_ReportShape)
        report = json.loads(raw)
    except msgspec.ValidationError as exc:
        raise ReplayError(f"{path}: not a flight report ({exc})"[:400]) from None
    except (msgspec.DecodeError, ValueError, RecursionError) as exc:
        raise ReplayError(f"{path}: not a readable report ({exc.__class__.__name__}: {str(exc)[:200]})") from None
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    timeline = report["timeline"]
    for key in ("uavs", "obstacles"):
        if not all(k.isdigit() and len(k) < 10 for k in timeline.get(key, {})):
            raise ReplayError(f"{path}: timeline.{key} must be keyed by ids")
    return report


@dataclass
class Flight:
    scenario: Scenario
    report: dict
    tracks: dict[int, np.ndarray]  # per UAV, rows (flight time, x, y, heading) from its tlog
    duration: float  # flight seconds

    @property
    def timeline(self) -> dict:
        return self.report["timeline"]


def read_tlog(path: Path, scenario: Scenario, start_vehicle_s: float) -> np.ndarray:
    """A UAV's positions from its tlog: rows (flight time, x, y, heading in ENU rad)."""
    from pymavlink import mavutil

    frame = frame_of(scenario)
    rows = []
    log = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    try:
        while (msg := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
            heading = math.radians(90.0 - msg.hdg / 100.0) if msg.hdg != 65535 else 0.0
            rows.append((msg.time_boot_ms / 1000.0 - start_vehicle_s, msg.lat / 1e7, msg.lon / 1e7, heading))
    finally:
        log.close()
    track = np.array(rows, dtype=float).reshape(-1, 4)
    if len(track):
        track[:, 1], track[:, 2] = frame.to_local_many(track[:, 1], track[:, 2])
    return track[np.argsort(track[:, 0], kind="stable")]


def load_flight(out_dir: Path) -> Flight:
    """The finished flight in `out_dir`; ``ReplayError`` naming what is missing or unreadable."""
    if not out_dir.is_dir():
        raise ReplayError(f"{out_dir}: no such directory (give a flight's --out directory)")
    report_path, scenario_path = out_dir / "report.json", out_dir / "scenario.toml"
    for needed in (report_path, scenario_path):
        if not needed.is_file():
            raise ReplayError(f"{out_dir}: no {needed.name}; is it the output directory of a finished `gcs fly` or `gcs demo`?")
    report = _checked_report(report_path)
    try:
        scenario = load_scenario(scenario_path, raster_root=out_dir)
    except ScenarioError as exc:
        raise ReplayError(str(exc)) from None
    regions = scenario.wind.rows * scenario.wind.cols
    if any(len(w["speeds"]) != regions for w in report["timeline"].get("winds", [])):
        raise ReplayError(f"{report_path}: a wind snapshot of timeline.winds is not one speed per region of the scenario ({regions})")
    start = float(report["timeline"].get("flight_start_vehicle_s") or 0.0)
    tracks = {}
    for uav in scenario.uavs:
        tlog = out_dir / f"uav{uav.id}.tlog"
        if tlog.is_file():
            if tlog.stat().st_size > MAX_TLOG_BYTES:
                raise ReplayError(f"{tlog}: {tlog.stat().st_size} bytes, over the {MAX_TLOG_BYTES} a UAV's log may have")
            tracks[uav.id] = read_tlog(tlog, scenario, start)
    if not tracks:
        raise ReplayError(f"{out_dir}: no telemetry log (uav<N>.tlog) of any UAV of {scenario.name}")
    end = report["timeline"].get("flight_end_s")
    if not isinstance(end, (int, float)):  # the telemetry goes on after the flight while the station writes its outputs
        end = max([float(t[-1, 0]) for t in tracks.values() if len(t)] + [0.0])
    return Flight(scenario, report, tracks, float(end))


def _last_at(entries: list, t: float, key=lambda e: e[0]):
    """The last of time-ordered `entries` at or before t (None if none)."""
    chosen = None
    for entry in entries:
        if key(entry) > t + 1e-9:
            break
        chosen = entry
    return chosen


class ReplaySource:
    """``gcs.mapview`` frames of a finished flight, `speed` flight seconds per wall second.

    The clock starts at the first frame asked for, that is when the first page opens the map, so a
    replay is seen from its start however long the browser takes to come up.
    """

    def __init__(self, flight: Flight, speed: float = 10.0, loop: bool = False) -> None:
        self.flight, self.speed, self.loop = flight, speed, loop
        self.world = world_view(flight.scenario)
        self.began: float | None = None  # wall time of the first frame
        timeline = flight.timeline
        self.winds = [(float(w["t"]), np.asarray(w["speeds"], dtype=float)) for w in timeline.get("winds", [])]
        self.uavs = timeline.get("uavs", {})
        self.obstacles = {int(k): np.asarray(v, dtype=float).reshape(-1, 3) for k, v in timeline.get("obstacles", {}).items()}
        replans = replan_events((flight.report.get("replanning") or {}).get("replans", []))
        self.events = [e for e in merged(flight.report.get("events", []), replans) if isinstance(e.get("flight_time_s"), (int, float))]

    def started(self) -> bool:
        return self.began is not None

    def _played(self) -> float:
        """Flight seconds played so far (0 until the first frame)."""
        return 0.0 if self.began is None else (time.time() - self.began) * self.speed

    def now(self) -> float:
        t, duration = self._played(), max(self.flight.duration, 1e-6)
        return t % duration if self.loop else min(t, duration)

    def finished(self) -> bool:
        return not self.loop and self.started() and self._played() >= self.flight.duration

    def frame(self) -> FlightFrame:
        if self.began is None:
            self.began = time.time()
        return self.frame_at(self.now())

    def frame_at(self, t: float) -> FlightFrame:
        frame = FlightFrame(t, winds=[w for w in self.winds if w[0] <= t + 1e-9] or self.winds[:1],
                            events=[e for e in self.events if e["flight_time_s"] <= t])
        for uav_id, track in self.flight.tracks.items():
            k = int(np.searchsorted(track[:, 0], t, side="right"))
            entry = self.uavs.get(str(uav_id), {})
            plans = [p for p in entry.get("plans", []) if p["t"] <= t + 1e-9]
            if plans:
                frame.plans[uav_id] = np.asarray(plans[-1]["waypoints"], dtype=float)
                frame.superseded[uav_id] = [np.asarray(p["waypoints"], dtype=float) for p in plans[:-1]]
                frame.plan_version += len(plans) - 1
            frame.trails[uav_id] = track[:k, :3]
            if k == 0:
                continue
            _, x, y, heading = track[k - 1]
            activity = _last_at(entry.get("activity", []), t)
            frame.uavs.append(UavView(uav_id, float(x), float(y), float(heading), activity[1] if activity else "flying"))
        for ident, points in sorted(self.obstacles.items()):
            k = int(np.searchsorted(points[:, 0], t, side="right"))
            if k:
                radius = next((o.radius for o in self.flight.scenario.dynamic_obstacles if o.id == ident), 1.0)
                frame.obstacles.append((ident, float(points[k - 1, 1]), float(points[k - 1, 2]), float(radius)))
        return frame
