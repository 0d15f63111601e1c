"""What a flight adds to the historical database (paper III.A, Table 1): only plans whose wind held.

The online phase inserts every plan it makes (the first plan, then each replan's plans as flown)
so that the next query finds them. A plan is only as good as the forecast it was made from, so
here the plans are proposed as they are made and written when the flight ends, except those made
from a forecast the vehicles proved false: a vehicle measured wind above zeta (its WIND_COV) in a
region that the forecast in force at that moment said was calm. A poisoned or simply wrong
forecast then never becomes history that later flights are tuned from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.scenario import Scenario
from planner.service import PlanningService, UavPlan
from planner.similarity import Match


@dataclass
class Proposal:
    """Plans made for one forecast, waiting for the flight to confirm it."""

    seq: int  # the forecast's sequence number
    speeds: np.ndarray  # the wind the plans were made for
    plans: list[UavPlan]
    what: str  # "the first plan", "the replans for forecast 3"
    seconds: float = 0.0
    tuned_from: int | None = None
    match: Match | None = None


@dataclass
class History:
    scenario: Scenario
    forecasts: list[tuple[float, int, np.ndarray]] = field(default_factory=list)  # (t it takes effect, seq, speeds), sorted
    proposals: list[Proposal] = field(default_factory=list)
    disproved: dict[int, str] = field(default_factory=dict)  # forecast seq -> what proved it false
    stored: list[dict] = field(default_factory=list)
    dropped: list[dict] = field(default_factory=list)
    initial_plan_id: int | None = None

    def forecast(self, t_effective: float, seq: int, speeds: np.ndarray) -> None:
        """A forecast the station planned on (as announced), in force from `t_effective`."""
        self.forecasts.append((float(t_effective), int(seq), np.asarray(speeds, dtype=float)))
        self.forecasts.sort(key=lambda entry: entry[0])

    def propose(self, proposal: Proposal) -> None:
        self.proposals.append(proposal)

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

    def commit(self, service: PlanningService) -> None:
        """Write the proposals whose forecast held; say why the others are dropped."""
        for p in self.proposals:
            if p.seq in self.disproved:
                self.dropped.append({"what": p.what, "forecast_seq": p.seq, "why": self.disproved[p.seq]})
                continue
            plan_id = service.insert(self.scenario, p.speeds, p.plans, p.seconds, p.tuned_from, p.match)
            self.stored.append({"what": p.what, "forecast_seq": p.seq, "plan_id": plan_id})
            if p.what == FIRST_PLAN:
                self.initial_plan_id = plan_id
        self.proposals = []

    def report(self) -> dict:
        return {"stored": list(self.stored), "dropped": list(self.dropped),
                "forecasts_proved_false": {str(k): v for k, v in self.disproved.items()}}


FIRST_PLAN = "the first plan"
