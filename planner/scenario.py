"""Scenario files (TOML): one file describes a whole experiment (see DESIGN.md).

``load_scenario(path)`` parses and validates every field. Any problem raises ``ScenarioError``
whose message names the file, the field and what is wrong; the command-line tools print it and
exit with status 2. No file is expensive: its size, nesting, grid, region, vertex and UAV counts,
ids, radii and speeds are bounded (the limits below) before anything is built from them.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.wind import RegionGrid, WindParams, current_wind
from planner.world import Circle, Obstacle, Polygon, Raster, Rectangle, World, load_raster

MAX_FILE_BYTES = 16 * 1024 * 1024
MAX_COORDINATE_M = 1e6  # every coordinate and the world's bounds within 1000 km of the origin
MAX_GRID_CELLS = 1e8  # the beta-grid over the world (C_free, Algorithm 1)
MAX_REGIONS = 100_000  # wind regions, rows x cols (a forecast carries as many speeds)
MAX_STATUSES = 1000  # (w_max - w_min) / resolution
MAX_WIND_MPS = 200.0
MIN_UPDATE_PERIOD_S = 0.1
MAX_POINTS = 10_000  # vertices of a polygon, waypoints of a dynamic obstacle
MAX_UAVS = 100_000
MAX_UAV_ID = 1_000_000  # 4000 MAVLink networks of 250
MAX_RADIUS_M = 1000.0  # what a bus state may carry (utm_protocol.messages)
MAX_SPEED_MPS = 100.0  # likewise


class ScenarioError(Exception):
    """A scenario file that cannot be used: names the file, the field and the problem."""

    def __init__(self, file: str | Path, field_name: str, problem: str) -> None:
        where = f"field '{field_name}': " if field_name else ""
        super().__init__(f"{file}: {where}{problem}")
        self.file, self.field, self.problem = str(file), field_name, problem


@dataclass(frozen=True)
class Origin:
    """WGS84 position of local (0, 0); altitude is the home altitude above the ellipsoid."""

    lat: float = 47.397742
    lon: float = 8.545594
    alt: float = 488.0


@dataclass(frozen=True)
class Uav:
    id: int
    start: tuple[float, float]
    goal: tuple[float, float]
    radius: float = 0.6
    max_speed: float = 5.0


@dataclass(frozen=True)
class DynamicObstacle:
    """A scripted mover: waypoints at a speed, or the reverse of UAV k's planned path."""

    id: int
    radius: float
    speed: float
    waypoints: tuple[tuple[float, float], ...] = ()
    reverse_of_uav: int | None = None
    loop: bool = False


@dataclass(frozen=True)
class Planning:
    beta: float = 1.0
    epsilon: float = 1.0
    heuristic: str = "octile"
    shortcut: bool = True
    search: str = "jps"


@dataclass(frozen=True)
class Vehicles:
    control_rate_hz: float = 20.0
    sensing_range: float = 8.0
    altitude: float = 20.0
    acceptance_radius: float = 1.0


@dataclass
class Scenario:
    name: str
    path: Path
    bounds: tuple[float, float, float, float]
    origin: Origin
    wind: WindParams
    planning: Planning
    vehicles: Vehicles
    uavs: tuple[Uav, ...]
    obstacles: tuple[Obstacle, ...] = ()
    dynamic_obstacles: tuple[DynamicObstacle, ...] = ()
    description: str = ""
    _world: World | None = field(default=None, repr=False)

    @property
    def regions(self) -> RegionGrid:
        return RegionGrid(self.wind.rows, self.wind.cols, *self.bounds)

    @property
    def world(self) -> World:
        if self._world is None:
            self._world = World(self.bounds, self.planning.beta, self.obstacles, self.regions, self.wind.zeta)
        return self._world

    def current_wind(self, seed: int | None = None) -> np.ndarray:
        return current_wind(self.wind, self.regions, seed)

    def uav(self, uav_id: int) -> Uav:
        return next(u for u in self.uavs if u.id == uav_id)


