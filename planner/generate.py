"""Large scenarios for scale runs (`planner scenario generate`): a city on a street grid, the paper's
wind model over it, and many missions between free points.

The world is `size` metres square, split into `regions` x `regions` wind regions (eq. 7 then eq. 1,
as the paper's IV.A); a street grid of `block` metres leaves `street` metres between buildings,
and each block holds a rectangular building with probability `density`, shrunk by a seeded
random margin (so streets vary in width). Starts and goals are drawn in free space (outside
buildings, outside the first snapshot's strong wind, a clearance from both), at least `spacing`
metres from every other start and every other goal. With ``max_trip`` each goal is drawn
between half that and that far from its start (short missions, for a large fleet's test flight).
Everything is drawn from one seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.scenario import parse_scenario

ORIGIN = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}  # PX4 SITL's default home


@dataclass(frozen=True)
class CitySpec:
    size: float = 3000.0
    regions: int = 30
    uavs: int = 250
    block: float = 100.0
    street: float = 30.0
    density: float = 0.5
    spacing: float = 20.0
    seed: int = 0
    max_speed: float = 5.0
    radius: float = 0.6
    max_trip: float | None = None  # each goal between half this and this far from its start (None: anywhere)

    def check(self) -> None:
        if not (self.size > 0 and self.regions >= 1 and self.uavs >= 1):
            raise ValueError("size, regions and uavs must be positive")
        if not 0 < self.street < self.block:
            raise ValueError(f"street ({self.street:g} m) must be between 0 and the block ({self.block:g} m)")
        if not 0 <= self.density <= 1:
            raise ValueError(f"density must be within 0..1, got {self.density:g}")
        if self.max_trip is not None and not self.max_trip > 2 * self.spacing:
            raise ValueError(f"max trip ({self.max_trip:g} m) must be over twice the spacing ({self.spacing:g} m)")


def buildings(spec: CitySpec, rng: np.random.Generator) -> list[dict]:
    """Rectangles on the street grid, one per occupied block."""
    out = []
    half_street = spec.street / 2
    for x0 in np.arange(0.0, spec.size - spec.block + 1e-9, spec.block):
        for y0 in np.arange(0.0, spec.size - spec.block + 1e-9, spec.block):
            if rng.random() >= spec.density:
                continue
            margin = half_street + rng.uniform(0.0, spec.street / 2, 4)
            lo = [x0 + margin[0], y0 + margin[1]]
            hi = [x0 + spec.block - margin[2], y0 + spec.block - margin[3]]
            out.append({"kind": "rectangle", "min": [round(v, 1) for v in lo], "max": [round(v, 1) for v in hi]})
    return out


def _base(spec: CitySpec, obstacles: list[dict], uavs: list[dict]) -> dict:
    return {
        "name": f"city-{spec.size:g}m-{spec.uavs}-uavs-seed-{spec.seed}",
        "description": f"{spec.size:g} m square city, {spec.regions} x {spec.regions} wind regions, {spec.uavs} UAVs (generated)",
        "world": {"bounds": [0.0, spec.size, 0.0, spec.size], "origin": dict(ORIGIN)},
        "wind": {"rows": spec.regions, "cols": spec.regions, "zeta": 7.0, "initial": "eq7", "seed": spec.seed},
        "planning": {"beta": 1.0, "epsilon": 1.0, "shortcut": True},
        "vehicles": {"control_rate_hz": 20.0, "sensing_range": 8.0},
        "obstacle": obstacles,
        "uav": uavs,
    }


def generate(spec: CitySpec) -> dict:
    """The scenario as TOML-ready data; ValueError when the city has too little free space for the missions."""
    spec.check()
    rng = np.random.default_rng(spec.seed)
    obstacles = buildings(spec, rng)
    corner = [1.0, 1.0]  # in a street: buildings keep half a street from the grid lines
    probe = parse_scenario(_base(spec, obstacles, [{"id": 1, "start": corner, "goal": corner}]), Path("probe.toml"))
    space = probe.world.free_space(probe.current_wind(), spec.radius + 2.0)  # a clearance around every point
    starts: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    for _ in range(200 * spec.uavs):
        if len(goals) == spec.uavs:
            break
        taken = starts if len(starts) == len(goals) else goals
        low, high = spec.radius + 5.0, spec.size - spec.radius - 5.0
        if taken is goals and spec.max_trip is not None:  # near its start
            angle, trip = rng.uniform(0, 2 * np.pi), rng.uniform(spec.max_trip / 2, spec.max_trip)
            p = starts[-1] + trip * np.array([np.cos(angle), np.sin(angle)])
            if not (low <= p[0] <= high and low <= p[1] <= high):
                continue
        else:
            p = rng.uniform(low, high, 2)
        if space.point_is_free(*p) and all(np.hypot(*(p - q)) >= spec.spacing for q in taken):
            taken.append(p)
    if len(goals) < spec.uavs:
        raise ValueError(f"found free points for only {len(goals)} of {spec.uavs} missions: a sparser city or a bigger world")
    uavs = [{"id": i + 1, "start": [round(float(v), 1) for v in s], "goal": [round(float(v), 1) for v in g],
             "radius": spec.radius, "max_speed": spec.max_speed} for i, (s, g) in enumerate(zip(starts, goals))]
    return _base(spec, obstacles, uavs)


def to_toml(data: dict) -> str:
    """The generated data as a scenario file (the subset of TOML the scenario format uses)."""
    def value(v) -> str:
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = ["# generated by `planner scenario generate`", f"name = {value(data['name'])}", f"description = {value(data['description'])}", ""]
    for table in ("world", "wind", "planning", "vehicles"):
        lines.append(f"[{table}]")
        lines += [f"{k} = {value(v)}" for k, v in data[table].items()]
        lines.append("")
    for array in ("obstacle", "uav"):
        for entry in data[array]:
            lines.append(f"[[{array}]]")
            lines += [f"{k} = {value(v)}" for k, v in entry.items()]
            lines.append("")
    return "\n".join(lines)
