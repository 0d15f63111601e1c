"""What a flight leaves in the historical database (paper III.A, Table 1): only plans whose wind held.

The online phase inserts every plan it makes (the first plan, then each replan's plans as flown)
as it makes it, so that the next query, in this flight or another, finds it. A plan is only as
good as the forecast it was made from, so when the flight ends the plans made from a forecast the
vehicles proved false are taken out again: a vehicle measured wind above zeta (its WIND_COV) in a
region that the forecast in force at that moment said was calm. A poisoned or simply wrong
forecast then does not stay in the history that later flights are tuned from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.scenario import Scenario
from planner.service import PlanningService

FIRST_PLAN = "the first plan"


@dataclass(frozen=True)
class Kept:
    """A plan this flight stored, and the forecast it was made from."""

    plan_id: int
    seq: int
    what: str  # FIRST_PLAN, "the replans for forecast 3"


@dataclass
class History:
    scenario: Scenario
    forecasts: list[tuple[float, int, np.ndarray]] = field(default_factory=list)  # (t it takes effect, seq, speeds), sorted
    kept: list[Kept] = field(default_factory=list)
    disproved: dict[int, str] = field(default_factory=dict)  # forecast seq -> what proved it false
    dropped: list[dict] = field(default_factory=list)

    def forecast(self, t_effective: float, seq: int, speeds: np.ndarray) -> None:
        """A forecast the station planned on, in force from `t_effective`."""
        self.forecasts.append((float(t_effective), int(seq), np.asarray(speeds, dtype=float)))
        self.forecasts.sort(key=lambda entry: entry[0])

    def stored(self, plan_id: int | None, seq: int, what: str) -> None:
        if plan_id is not None:
            self.kept.append(Kept(plan_id, seq, what))

    def in_force(self, t: float) -> tuple[int, np.ndarray] | None:
        """(seq, speeds) of the forecast in force at simulated time `t`."""
        current = None
        for since, seq, speeds in self.forecasts:
            if since > t:
                break
            current = (seq, speeds)
        return current if current is not None else (self.forecasts[0][1:] if self.forecasts else None)

    def measured(self, uav_id: int, t: float, position: np.ndarray, speed: float) -> str | None:
        """A vehicle's wind measurement; what it proves false (a sentence), if it is the first to."""
        zeta = self.scenario.wind.zeta
        forecast = self.in_force(t)
        if speed <= zeta or forecast is None:
            return None
        seq, speeds = forecast
        region = self.scenario.regions.region_index(float(position[0]), float(position[1]))
        if speeds[region] > zeta or seq in self.disproved:
            return None
        self.disproved[seq] = (f"UAV {uav_id} measured {speed:.1f} m/s in region {region} at t = {t:.1f} s, "
                               f"where forecast {seq} said {speeds[region]:.1f} m/s (zeta {zeta:g})")
        return f"forecast {seq} proved false: {self.disproved[seq]}; plans made from it will not be kept"

    def settle(self, service: PlanningService) -> None:
        """Take the plans made from forecasts proved false out of the store."""
        for k in [k for k in self.kept if k.seq in self.disproved]:
            service.delete(k.plan_id)
            self.kept.remove(k)
            self.dropped.append({"what": k.what, "plan_id": k.plan_id, "forecast_seq": k.seq, "why": self.disproved[k.seq]})

    @property
    def initial_plan_id(self) -> int | None:
        return next((k.plan_id for k in self.kept if k.what == FIRST_PLAN), None)

    def report(self) -> dict:
        return {"stored": [{"what": k.what, "plan_id": k.plan_id, "forecast_seq": k.seq} for k in self.kept],
                "dropped": list(self.dropped), "forecasts_proved_false": {str(k): v for k, v in self.disproved.items()}}