class _Table:
    """Reads one TOML table field by field, remembering which keys were used."""

    def __init__(self, file: Path, data: Any, where: str) -> None:
        self.file, self.where = file, where
        if not isinstance(data, dict):
            raise ScenarioError(file, where, f"must be a table, got {type(data).__name__}")
        self.data = data
        self.used: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, key: str, problem: str) -> ScenarioError:
        return ScenarioError(self.file, self.name(key), problem)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ..., required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.data:
            if required or default is ...:
                raise self.error(key, "is missing")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = ..., *, positive: bool = False, non_negative: bool = False,
               maximum: float = math.inf) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value!r}")
        if positive and value <= 0:
            raise self.error(key, f"must be > 0, got {value!r}")
        if non_negative and value < 0:
            raise self.error(key, f"must be >= 0, got {value!r}")
        if abs(value) > maximum:
            raise self.error(key, f"must be at most {maximum:g} in size, got {value:g}")
        return float(value)

    def integer(self, key: str, default: Any = ..., *, minimum: int | None = None, maximum: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value!r}")
        if maximum is not None and value > maximum:
            raise self.error(key, f"must be <= {maximum}, got {value!r}")
        return value

    def boolean(self, key: str, default: Any = ...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None, longest: int = 200) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {value!r}"[:300])
        if len(value) > longest:
            raise self.error(key, f"must be at most {longest} characters, got {len(value)}")
        if choices and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def point(self, key: str, default: Any = ...) -> tuple[float, float]:
        value = self.raw(key, default)
        return _as_point(self.error, key, value)

    def points(self, key: str, default: Any = ..., minimum: int = 1) -> tuple[tuple[float, float], ...]:
        value = self.raw(key, default)
        if not isinstance(value, list) or not minimum <= len(value) <= MAX_POINTS:
            raise self.error(key, f"must be a list of {minimum} to {MAX_POINTS} [x, y] points, got {str(value)[:100]}")
        return tuple(_as_point(lambda k, p: self.error(f"{key}[{i}]", p), key, v) for i, v in enumerate(value))

    def table(self, key: str) -> "_Table":
        return _Table(self.file, self.raw(key, {}), self.name(key))

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(unknown[0], "is not a known field" + (f" (known: {', '.join(sorted(self.used))})" if self.used else ""))


def _as_point(error, key: str, value: Any) -> tuple[float, float]:
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    )
    if not ok or max(abs(value[0]), abs(value[1])) > MAX_COORDINATE_M:
        raise error(key, f"must be a point [x, y] of two finite numbers within {MAX_COORDINATE_M:g} m, got {str(value)[:100]}")
    return float(value[0]), float(value[1])


def _list_of_tables(file: Path, data: dict, key: str) -> list[_Table]:
    value = data.get(key, [])
    if not isinstance(value, list):
        raise ScenarioError(file, key, "must be an array of tables ([[" + key + "]])")
    return [_Table(file, item, f"{key}[{i}]") for i, item in enumerate(value)]


def _parse_bounds(world: _Table) -> tuple[float, float, float, float]:
    bounds = world.raw("bounds", required=True)
    if (
        not isinstance(bounds, list)
        or len(bounds) != 4
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bounds)
    ):
        raise world.error("bounds", f"must be [x_min, x_max, y_min, y_max], got {bounds!r}")
    x_min, x_max, y_min, y_max = map(float, bounds)
    if not (x_max > x_min and y_max > y_min):
        raise world.error("bounds", f"needs x_max > x_min and y_max > y_min, got {bounds!r}")
    if max(map(abs, (x_min, x_max, y_min, y_max))) > MAX_COORDINATE_M:
        raise world.error("bounds", f"must lie within {MAX_COORDINATE_M:g} m of the origin, got {bounds!r}")
    return x_min, x_max, y_min, y_max


def _parse_origin(world: _Table) -> Origin:
    origin = world.table("origin")
    lat = origin.number("lat", Origin.lat)
    lon = origin.number("lon", Origin.lon)
    alt = origin.number("alt", Origin.alt)
    if not -90 <= lat <= 90:
        raise origin.error("lat", f"must be in [-90, 90], got {lat!r}")
    if not -180 <= lon <= 180:
        raise origin.error("lon", f"must be in [-180, 180], got {lon!r}")
    origin.finish()
    return Origin(lat, lon, alt)


