"""MAVProxy, the command-line ground station, flies a mission on a `sim-vehicles` vehicle.

It is driven as a user types at its prompt: load a QGC WPL 110 waypoint file, arm, start the
mission, watch it report the waypoints and the vehicle's STATUSTEXT, then ask where it is.
(PX4 vehicles start missions with `long MISSION_START` here: MAVProxy 1.8's `mode MISSION`
passes PX4's mode tuple where DO_SET_MODE wants floats.)
"""

from __future__ import annotations

import math
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from planner.geodesy import LocalFrame
from planner.scenario import load_scenario
from tests.helpers.paths import SCENARIOS
from tests.helpers.processes import stop_process

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"
POINTS = [(0.5, 0.5), (3.0, 1.0), (5.0, 0.0)]


def write_waypoints(path: Path, frame: LocalFrame, points, alt: float = 5.0) -> Path:
    """A QGC WPL 110 file (MAVProxy's `wp load` format): home first, then the waypoints, 0.3 m acceptance."""
    lat, lon, _ = frame.to_geodetic(*points[0])
    rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1"]
    for seq, (x, y) in enumerate(points, 1):
        lat, lon, _ = frame.to_geodetic(x, y)
        rows.append(f"{seq}\t0\t3\t16\t0\t0.3\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1")
    path.write_text("\n".join(rows) + "\n")
    return path


PROMPT = re.compile(r"^(?:[A-Z_]+> )+")


class MavproxyPrompt:
    """A MAVProxy process whose prompt we type at and whose output we wait on."""

    def __init__(self, port: int, cwd: Path) -> None:
        self.process = subprocess.Popen([sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}"],
                                        cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.put(line.rstrip("\n"))

    def type(self, command: str) -> None:
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()

    def expect(self, pattern: str, timeout: float = 30.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(line)
            # the prompt ("MAV> ", "LOITER> ", ...) is printed without a newline, so it can lead a line of output
            if match := re.search(pattern, PROMPT.sub("", line)):
                return match
        raise AssertionError(f"MAVProxy never printed /{pattern}/; its output:\n" + "\n".join(self.seen[-40:]))

    def close(self) -> None:
        stop_process(self.process)


def last_position(prompt: MavproxyPrompt, frame: LocalFrame, alt: float, until_near, seconds: float = 10.0) -> tuple[float, float]:
    """The vehicle's position from MAVProxy's `status GLOBAL_POSITION_INT`, asked again (the last
    message may predate the final step) until it is within 0.5 m of `until_near` or time is up."""
    deadline = time.monotonic() + seconds
    while True:
        prompt.type("status GLOBAL_POSITION_INT")
        match = prompt.expect(r"GLOBAL_POSITION_INT \{.*lat : (-?\d+), lon : (-?\d+)")
        x, y, _ = frame.to_local(int(match.group(1)) / 1e7, int(match.group(2)) / 1e7, alt)
        if math.dist((x, y), until_near) < 0.5 or time.monotonic() > deadline:
            return x, y
        time.sleep(0.5)


@pytest.fixture
def mavproxy(tmp_path):
    started: list[MavproxyPrompt] = []

    def start(port: int) -> MavproxyPrompt:
        started.append(MavproxyPrompt(port, tmp_path))
        return started[-1]

    yield start
    for prompt in started:
        prompt.close()


def test_mavproxy_loads_arms_starts_and_follows_a_mission_to_its_end(sitl, mavproxy, tmp_path):
    scenario = load_scenario(SMALL)
    frame = LocalFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
    fleet = sitl(SMALL, "--no-obstacles", "--only", "1", speedup=10.0)
    waypoints = write_waypoints(tmp_path / "mission.txt", frame, POINTS)
    prompt = mavproxy(fleet.api_port(0))
    prompt.expect(r"Detected vehicle 1:1")
    prompt.type(f"wp load {waypoints}")
    prompt.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    prompt.type("wp list")
    prompt.expect(r"Requesting 4 waypoints")
    downloaded = [prompt.expect(r"^16 \d ([-\d.]+) ([-\d.]+) ") for _ in range(4)]
    prompt.type("arm throttle")
    prompt.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
    prompt.type("long MISSION_START")
    prompt.expect(r"MISSION_START: ACCEPTED")
    prompt.expect(r"waypoint 3", timeout=60)
    prompt.expect(r"UAV 1 mission complete", timeout=60)
    x, y = last_position(prompt, frame, scenario.origin.alt, until_near=POINTS[-1])

    for (px, py), row in zip(POINTS, downloaded[1:]):
        read_back = frame.to_local(float(row.group(1)), float(row.group(2)), scenario.origin.alt)
        assert math.dist(read_back[:2], (px, py)) < 0.05, "the vehicle must hand back the waypoints MAVProxy loaded"
    assert math.dist((x, y), POINTS[-1]) < 0.5, f"the vehicle ended at ({x:.2f}, {y:.2f}), not at its last waypoint"
    assert not any("fence breach" in line for line in prompt.seen), "a vehicle with no fence must not look breached"


def test_mavproxy_with_the_fleet_key_flies_a_signed_vehicle(sitl, mavproxy, tmp_path):
    """With signing on, MAVProxy flies the mission once its `signing` module has the fleet key."""
    from utm_protocol.signing import new_key

    scenario = load_scenario(SMALL)
    frame = LocalFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt)
    key = tmp_path / "fleet.key"
    passphrase = new_key(key)
    fleet = sitl(SMALL, "--no-obstacles", "--only", "1", "--signing-key", str(key), speedup=10.0)
    waypoints = write_waypoints(tmp_path / "mission.txt", frame, POINTS)
    prompt = mavproxy(fleet.api_port(0))
    prompt.expect(r"Detected vehicle 1:1")
    prompt.type("arm throttle")
    with pytest.raises(AssertionError):  # unsigned: the vehicle does not even answer
        prompt.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", timeout=4.0)
    prompt.type(f"signing key {passphrase}")
    time.sleep(1.0)
    prompt.type(f"wp load {waypoints}")
    prompt.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    prompt.type("arm throttle")
    prompt.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
    prompt.type("long MISSION_START")
    prompt.expect(r"MISSION_START: ACCEPTED")
    prompt.expect(r"UAV 1 mission complete", timeout=60)
