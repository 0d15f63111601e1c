"""What the live map shows (issue: live map), as plain data: the world once, then frames of a flight.

``world_view`` is what never changes: the bounds in local metres, the wind regions (Figure 3's
grid), the static obstacles as polygons, each UAV's start, goal and colour (``planner.colours``,
the summary PNG's). A ``FlightFrame`` is the flight at one instant: every UAV's position, heading
and status, its plan and the plans replanning superseded, its flown trail, the dynamic obstacles,
what the vehicles say they track (their ``State.tracked``), the wind snapshots known so far
(announced forecasts included) and the events. ``StationFeed`` makes frames from a ground
station in flight; ``gcs.replay`` makes them from a finished flight's files. No web framework here:
``gcs.livemap`` draws the frames.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from planner.colours import uav_colour
from planner.scenario import Scenario
from planner.world import Circle, Polygon, Raster, Rectangle, region_rectangles

STATUSES = ("on ground", "flying", "holding", "arrived", "crashed", "lost")  # ``UavRecord.activity``
CIRCLE_SIDES = 32  # a circular obstacle is drawn as a polygon of this many sides


@dataclass(frozen=True)
class WorldView:
    name: str
    bounds: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max (m)
    regions: dict[str, np.ndarray]  # x0, x1, y0, y1 of each region, in region order
    zeta: float
    wind_range: tuple[float, float]  # w_min, w_max of the colour scale
    obstacles: list[tuple[list[float], list[float]]]  # polygons (xs, ys)
    rasters: list[tuple[np.ndarray, tuple[float, float, float, float]]]  # (occupied, bounds)
    uav_ids: list[int]
    colours: dict[int, str]
    starts: dict[int, tuple[float, float]]
    goals: dict[int, tuple[float, float]]
    sensing_range: float


@dataclass(frozen=True)
class UavView:
    id: int
    x: float
    y: float
    heading: float  # rad, east = 0, counter-clockwise
    status: str  # one of STATUSES
    tracked: tuple[tuple[str, int], ...] = ()


@dataclass
class FlightFrame:
    t: float  # flight time (s)
    uavs: list[UavView] = field(default_factory=list)
    obstacles: list[tuple[int, float, float, float]] = field(default_factory=list)  # id, x, y, radius
    plans: dict[int, np.ndarray] = field(default_factory=dict)
    superseded: dict[int, list[np.ndarray]] = field(default_factory=dict)
    trails: dict[int, Sequence] = field(default_factory=dict)  # rows (t, x, y), oldest first; only ever grows in one flight
    winds: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (flight time it takes effect, speeds)
    events: list[dict] = field(default_factory=list)  # {"flight_time_s", "text"}
    plan_version: int = 0  # changes whenever a plan does


def replan_events(replans: list[dict]) -> list[dict]:
    """The replanning report's answers (``ReplanRecord`` as dicts) as events of the map's list."""
    events = []
    for r in replans:
        latency = f", {r['latency_s'] * 1e3:.0f} ms" if isinstance(r.get("latency_s"), (int, float)) else ""
        length = f", {r['length_m']:g} m" if r.get("length_m") else ""
        detail = f" ({r['detail']})" if r.get("detail") else ""
        events.append({"flight_time_s": r.get("flight_time_s"),
                       "text": f"UAV {r.get('uav')} for forecast {r.get('forecast_seq')}: {r.get('source')}{latency}{length}{detail}"})
    return events


def merged(*event_lists: list[dict]) -> list[dict]:
    """Events of several lists in flight-time order (those without a time first)."""
    return sorted((e for events in event_lists for e in events),
                  key=lambda e: e["flight_time_s"] if isinstance(e.get("flight_time_s"), (int, float)) else -math.inf)


class FrameSource(Protocol):
    world: WorldView

    def frame(self) -> FlightFrame: ...


def _polygon(shape) -> tuple[list[float], list[float]] | None:
    if isinstance(shape, Rectangle):
        return [shape.x_min, shape.x_max, shape.x_max, shape.x_min], [shape.y_min, shape.y_min, shape.y_max, shape.y_max]
    if isinstance(shape, Circle):
        angles = np.linspace(0.0, 2 * math.pi, CIRCLE_SIDES, endpoint=False)
        return (shape.x + shape.radius * np.cos(angles)).tolist(), (shape.y + shape.radius * np.sin(angles)).tolist()
    if isinstance(shape, Polygon):
        vertices = np.asarray(shape.vertices, dtype=float)
        return vertices[:, 0].tolist(), vertices[:, 1].tolist()
    return None


def world_view(scenario: Scenario) -> WorldView:
    rects = region_rectangles(scenario.regions)
    regions = {name: np.array([getattr(r, attr) for r in rects]) for name, attr in
               (("x0", "x_min"), ("x1", "x_max"), ("y0", "y_min"), ("y1", "y_max"))}
    polygons = [p for p in (_polygon(s) for s in scenario.obstacles) if p is not None]
    rasters = [(np.asarray(s.occupied, dtype=bool), tuple(s.bounds)) for s in scenario.obstacles if isinstance(s, Raster)]
    ids = [u.id for u in scenario.uavs]
    return WorldView(
        scenario.name, tuple(scenario.bounds), regions, scenario.wind.zeta, (scenario.wind.w_min, scenario.wind.w_max),
        polygons, rasters, ids, {u.id: uav_colour(i) for i, u in enumerate(scenario.uavs)},
        {u.id: tuple(map(float, u.start)) for u in scenario.uavs}, {u.id: tuple(map(float, u.goal)) for u in scenario.uavs},
        scenario.vehicles.sensing_range,
    )


def heading_of(velocity: Sequence[float], previous: float = 0.0) -> float:
    """The direction of a velocity (ENU, rad); `previous` when it stands still."""
    vx, vy = float(velocity[0]), float(velocity[1])
    return math.atan2(vy, vx) if math.hypot(vx, vy) > 0.05 else previous


class StationFeed:
    """Frames of a ground station's flight as it goes (read from the map's thread)."""

    def __init__(self, station) -> None:
        self.station = station
        self.world = world_view(station.scenario)
        self._headings: dict[int, float] = {}

    def frame(self) -> FlightFrame:
        monitor = self.station.monitor
        if monitor is None:  # before the flight: the world and the wind planned on
            wind = getattr(self.station, "planned_wind", None)
            speeds = np.asarray(wind if wind is not None else self.station.scenario.current_wind(), dtype=float)
            return FlightFrame(0.0, winds=[(0.0, speeds)])
        with monitor._lock:
            latest = dict(monitor._latest)
            records = list(monitor.uavs.items())
            winds = monitor.flight_winds()
            events = list(monitor.events)
            t = monitor.flight_time()
        replanner = getattr(self.station, "replanner", None)
        if replanner is not None:
            events = merged(events, replan_events([dataclasses.asdict(r) for r in list(replanner.records)]))
        frame = FlightFrame(t, winds=winds, events=events)
        for uav_id, record in records:
            frame.plans[uav_id] = record.planned
            frame.superseded[uav_id] = list(record.superseded)
            frame.trails[uav_id] = record.trajectory
            frame.plan_version += len(record.superseded)
            s = latest.get(("vehicle", uav_id))
            if s is None:
                continue
            heading = self._headings[uav_id] = heading_of(s.velocity, self._headings.get(uav_id, 0.0))
            frame.uavs.append(UavView(uav_id, float(s.position[0]), float(s.position[1]), heading, record.activity,
                                      tuple(s.tracked)))
        frame.obstacles = [(ident, float(s.position[0]), float(s.position[1]), float(s.radius))
                           for (kind, ident), s in sorted(latest.items()) if kind == "obstacle"]
        return frame