def _parse_wind(top: _Table) -> WindParams:
    t = top.table("wind")
    d = WindParams()
    rows = t.integer("rows", d.rows, minimum=1)
    cols = t.integer("cols", d.cols, minimum=1)
    if rows * cols > MAX_REGIONS:
        raise t.error("rows", f"rows x cols = {rows * cols} regions, over {MAX_REGIONS}")
    w_min = t.number("w_min", d.w_min, non_negative=True)
    w_max = t.number("w_max", d.w_max, maximum=MAX_WIND_MPS)
    resolution = t.number("resolution", d.resolution, positive=True)
    if w_max <= w_min:
        raise t.error("w_max", f"must be > w_min ({w_min:g}), got {w_max:g}: the wind model needs K >= 1 statuses")
    if (w_max - w_min) / resolution > MAX_STATUSES:
        raise t.error("resolution", f"makes {(w_max - w_min) / resolution:.0f} wind statuses, over {MAX_STATUSES}")
    zeta = t.number("zeta", d.zeta, positive=True)
    if not w_min <= zeta < w_max:
        raise t.error("zeta", f"must lie in the wind range [{w_min:g}, {w_max:g}), got {zeta:g}")
    initial = t.string("initial", "given" if t.has("speeds") else d.initial, ("eq7", "uniform", "given"))
    speeds = None
    if initial == "given":
        raw = t.raw("speeds", required=True)
        ok = isinstance(raw, list) and len(raw) == rows and all(isinstance(r, list) and len(r) == cols for r in raw)
        ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) for r in raw for v in r)
        if not ok:
            raise t.error("speeds", f"must be {rows} rows of {cols} numbers (row 0 at y_min)")
        if any(not w_min <= v < w_max for r in raw for v in r):  # NaN too
            raise t.error("speeds", f"every speed must lie in [{w_min:g}, {w_max:g})")
        speeds = tuple(tuple(float(v) for v in r) for r in raw)
    probabilities = {}
    for key in ("self_weight", "stay_probability", "follow_probability", "pull"):
        value = t.number(key, getattr(d, key))
        if not 0.0 <= value <= 1.0:
            raise t.error(key, f"must be a probability in [0, 1], got {value:g}")
        probabilities[key] = value
    seed = t.integer("seed", d.seed, minimum=0, maximum=2**32 - 1)
    period = t.number("update_period_s", d.update_period_s, non_negative=True, maximum=1e6)
    if 0 < period < MIN_UPDATE_PERIOD_S:
        raise t.error("update_period_s", f"must be 0 (a still wind) or at least {MIN_UPDATE_PERIOD_S:g} s, got {period:g}")
    lead = t.number("forecast_lead_s", period, non_negative=True) if t.has("forecast_lead_s") else None
    if lead is not None and lead > period:
        raise t.error("forecast_lead_s", f"must be at most update_period_s ({period:g} s): one snapshot is announced at a time, got {lead:g}")
    error = t.number("forecast_error", d.forecast_error, non_negative=True)
    t.finish()
    return WindParams(rows, cols, w_min, w_max, resolution, zeta, seed, initial, speeds, **probabilities,
                      update_period_s=period, forecast_lead_s=lead, forecast_error=error)


def _parse_planning(top: _Table) -> Planning:
    t = top.table("planning")
    d = Planning()
    beta = t.number("beta", d.beta, positive=True)
    epsilon = t.number("epsilon", d.epsilon, maximum=1e3)
    if epsilon < 1.0:
        raise t.error("epsilon", f"must be >= 1 (1 is optimal), got {epsilon:g}")
    planning = Planning(
        beta,
        epsilon,
        t.string("heuristic", d.heuristic, ("octile", "euclidean")),
        t.boolean("shortcut", d.shortcut),
        t.string("search", d.search, ("jps", "astar")),
    )
    t.finish()
    return planning


def _parse_vehicles(top: _Table) -> Vehicles:
    t = top.table("vehicles")
    d = Vehicles()
    vehicles = Vehicles(
        t.number("control_rate_hz", d.control_rate_hz, positive=True, maximum=1000.0),
        t.number("sensing_range", d.sensing_range, positive=True, maximum=10_000.0),
        t.number("altitude", d.altitude, positive=True, maximum=10_000.0),
        t.number("acceptance_radius", d.acceptance_radius, positive=True, maximum=200.0),  # NAV_ACC_RAD's bound
    )
    t.finish()
    return vehicles


