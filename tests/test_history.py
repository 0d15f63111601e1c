"""The history a flight leaves: plans are written when it ends, except those made from a forecast
the vehicles' wind measurements proved false."""

from __future__ import annotations

import numpy as np

from gcs.history import FIRST_PLAN, History, Proposal
from planner.database import open_store
from planner.scenario import load_scenario
from planner.service import PlanningService, UavPlan
from tests.helpers.paths import SCENARIOS


def test_plans_from_a_forecast_proved_false_are_not_kept(tmp_path):
    scenario = load_scenario(SCENARIOS / "paper-dynamic.toml")
    region_point = np.array([550.0, 450.0])
    region = scenario.regions.region_index(*region_point)
    calm = np.full(100, 3.0)
    stormy = calm.copy()
    stormy[region] = 9.0
    history = History(scenario)
    history.forecast(0.0, 0, calm)  # the first plan's forecast: calm there...
    history.forecast(30.0, 1, stormy)  # ...the next one says strong, rightly
    path = np.array([scenario.uav(1).start, scenario.uav(1).goal], float)
    plans = [UavPlan(1, path, float(np.hypot(*(path[1] - path[0]))), "astar")]
    history.propose(Proposal(0, calm, plans, FIRST_PLAN))
    history.propose(Proposal(1, stormy, plans, "the replans for forecast 1"))
    assert history.measured(2, 12.0, region_point, 5.0) is None  # calm measured: nothing proved
    said = history.measured(2, 20.0, region_point, 8.6)  # strong, while forecast 0 said calm
    assert said and "forecast 0 proved false" in said and f"region {region}" in said
    assert history.measured(2, 40.0, region_point, 9.1) is None  # forecast 1 said strong: it held
    with open_store(tmp_path / "h.sqlite") as store:
        history.commit(PlanningService(store))
        assert store.stats()["plans"] == 1
    assert [e["forecast_seq"] for e in history.stored] == [1] and history.initial_plan_id is None
    assert history.dropped[0]["what"] == FIRST_PLAN and "8.6 m/s" in history.dropped[0]["why"]
    assert history.report()["forecasts_proved_false"].keys() == {"0"}
