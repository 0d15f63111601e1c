"""A fleet that stalls (SIGSTOP) is waited for: every UAV lost at once is not a finished flight."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from tests.helpers.paths import SCENARIOS

pytestmark = pytest.mark.fleet


@pytest.mark.parametrize("pause_s", [5, 30])
def test_a_paused_fleet_is_waited_for_and_flies_on(sitl_fleet, pause_s):
    """Paused 5 s, this once ended the flight at once as "all lost" (exit 1); 30 s is past the stalled-clock limit."""
    flight = sitl_fleet(SCENARIOS / "small.toml", speedup=5)
    pid = flight.fleet.processes[0].pid
    resumed = threading.Event()

    def pause(monitor):
        if not resumed.is_set() and monitor.flight_time() > 1.0 and not getattr(pause, "done", False):
            pause.done = True
            os.kill(pid, signal.SIGSTOP)
            threading.Timer(pause_s, lambda: (os.kill(pid, signal.SIGCONT), resumed.set())).start()

    try:
        report = flight.fly(on_tick=pause)
    finally:
        os.kill(pid, signal.SIGCONT)
    texts = [e["text"] for e in report["events"]]
    assert resumed.is_set()
    assert report["all_reached"], ([(u["id"], u["outcome"]) for u in report["uavs"]], texts, flight.messages[-5:])
    assert {t.split(":")[0] for t in texts if " lost:" in t} == {"UAV 1 lost", "UAV 2 lost", "UAV 3 lost"}, texts
    assert sum(" back:" in t for t in texts) == 3, texts