def _parse_uavs(file: Path, data: dict) -> tuple[Uav, ...]:
    tables = _list_of_tables(file, data, "uav")
    if not tables:
        raise ScenarioError(file, "uav", "is missing: a scenario needs at least one [[uav]]")
    if len(tables) > MAX_UAVS:
        raise ScenarioError(file, "uav", f"has {len(tables)} UAVs, over {MAX_UAVS}")
    uavs = []
    for t in tables:
        uav = Uav(
            t.integer("id", minimum=1, maximum=MAX_UAV_ID),
            t.point("start"),
            t.point("goal"),
            t.number("radius", Uav.radius, positive=True, maximum=MAX_RADIUS_M),
            t.number("max_speed", Uav.max_speed, positive=True, maximum=MAX_SPEED_MPS),
        )
        t.finish()
        if any(u.id == uav.id for u in uavs):
            raise t.error("id", f"UAV id {uav.id} is used twice")
        uavs.append(uav)
    return tuple(uavs)


def _parse_obstacle(file: Path, t: _Table, raster_root: Path | None = None) -> Obstacle:
    kind = t.string("kind", choices=("rectangle", "circle", "polygon", "raster"))
    if kind == "rectangle":
        lo, hi = t.point("min"), t.point("max")
        if not (hi[0] > lo[0] and hi[1] > lo[1]):
            raise t.error("max", f"must be above and right of min {list(lo)}, got {list(hi)}")
        shape: Obstacle = Rectangle(lo[0], lo[1], hi[0], hi[1])
    elif kind == "circle":
        centre = t.point("center")
        shape = Circle(centre[0], centre[1], t.number("radius", positive=True, maximum=MAX_COORDINATE_M))
    elif kind == "polygon":
        shape = Polygon(t.points("vertices", minimum=3))
    else:
        source = t.string("file")
        path = (file.parent / source).resolve()
        if path.suffix.lower() not in (".npy", ".png"):
            raise t.error("file", f"must be a .npy or .png occupancy raster, got {source!r}")
        if raster_root is not None and not path.is_relative_to(raster_root.resolve()):
            raise t.error("file", f"raster {source!r} lies outside {raster_root}")
        threshold = t.number("threshold", 0.5)
        try:
            occupied = load_raster(path, threshold)
        except (OSError, ValueError) as exc:
            raise t.error("file", f"cannot read raster {source!r}: {exc}") from None
        if occupied.ndim != 2 or occupied.size == 0:
            raise t.error("file", f"raster {source!r} must be a non-empty 2-D array, got shape {occupied.shape}")
        bounds = t.raw("bounds", required=True)
        if not isinstance(bounds, list) or len(bounds) != 4 or not all(isinstance(v, (int, float)) for v in bounds):
            raise t.error("bounds", "must be [x_min, x_max, y_min, y_max]")
        if not (bounds[1] > bounds[0] and bounds[3] > bounds[2]):
            raise t.error("bounds", f"needs x_max > x_min and y_max > y_min, got {bounds!r}")
        shape = Raster(occupied, tuple(float(v) for v in bounds), source)
    t.finish()
    return shape


def _parse_dynamic(file: Path, data: dict, uav_ids: set[int]) -> tuple[DynamicObstacle, ...]:
    movers = []
    for t in _list_of_tables(file, data, "dynamic_obstacle"):
        mover_id = t.integer("id", minimum=1, maximum=MAX_UAV_ID)
        radius = t.number("radius", positive=True, maximum=MAX_RADIUS_M)
        speed = t.number("speed", positive=True, maximum=MAX_SPEED_MPS)
        reverse = t.raw("reverse_of_uav", None)
        waypoints: tuple[tuple[float, float], ...] = ()
        if reverse is not None:
            if isinstance(reverse, bool) or not isinstance(reverse, int) or reverse not in uav_ids:
                raise t.error("reverse_of_uav", f"must be the id of a [[uav]] ({sorted(uav_ids)}), got {reverse!r}")
            if t.has("waypoints"):
                raise t.error("waypoints", "give either waypoints or reverse_of_uav, not both")
        else:
            waypoints = t.points("waypoints", minimum=2)
        mover = DynamicObstacle(mover_id, radius, speed, waypoints, reverse, t.boolean("loop", False))
        t.finish()
        if any(m.id == mover.id for m in movers):
            raise t.error("id", f"dynamic obstacle id {mover.id} is used twice")
        movers.append(mover)
    return tuple(movers)


