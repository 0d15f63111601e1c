"""Point-mass UAV dynamics (paper II.B, eq. 2) and the wind impact rule.

p' = [v cos(theta), v sin(theta)] with v in [0, v_max], integrated with the control held over a
step (exact for a constant control). Below the wind threshold zeta the UAV rejects the wind
and follows eq. 2; in a region whose wind exceeds zeta it cannot keep flying and crashes
(paper II.B). Entering a static obstacle is a crash too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from utm_protocol.messages import VehicleStatus as Status


@dataclass
class PointMass:
    x: float
    y: float
    radius: float
    max_speed: float
    vx: float = 0.0
    vy: float = 0.0
    heading: float = 0.0
    status: Status = Status.IDLE
    crash_reason: str = ""
    path: list[tuple[float, float, float]] = field(default_factory=list)  # (t, x, y) history

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def step(self, speed: float, heading: float, dt: float) -> None:
        """Eq. 2 over dt with u = (speed, heading); speed is clipped to [0, v_max]."""
        if self.status == Status.CRASHED:
            self.vx = self.vy = 0.0
            return
        v = min(max(speed, 0.0), self.max_speed)
        self.heading = heading
        self.vx, self.vy = v * math.cos(heading), v * math.sin(heading)
        self.x += self.vx * dt
        self.y += self.vy * dt

    def hold(self) -> None:
        self.vx = self.vy = 0.0

    def crash(self, reason: str) -> None:
        if self.status != Status.CRASHED:
            self.status = Status.CRASHED
            self.crash_reason = reason
            self.hold()


def wind_crash_reason(wind_speed: float, zeta: float) -> str | None:
    """The crash rule of II.B: flying in wind above zeta is not survivable."""
    if wind_speed > zeta:
        return f"wind {wind_speed:g} m/s exceeds zeta {zeta:g} m/s"
    return None


def separation_lost(a: np.ndarray, ra: float, b: np.ndarray, rb: float) -> bool:
    """||p_a - p_b|| < r_a + r_b: the separation constraint of the problem formulation is violated."""
    return float(np.hypot(*(np.asarray(a) - np.asarray(b)))) < ra + rb
