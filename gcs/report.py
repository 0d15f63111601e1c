"""The flight report: JSON per UAV and the sum of flight times J, and a picture like Figures 6 to 8."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gcs.monitor import Monitor
from planner.scenario import Scenario


def _finite(value: float | None, digits: int = 3) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), digits)


def report(monitor: Monitor, scenario: Scenario, planning: dict) -> dict:
    uavs = []
    for uav_id, r in sorted(monitor.uavs.items()):
        uavs.append({
            "id": uav_id,
            "outcome": r.outcome,
            "crash_reason": r.crash_reason,
            "flight_time_s": _finite(r.flight_time),
            "planned_length_m": round(float(np.hypot(*np.diff(r.planned, axis=0).T).sum()), 3),
            "flown_length_m": round(r.flown_length(), 3),
            "min_separation_to_uavs_m": _finite(r.min_separation_uav),
            "min_separation_to_obstacles_m": _finite(r.min_separation_obstacle),
            "separation_violations": r.separation_violations,
            "max_cross_track_m": round(r.max_cross_track, 3),
            "mean_cross_track_m": round(r.cross_track_sum / r.cross_track_count, 3) if r.cross_track_count else None,
            "entered_strong_wind": r.entered_strong_wind,
            "avoider_filter_override_pct": r.filter_override_pct,
        })
    times = [u["flight_time_s"] for u in uavs]
    return {
        "scenario": scenario.name,
        "uavs": uavs,
        "J_total_flight_time_s": round(sum(times), 3) if all(t is not None for t in times) else None,
        "all_reached": all(u["outcome"] == "completed" for u in uavs),
        "events": monitor.events,
        "planning": planning,
    }


def write_report(out: Path, data: dict) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2))
    return out


def trajectory_figure(out: Path, monitor: Monitor, scenario: Scenario, wind: np.ndarray,
                      title: str = "flown trajectories (planned dashed)") -> Path:
    from planner.plots import PATH_COLOURS, draw_plan, plt

    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    draw_plan(ax, scenario, wind, {}, f"{scenario.name}: {title}")
    for i, uav in enumerate(scenario.uavs):
        record = monitor.uavs.get(uav.id)
        if record is None:
            continue
        colour = PATH_COLOURS[i % len(PATH_COLOURS)]
        ax.plot(record.planned[:, 0], record.planned[:, 1], "--", color=colour, linewidth=1.0, alpha=0.7)
        if record.trajectory:
            points = np.asarray(record.trajectory)[:, 1:]
            ax.plot(points[:, 0], points[:, 1], "-", color=colour, linewidth=1.8, label=f"UAV {uav.id} ({record.outcome})")
    for ident, track in monitor.obstacles.items():
        points = np.asarray(track)[:, 1:]
        ax.plot(points[:, 0], points[:, 1], ":", color="black", linewidth=1.5, label=f"dynamic obstacle {ident}")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