def _check_inside(file: Path, bounds, name: str, point: tuple[float, float]) -> None:
    x_min, x_max, y_min, y_max = bounds
    if not (x_min <= point[0] <= x_max and y_min <= point[1] <= y_max):
        raise ScenarioError(file, name, f"{list(point)} lies outside the world bounds [{x_min:g}, {x_max:g}] x [{y_min:g}, {y_max:g}]")


def _check_placement(scenario: Scenario) -> None:
    """Starts and goals inside the world, outside obstacles and (for a given wind) strong wind."""
    world = scenario.world
    fixed_wind = scenario.current_wind() if scenario.wind.initial != "eq7" else None
    for i, uav in enumerate(scenario.uavs):
        for key in ("start", "goal"):
            name, point = f"uav[{i}].{key}", getattr(uav, key)
            _check_inside(scenario.path, scenario.bounds, name, point)
            if world.in_obstacle(*point):
                raise ScenarioError(scenario.path, name, f"{list(point)} lies inside a static obstacle")
            if fixed_wind is not None:
                region = int(scenario.regions.region_of(point[0], point[1]))
                if fixed_wind[region] > scenario.wind.zeta:
                    raise ScenarioError(
                        scenario.path, name, f"{list(point)} lies in a region whose wind {fixed_wind[region]:g} m/s exceeds zeta {scenario.wind.zeta:g} m/s"
                    )
    for i, mover in enumerate(scenario.dynamic_obstacles):
        for j, point in enumerate(mover.waypoints):
            _check_inside(scenario.path, scenario.bounds, f"dynamic_obstacle[{i}].waypoints[{j}]", point)


def parse_scenario(data: dict, path: Path, raster_root: Path | None = None) -> Scenario:
    top = _Table(path, data, "")
    name = top.string("name", path.stem)
    description = top.string("description", "", longest=10_000)
    world_table = top.table("world")
    bounds = _parse_bounds(world_table)
    origin = _parse_origin(world_table)
    world_table.finish()
    wind = _parse_wind(top)
    planning = _parse_planning(top)
    if planning.beta > min(bounds[1] - bounds[0], bounds[3] - bounds[2]):
        raise ScenarioError(path, "planning.beta", f"must be at most the world's width and height, got {planning.beta:g}")
    cells = (bounds[1] - bounds[0]) / planning.beta * ((bounds[3] - bounds[2]) / planning.beta)
    if cells > MAX_GRID_CELLS:
        raise ScenarioError(path, "planning.beta", f"makes a grid of {cells:.3g} cells over the world, over {MAX_GRID_CELLS:g}: "
                                                   "a larger beta, or a smaller world")
    vehicles = _parse_vehicles(top)
    for key in ("uav", "obstacle", "dynamic_obstacle"):
        top.raw(key, None)
    uavs = _parse_uavs(path, data)
    obstacles = tuple(_parse_obstacle(path, t, raster_root) for t in _list_of_tables(path, data, "obstacle"))
    movers = _parse_dynamic(path, data, {u.id for u in uavs})
    top.finish()
    scenario = Scenario(name, path, bounds, origin, wind, planning, vehicles, uavs, obstacles, movers, description)
    _check_placement(scenario)
    return scenario


def load_scenario(path: str | Path, raster_root: Path | None = None) -> Scenario:
    """The scenario in the file at `path`; with `raster_root`, its raster files must lie inside that directory."""
    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size > MAX_FILE_BYTES:
            raise ScenarioError(path, "", f"is {path.stat().st_size} bytes, over the {MAX_FILE_BYTES} a scenario file may have")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(path, "", "no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(path, "", f"cannot read the file: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "", f"is not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(path, "", "is nested too deeply to be a scenario") from None
    return parse_scenario(data, path, raster_root)
