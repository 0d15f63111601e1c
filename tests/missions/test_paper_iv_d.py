"""Paper IV.D as scripted mission tests: the DRL avoider alone (no path planning) against A* + DRL.

Each flight writes its trajectory picture (Figures 6 to 8 of the paper) to the test's tmp_path.
"""

from pathlib import Path

import pytest

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def outcomes(report: dict) -> dict[int, str]:
    return {u["id"]: u["outcome"] for u in report["uavs"]}


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    """The 1000 m scenario flown twice by DRL vehicles: missions planned by A* (Figure 6), and direct (Figure 7)."""
    from gcs.testing import Flight

    runs = {}
    for mode in ("planned", "direct"):
        out = tmp_path_factory.mktemp(mode)
        flight = Flight(SCENARIOS / "paper.toml", 100, out, False, str(out / "history.sqlite"), avoider="drl")
        try:
            runs[mode] = flight.fly(direct=mode == "direct", time_limit=450)
        finally:
            flight.close()
    return runs


def test_a_star_with_drl_reaches_every_target_in_the_1000_m_scenario(paper_runs):
    report = paper_runs["planned"]
    assert report["all_reached"], outcomes(report)
    for uav in report["uavs"]:
        assert uav["separation_violations"] == 0 and not uav["entered_strong_wind"]
    assert Path(report["files"]["figure"]).stat().st_size > 10_000


def test_drl_alone_fails_to_reach_the_targets_in_the_1000_m_scenario(paper_runs):
    report = paper_runs["direct"]
    assert report["planning"]["method"].startswith("direct")
    unfinished = [i for i, outcome in outcomes(report).items() if outcome != "completed"]
    # strong-wind regions lie across the straight lines of UAVs 1 and 2: flying at the goal leaves them stranded
    assert unfinished == [1, 2], outcomes(report)
    for uav in report["uavs"]:
        assert not uav["entered_strong_wind"]
    assert Path(report["files"]["figure"]).stat().st_size > 10_000


def test_drl_alone_suffices_in_the_20_m_case(sitl_fleet):
    report = sitl_fleet(SCENARIOS / "small.toml", speedup=20, avoider="drl").fly(direct=True)
    assert report["all_reached"], outcomes(report)
    for uav in report["uavs"]:
        assert uav["separation_violations"] == 0 and uav["min_separation_to_uavs_m"] > 0
        assert uav["flown_length_m"] > 0
    # UAV 2's straight line crosses the rectangular building: it flew around it
    assert report["uavs"][1]["max_cross_track_m"] > 0.5
