"""One simulated UAV: eq. 2 dynamics flying its mission with an avoider, over the scenario's true world.

Each control step (at the scenario's rate, in simulated time): if the vehicle is armed, in
mission mode and has a mission, its avoider turns the current waypoint and the tracked
neighbours into a control u = (speed, heading), which the point mass integrates. A waypoint is
reached inside its acceptance radius; the last one ends the mission and the vehicle holds there.
In the air it crashes in wind above zeta or inside a static obstacle (paper II.B), and it
notes every loss of separation (distance below r_i + r_j) to a tracked neighbour.

The vehicle knows nothing of sockets: ``events`` collects what happened (waypoint reached,
crash, separation lost) for the MAVLink endpoint to report.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from planner.geodesy import LocalFrame
from planner.geometry import boundary_points, nearest_on_segments, rectangle_distance
from planner.scenario import Scenario, Uav
from planner.world import Circle, Polygon
from sim_vehicles.avoider import AvoiderSettings, NeighbourList, Observation, SafetyFilter, make_avoider
from sim_vehicles.dynamics import PointMass, Status, separation_lost, wind_crash_reason
from sim_vehicles.mission import MissionItem
from sim_vehicles.tracks import TrackTable
from utm_protocol import modes, statustext
from utm_protocol.messages import State

NAV_COMMANDS = {mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_LOITER_UNLIM}
DO_COMMANDS = {mavlink.MAV_CMD_DO_CHANGE_SPEED}
# what a mission item may ask, as the parameters bound the same settings outside missions (``params``)
MIN_SPEED, MAX_SPEED = 0.1, 50.0  # MPC_XY_CRUISE
MAX_ACCEPTANCE_M = 200.0  # NAV_ACC_RAD
MAX_ALTITUDE_M = 10_000.0
GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}

@dataclass
class Events:
    reached: list[int] = field(default_factory=list)  # mission seqs
    messages: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text)

    def take(self) -> "Events":
        out = Events(self.reached, self.messages)
        self.reached, self.messages = [], []
        return out


NO_NEIGHBOURS = NeighbourList.static(np.zeros((0, 2)))


class Vehicle:
    def __init__(self, scenario: Scenario, uav: Uav, wind: np.ndarray, avoider: str = "drl") -> None:
        self.scenario, self.uav, self.wind = scenario, uav, np.asarray(wind, dtype=float)
        self.id = uav.id
        self.frame = LocalFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
        self.body = PointMass(uav.start[0], uav.start[1], uav.radius, uav.max_speed)
        self.home = np.array(uav.start, dtype=float)
        self.avoider_settings = AvoiderSettings.for_vehicle(scenario.vehicles, uav.id)
        self.avoider = make_avoider(avoider, self.avoider_settings)
        self.cruise_speed = uav.max_speed  # MPC_XY_CRUISE
        self.mission_speed: float | None = None  # a DO_CHANGE_SPEED of the mission being flown
        self.acceptance_radius = scenario.vehicles.acceptance_radius
        self.altitude = scenario.vehicles.altitude
        self.tracks = TrackTable("vehicle", uav.id, scenario.vehicles.sensing_range)
        self.mode = modes.LOITER
        self.hold_target: np.ndarray | None = None  # where AUTO.LOITER holds after a DO_REPOSITION
        self.items: list[MissionItem] = []
        self.mission_version = 0  # bumped whenever a new mission is accepted
        self._targets: dict[tuple[int, int], np.ndarray] = {}
        self._shapes: tuple | None = None
        self.current = 0
        self._origin = self.body.position.copy()
        self._leg: tuple[tuple[int, int], np.ndarray] | None = None  # ((mission version, current item), its leg start)
        self.events = Events()
        self.separation_losses = 0
        self._in_conflict: set[tuple[str, int]] = set()
        self.t = 0.0

    def set_wind(self, speeds: np.ndarray) -> None:
        """A new wind field in force: the crash rule and the strong-wind boundaries follow it."""
        self.wind = np.asarray(speeds, dtype=float)
        self._shapes = None

    def use_avoider(self, name: str) -> None:
        """Swap the avoider in flight (UTM_AVOIDER), built from this vehicle's settings."""
        self.avoider = make_avoider(name, self.avoider_settings)

    def set_sensing_range(self, metres: float) -> None:
        """UTM_SENS_RANGE: what the tracks keep and what the avoider is shown."""
        self.tracks.sensing_range = metres
        self.avoider_settings = dataclasses.replace(self.avoider_settings, sensing_range=metres)
        self.use_avoider(self.avoider.name)

    # -- state ---------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.body.status in (Status.ARMED, Status.FLYING, Status.DONE)

    @property
    def in_mission_mode(self) -> bool:
        return self.mode == modes.MISSION

    def mission_state(self) -> int:
        if not self.items:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.body.status == Status.DONE:
            return mavlink.MISSION_STATE_COMPLETE
        if self.body.status == Status.FLYING:
            return mavlink.MISSION_STATE_ACTIVE
        return mavlink.MISSION_STATE_NOT_STARTED if self.current == 0 else mavlink.MISSION_STATE_PAUSED

    def state(self) -> State:
        b = self.body
        return State("vehicle", self.id, self.t, b.position, np.array([b.vx, b.vy]), b.radius, b.status.value,
                        tuple(sorted(self.tracks.tracks)))

    def waypoints(self) -> np.ndarray:
        """The mission's navigation items in local metres (for the bus and the obstacles)."""
        points = [self.target_of(item) for item in self.items if item.command in NAV_COMMANDS]
        return np.asarray([p for p in points if p is not None]).reshape(-1, 2)

    # -- mission -------------------------------------------------------------------------
    def validate(self, item: MissionItem) -> int | None:
        """The MISSION_ACK error for an item this vehicle cannot fly, or None: what one item shows on
        its own (its command, frame and latitude); where it lies is ``validate_plan``'s."""
        if item.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return None  # fence and rally plans are stored, not flown
        if item.command in DO_COMMANDS:  # DO_CHANGE_SPEED: the bounds of MPC_XY_CRUISE, or PX4's -1 / -2 (no change / default)
            speed = item.param2
            return None if speed in (-1.0, -2.0) or MIN_SPEED <= speed <= MAX_SPEED else mavlink.MAV_MISSION_INVALID_PARAM2
        if item.command not in NAV_COMMANDS:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if not (-90e7 <= item.x <= 90e7):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and not 0.0 <= item.param2 <= MAX_ACCEPTANCE_M:  # NaN fails too
            return mavlink.MAV_MISSION_INVALID_PARAM2
        if not -MAX_ALTITUDE_M <= item.z <= MAX_ALTITUDE_M:
            return mavlink.MAV_MISSION_INVALID_PARAM7
        return None

    def validate_plan(self, items: list[MissionItem]) -> int | None:
        """The MISSION_ACK error for a whole uploaded plan, or None: every position inside the world.
        The positions are converted in one pymap3d call (its cost is per call) and kept for ``target_of``,
        as PX4 checks a mission's feasibility once it has all of it."""
        placed = [item for item in items if item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
                  and item.command in NAV_COMMANDS and not self._takes_off_here(item)]
        if not placed:
            return None
        xs, ys = self.frame.to_local_many([i.x / 1e7 for i in placed], [i.y / 1e7 for i in placed])
        x_min, x_max, y_min, y_max = self.scenario.bounds
        tolerance = 1.0
        for item, x, y in zip(placed, xs.tolist(), ys.tolist()):
            if not x_min - tolerance <= x <= x_max + tolerance:
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y  # longitude (east) outside the world
            if not y_min - tolerance <= y <= y_max + tolerance:
                return mavlink.MAV_MISSION_INVALID_PARAM5_X  # latitude (north) outside the world
        for item, x, y in zip(placed, xs.tolist(), ys.tolist()):
            self._targets[(item.x, item.y)] = np.array([x, y])
        return None

    @staticmethod
    def _takes_off_here(item: MissionItem) -> bool:
        return item.command == mavlink.MAV_CMD_NAV_TAKEOFF and item.x == 0 and item.y == 0

    def target_of(self, item: MissionItem) -> np.ndarray | None:
        """An item's position in local metres (converted once per item and cached)."""
        if item.command not in NAV_COMMANDS:
            return None
        if self._takes_off_here(item):
            return self.body.position.copy()
        key = (item.x, item.y)
        if key not in self._targets:
            self._targets[key] = np.array(self.frame.from_int(item.x, item.y))
        return self._targets[key]

    def set_mission(self, items: list[MissionItem]) -> None:
        """A new mission accepted. In flight in AUTO.MISSION it is flown on at once, as PX4 does: the
        current item becomes 0 and the vehicle keeps flying towards it (the station then sets the
        current item, MISSION_SET_CURRENT); an empty mission, or one replacing a finished one, holds."""
        self.items = list(items)
        self.mission_version += 1
        self.mission_speed = None  # a speed an earlier mission set does not carry into this one
        self.current = 0
        self._leg = None
        flying_on = self.body.status == Status.FLYING and self.in_mission_mode and self.items
        if flying_on:
            self._origin = self.body.position.copy()
            self._skip_passed_first_item()
        elif self.body.status in (Status.FLYING, Status.DONE):
            self.body.status = Status.ARMED
            self.body.hold()

    def _skip_passed_first_item(self) -> None:
        """A mission replaced in flight usually starts where the vehicle was when it was sent; the
        vehicle has flown on since, so an item 0 it is already past (its foot on the first leg lies
        beyond item 0) is skipped rather than flown back to."""
        targets = [self.target_of(item) for item in self.items[:2]]
        if len(targets) < 2 or targets[0] is None or targets[1] is None:
            return
        leg = targets[1] - targets[0]
        if float(np.dot(self.body.position - targets[0], leg)) > 0:
            self.current = 1

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < max(len(self.items), 1):
            return False
        self.current = seq
        if self.body.status == Status.DONE:
            self.body.status = Status.FLYING
        return True

    # -- commands ------------------------------------------------------------------------
    def arm(self) -> bool:
        if self.body.status == Status.CRASHED:
            return False
        if self.body.status == Status.IDLE:
            self.body.status = Status.ARMED
        self._maybe_start()
        return True

    def disarm(self) -> None:
        if self.body.status != Status.CRASHED:
            self.body.status = Status.IDLE
            self.body.hold()

    def set_mode(self, main: int, sub: int) -> bool:
        if main == modes.MAIN_AUTO and sub in (modes.AUTO_MISSION, modes.AUTO_LOITER) or main == modes.MAIN_POSCTL:
            self.mode = modes.custom_mode(main, sub if main == modes.MAIN_AUTO else 0)
            self.hold_target = None  # AUTO.LOITER by mode: hold where it is
            if self.in_mission_mode:
                self._maybe_start()
            elif self.body.status == Status.FLYING:
                self.body.status = Status.ARMED
                self.body.hold()
            return True
        return False

    def reposition(self, target: np.ndarray) -> bool:
        """MAV_CMD_DO_REPOSITION (PX4): fly to `target` and hold there in AUTO.LOITER."""
        if not self.armed:
            return False
        self.mode = modes.LOITER
        self.hold_target = np.asarray(target, dtype=float)
        if self.body.status in (Status.FLYING, Status.DONE):
            self.body.status = Status.ARMED
        return True

    def start_mission(self, first: int = 0) -> bool:
        if not self.items:
            return False
        self.current = first if 0 <= first < len(self.items) else 0
        self.mode = modes.MISSION
        if self.body.status == Status.DONE:
            self.body.status = Status.ARMED
        self._maybe_start()
        return True

    def _maybe_start(self) -> None:
        if self.in_mission_mode and self.items and self.body.status == Status.ARMED and self.current < len(self.items):
            self.body.status = Status.FLYING
            self.hold_target = None
            self._origin = self.body.position.copy()
            self._leg = None

    def leg_start(self) -> np.ndarray:
        """Where the current leg begins: the previous item with a position, else where the flight began."""
        key = (self.mission_version, self.current)
        if self._leg is None or self._leg[0] != key:
            previous = (self.target_of(item) for item in reversed(self.items[:self.current]))
            self._leg = (key, next((t for t in previous if t is not None), self._origin))
        return self._leg[1]

    # -- world ---------------------------------------------------------------------------
    def _static_shapes(self) -> tuple[np.ndarray, list[tuple[float, float, float]], list[np.ndarray]]:
        """The regions above zeta (rectangles), and the circles and polygons of the true world (its
        rectangles are the world's ``rectangle_grid``)."""
        strong = self.scenario.world.region_bounds()[self.scenario.world.strong_regions(self.wind)]
        circles = [(o.x, o.y, o.radius) for o in self.scenario.obstacles if isinstance(o, Circle)]
        polygons = [np.asarray(o.vertices, dtype=float) for o in self.scenario.obstacles if isinstance(o, Polygon)]
        return np.asarray(strong, dtype=float).reshape(-1, 4), circles, polygons

    def _near_rects(self) -> np.ndarray:
        """The static rectangles that may be within sensing range, then the strong-wind regions."""
        if self._shapes is None:
            self._shapes = self._static_shapes()
        static = self.scenario.world.rectangle_grid().near(self.body.position, self.tracks.sensing_range)
        strong = self._shapes[0]
        return np.concatenate([static, strong]) if len(strong) else static

    def blocked_rects(self) -> np.ndarray:
        """The static and strong-wind rectangles within sensing range (for exact safety checks)."""
        rects = self._near_rects()
        if len(rects) == 0:
            return rects
        return rects[rectangle_distance(self.body.position, rects) <= self.tracks.sensing_range]

    def static_neighbours(self) -> NeighbourList:
        """Paper III.C: static obstacles and strong-wind areas enter as zero-velocity objects,
        here the closest point of each boundary within sensing range."""
        rects = self._near_rects()
        _, circles, polygons = self._shapes
        p = self.body.position
        reach = self.tracks.sensing_range
        points = boundary_points(p, rects, reach)  # the rectangles near, in one pass
        if not circles and not polygons:
            return NeighbourList.static(points) if len(points) else NO_NEIGHBOURS
        points = list(points)
        for cx, cy, r in circles:
            d = math.hypot(p[0] - cx, p[1] - cy)
            if r < d <= r + reach:
                points.append(np.array([cx, cy]) + (p - (cx, cy)) * (r / d))
        for vertices in polygons:
            edge_points, gaps = nearest_on_segments(p, vertices, np.roll(vertices, -1, axis=0))
            q = edge_points[int(np.argmin(gaps))]
            if 0 < math.dist(q, p) <= reach:
                points.append(q)
        return NeighbourList.static(np.array(points))

    def observe(self, s: State, now: float | None = None) -> None:
        """A state heard on the bus at simulated time `now` (default: the vehicle's last step)."""
        self.tracks.ingest(s, self.body.position, self.t if now is None else now)

    def observe_many(self, states: list[State], now: float, believable: list[bool] | None = None) -> None:
        """States heard on the bus at simulated time `now`, at most one per object, in one batch."""
        self.tracks.ingest_many(states, self.body.position, now, believable)

    def wind_here(self) -> float:
        """The true wind speed (m/s) where the vehicle is, in the field in force."""
        return float(self.wind[self.scenario.regions.region_index(self.body.x, self.body.y)])

    def _check_world(self) -> None:
        b = self.body
        region = self.scenario.regions.region_index(b.x, b.y)
        reason = wind_crash_reason(float(self.wind[region]), self.scenario.wind.zeta)
        if reason is None and self.scenario.world.in_obstacle(b.x, b.y):
            reason = "flew into a static obstacle"
        x_min, x_max, y_min, y_max = self.scenario.bounds
        if reason is None and not (x_min <= b.x <= x_max and y_min <= b.y <= y_max):
            reason = "left the world"
        if reason:
            b.crash(reason)
            self.events.messages.append((mavlink.MAV_SEVERITY_CRITICAL, statustext.crash(self.id, reason)))

    def _check_separation(self, tracked: NeighbourList, keys: list[tuple[str, int]]) -> None:
        now = set()
        p, r = self.body.position, self.body.radius
        for key, position, radius in zip(keys, tracked.position, tracked.radius.tolist()):
            if separation_lost(p, r, position, radius):
                now.add(key)
                if key not in self._in_conflict:
                    self.separation_losses += 1
                    self.events.messages.append(
                        (mavlink.MAV_SEVERITY_WARNING, statustext.separation_lost(self.id, *key))
                    )
        self._in_conflict = now

    # -- control step --------------------------------------------------------------------
    def step(self, t: float, dt: float) -> None:
        self.t = t
        self.tracks.expire(t)
        b = self.body
        if b.status == Status.CRASHED or not self.armed:
            return
        tracked = self.tracks.neighbours(t)
        if b.status == Status.FLYING:
            self._fly(dt, tracked + self.static_neighbours())
        elif self.hold_target is not None and math.dist((b.x, b.y), self.hold_target) > self.acceptance_radius:
            self._steer(self.hold_target, True, dt, tracked + self.static_neighbours())
        else:
            b.hold()
        self._check_world()
        self._check_separation(tracked, self.tracks.keys)
        b.path.append((t, b.x, b.y))

    def _fly(self, dt: float, neighbours: NeighbourList) -> None:
        b = self.body
        while self.current < len(self.items) and self.items[self.current].command in DO_COMMANDS:
            item = self.items[self.current]
            if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
                self.mission_speed = min(item.param2, self.uav.max_speed)  # this mission's, gone with it
            self.current += 1
        if self.current >= len(self.items):
            b.status = Status.DONE
            b.hold()
            return
        item = self.items[self.current]
        target = self.target_of(item)
        acceptance = item.param2 if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 else self.acceptance_radius
        if math.dist((b.x, b.y), target) <= acceptance:
            self._reached(item)
            return
        self._steer(target, self.current == len(self.items) - 1, dt, neighbours, self.leg_start())
        if math.dist((b.x, b.y), target) <= acceptance:
            self._reached(item)

    def _steer(self, target: np.ndarray, final: bool, dt: float, neighbours: NeighbourList, leg_start: np.ndarray | None = None) -> None:
        """One step towards `target` with the avoider's command (eq. 2)."""
        b = self.body
        observation = Observation(
            b.position, np.array([b.vx, b.vy]), b.radius, self.mission_speed or self.cruise_speed, b.heading, target, final, dt, neighbours,
            self.blocked_rects(), leg_start,
        )
        command = self.avoider.decide(observation)
        b.step(command.speed, command.heading, dt)

    def _reached(self, item: MissionItem) -> None:
        self.events.reached.append(item.seq)
        self.current += 1
        if self.current >= len(self.items):
            self.body.status = Status.DONE
            self.body.hold()
            self.events.messages.append((mavlink.MAV_SEVERITY_INFO, f"UAV {self.id} mission complete"))
            if isinstance(self.avoider, SafetyFilter) and self.avoider.decisions:
                self.events.messages.append((mavlink.MAV_SEVERITY_INFO, statustext.filter_report(self.id, self.avoider.override_rate, self.avoider.decisions)))
