"""Thirty extreme scenario files: each a small change of scenarios/small.toml, each to be refused in one
clear line (ScenarioError) without building anything large first."""

from __future__ import annotations

from tests.helpers.paths import SCENARIOS

BASE = (SCENARIOS / "small.toml").read_text()


def _swap(old: str, new: str) -> str:
    assert old in BASE, old
    return BASE.replace(old, new, 1)


def _polygon(vertices: int) -> str:
    points = ", ".join(f"[{5 + 0.5 * (k % 2)}, {2 + k * 1e-6}]" for k in range(vertices))
    return BASE + f'\n[[obstacle]]\nkind = "polygon"\nvertices = [{points}]\n'


def _uavs(count: int) -> str:
    extra = "".join(f"\n[[uav]]\nid = {k}\nstart = [0.0, {k * 1e-3}]\ngoal = [1.0, 1.0]\n" for k in range(4, count + 4))
    return BASE + extra


EXTREMES: dict[str, str] = {
    "beta 1e-4": _swap("beta = 0.25", "beta = 1e-4"),
    "beta 1e9": _swap("beta = 0.25", "beta = 1e9"),
    "bounds of 1e9 m": _swap("bounds = [-5.0, 15.0, -5.0, 15.0]", "bounds = [-1e9, 1e9, -1e9, 1e9]"),
    "bounds of 1e308 m": _swap("bounds = [-5.0, 15.0, -5.0, 15.0]", "bounds = [-1e308, 1e308, -5.0, 15.0]"),
    "1e5 x 1e5 regions": _swap("rows = 2\ncols = 2", "rows = 100000\ncols = 100000").replace("speeds = [[2.0, 3.0], [3.0, 2.0]]", 'initial = "uniform"'),
    "a 200000-vertex polygon": _polygon(200_000),
    "deep inline tables": _swap("origin = { lat = 47.397742, lon = 8.545594, alt = 488.0 }", "origin = " + "{a=" * 5000 + "1" + "}" * 5000),
    "a UAV radius of 1e308": _swap("radius = 0.3\nmax_speed = 1.0", "radius = 1e308\nmax_speed = 1.0"),
    "a UAV id of 1e12": _swap("id = 1\n", "id = 1000000000000\n"),
    "a UAV id of 0": _swap("id = 1\n", "id = 0\n"),
    "a top speed of 1e308": _swap("radius = 0.3\nmax_speed = 1.0", "radius = 0.3\nmax_speed = 1e308"),
    "a top speed of nan": _swap("radius = 0.3\nmax_speed = 1.0", "radius = 0.3\nmax_speed = nan"),
    "a control rate of 1e9 Hz": _swap("control_rate_hz = 20.0", "control_rate_hz = 1e9"),
    "a sensing range of 1e308": _swap("sensing_range = 8.0", "sensing_range = 1e308"),
    "zeta nan": _swap("zeta = 7.0", "zeta = nan"),
    "w_max inf": _swap("w_max = 10.0", "w_max = inf"),
    "w_max 1e6": _swap("w_max = 10.0", "w_max = 1e6"),
    "a resolution of 1e-9": _swap("resolution = 1.0", "resolution = 1e-9"),
    "epsilon 1e308": _swap("epsilon = 1.0", "epsilon = 1e308"),
    "a wind speed of nan": _swap("speeds = [[2.0, 3.0], [3.0, 2.0]]", "speeds = [[nan, 3.0], [3.0, 2.0]]"),
    "a latitude of 1000": _swap("lat = 47.397742", "lat = 1000.0"),
    "an altitude of inf": _swap("altitude = 5.0", "altitude = inf"),
    "an acceptance radius of 1e308": _swap("acceptance_radius = 0.3", "acceptance_radius = 1e308"),
    "a circle of radius inf": _swap("radius = 0.8", "radius = inf"),
    "a start of 1e300": _swap("start = [0.0, 0.0]", "start = [1e300, 0.0]"),
    "a name of a million characters": _swap('name = "paper-iv-d-small"', f'name = "{"x" * 1_000_000}"'),
    "a 20 MB file": BASE + "#" + "x" * 20_000_000 + "\n",
    "a wind update every 1e-9 s": _swap("zeta = 7.0", "zeta = 7.0\nupdate_period_s = 1e-9"),
    "a seed of 2^70": _swap("zeta = 7.0", "zeta = 7.0\nseed = 1180591620717411303424"),
    "100001 UAVs": _uavs(100_001),
}
