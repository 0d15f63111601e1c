"""Simulated time shared by every vehicle and obstacle of a run.

Simulated seconds run `speedup` times faster than the wall clock from a common wall-clock
epoch, so processes started apart agree on the simulated time (they only need the same epoch
and speed-up, which the fleet passes to each of them). Control steps happen at fixed
simulated instants k / rate; telemetry stays on the wall clock, because the tools on the other
end (MAVSDK, QGroundControl) time out in wall time, and heartbeats come once a simulated second
within wall-time bounds (``utm_protocol.liveness``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class SimClock:
    speedup: float = 1.0
    epoch: float = field(default_factory=time.time)  # wall time (time.time()) of simulated t = 0

    def now(self) -> float:
        """Simulated seconds since the epoch."""
        return (time.time() - self.epoch) * self.speedup

    def wall_of(self, sim_time: float) -> float:
        return self.epoch + sim_time / self.speedup

    def usec(self) -> int:
        """time_usec for MAVLink: simulated microseconds since the epoch (0 before it: the field is unsigned)."""
        return int(max(self.now(), 0.0) * 1e6)

    def boot_ms(self) -> int:
        """time_boot_ms for MAVLink: simulated milliseconds since the epoch."""
        return int(max(self.now(), 0.0) * 1000) & 0xFFFFFFFF
