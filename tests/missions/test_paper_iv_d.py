"""Paper IV.D as scripted mission tests: the DRL policy alone (no path planning) against A* + DRL.

The paper's "DRL alone" is the learned policy with nothing around it: here the `drl-raw`
avoider, flying a mission that is the goal alone (`direct`). Our vehicles' `drl` avoider adds
the safety filter, which is flown direct as well. Each flight writes its trajectory picture
(Figures 6 to 8 of the paper) beside its report.
"""

from pathlib import Path

import pytest

pytestmark = pytest.mark.fleet

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def outcomes(report: dict) -> dict[int, str]:
    return {u["id"]: u["outcome"] for u in report["uavs"]}


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    """The 1000 m scenario (Figure 4(a) wind, head-on obstacle) flown three ways."""
    from gcs.testing import Flight

    runs = {}
    for name, avoider, direct in (("a_star_drl", "drl", False), ("drl_alone", "drl-raw", True), ("filtered_direct", "drl", True)):
        out = tmp_path_factory.mktemp(name)
        # 50x, not faster: the flights must not depend on how promptly states cross zenoh on a busy machine
        flight = Flight(SCENARIOS / "paper.toml", 50, out, False, str(out / "history.sqlite"), avoider=avoider)
        try:
            runs[name] = flight.fly(direct=direct, time_limit=450)
        finally:
            flight.close()
    return runs


def test_a_star_with_drl_reaches_every_target_in_the_1000_m_scenario(paper_runs):
    report = paper_runs["a_star_drl"]
    assert report["all_reached"], outcomes(report)
    for uav in report["uavs"]:
        assert uav["separation_violations"] == 0 and not uav["entered_strong_wind"]
        # each vehicle reported how often its safety filter overrode the policy (STATUSTEXT at the end)
        assert 0.0 <= uav["avoider_filter_override_pct"] < 50.0
    assert report["uavs"][0]["min_separation_to_dynamic_obstacles_m"] > 0  # UAV 1 met the head-on obstacle (IV.C)
    assert Path(report["files"]["figure"]).stat().st_size > 10_000


def test_drl_alone_fails_to_reach_the_targets_in_the_1000_m_scenario(paper_runs):
    report = paper_runs["drl_alone"]
    assert report["planning"]["method"].startswith("direct")
    # strong-wind regions lie across the straight lines of UAVs 1 and 2; UAV 3's line is clear.
    # The bare policy sees the regions' boundaries as zero-velocity objects: it either wanders in
    # front of them until the time limit (as the paper's UAVs circled) or is blown into one and crashes.
    result = outcomes(report)
    assert result[3] == "completed" and result[1] in ("unfinished", "crashed") and result[2] in ("unfinished", "crashed"), result
    for uav in report["uavs"][:2]:
        assert uav["outcome"] != "crashed" or ("wind" in uav["crash_reason"] and uav["entered_strong_wind"]), uav
    assert Path(report["files"]["figure"]).stat().st_size > 10_000


def test_the_safety_filter_keeps_a_direct_flight_out_of_strong_wind_but_a_star_does_better(paper_runs):
    direct, planned = paper_runs["filtered_direct"], paper_runs["a_star_drl"]
    assert not any(u["entered_strong_wind"] or u["outcome"] == "crashed" for u in direct["uavs"]), outcomes(direct)
    # without a plan a UAV is held at a strong-wind boundary across its line (or slides along it): A* + DRL beats it
    assert not direct["all_reached"] or direct["J_total_flight_time_s"] > planned["J_total_flight_time_s"], outcomes(direct)


def test_drl_alone_suffices_in_the_20_m_case(sitl_fleet):
    report = sitl_fleet(SCENARIOS / "small.toml", speedup=20, avoider="drl-raw").fly(direct=True)
    assert report["all_reached"], outcomes(report)
    for uav in report["uavs"]:
        assert uav["separation_violations"] == 0 and uav["min_separation_to_uavs_m"] > 0
        assert uav["flown_length_m"] > 0
    # UAV 2's straight line crosses the rectangular building: it flew around it
    assert report["uavs"][1]["max_cross_track_m"] > 0.5
