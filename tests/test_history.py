"""The history a flight leaves: plans made from a forecast the vehicles' wind measurements proved
false are taken out of the store when the flight ends; the others stay, and later queries skip
what was taken out."""

from __future__ import annotations

import numpy as np

from gcs.history import FIRST_PLAN, History
from planner.database import open_store
from planner.scenario import load_scenario
from planner.service import PlanningService, UavPlan
from tests.helpers.paths import SCENARIOS


def test_plans_from_a_forecast_proved_false_are_taken_out(store_url):
    scenario = load_scenario(SCENARIOS / "paper-dynamic.toml")
    region_point = np.array([550.0, 450.0])
    region = scenario.regions.region_index(*region_point)
    calm = np.full(100, 3.0)
    stormy = calm.copy()
    stormy[region] = 9.0
    path = np.array([scenario.uav(1).start, scenario.uav(1).goal], float)
    plans = [UavPlan(u.id, path, float(np.hypot(*(path[1] - path[0]))), "astar") for u in scenario.uavs]
    with open_store(store_url) as store:
        service = PlanningService(store)
        history = History(scenario)
        history.forecast(0.0, 0, calm)  # the first plan's forecast: calm there...
        history.forecast(30.0, 1, stormy)  # ...the next one says strong, rightly
        history.stored(service.insert(scenario, calm, plans, 0.1), 0, FIRST_PLAN)
        history.stored(service.insert(scenario, stormy, plans, 0.0), 1, "the replans for forecast 1")
        assert service.retrieve(scenario, calm)[0].distance == 0  # the calm plan is found...
        assert history.measured(2, 12.0, region_point, 5.0) is None  # calm measured: nothing proved
        said = history.measured(2, 20.0, region_point, 8.6)  # strong, while forecast 0 said calm
        assert said and "forecast 0 proved false" in said and f"region {region}" in said
        assert history.measured(2, 40.0, region_point, 9.1) is None  # forecast 1 said strong: it held
        elsewhere = PlanningService(store)  # another station's service, its index built before
        assert elsewhere.query(scenario, calm)[1].distance == 0
        history.settle(service)
        assert store.stats()["plans"] == 1 and not store.check_consistency()
        assert service.retrieve(scenario, calm)[1].id == history.kept[0].plan_id
        match, record = elsewhere.retrieve(scenario, calm)  # ...until taken out: a stale index is rebuilt
        assert record.id == history.kept[0].plan_id and match.distance > 0
    assert [k.seq for k in history.kept] == [1] and history.initial_plan_id is None
    assert history.dropped[0]["what"] == FIRST_PLAN and "8.6 m/s" in history.dropped[0]["why"]
    assert history.report()["forecasts_proved_false"].keys() == {"0"}
