"""The flight report: JSON per UAV and the sum of flight times J, and a picture like Figures 6 to 8.

``report.json`` is strict JSON (RFC 8259): no NaN or Infinity, a measure that has no value (no
neighbour ever seen, no flight time) is null. Separation is the gap between two discs (centre
distance minus both radii); clearance is the gap between a UAV's disc and a static obstacle or a
region of wind above zeta. Event times are flight time, as in the table.
"""

from __future__ import annotations

import collections
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gcs.monitor import Monitor
from planner.geometry import polyline_length
from planner.scenario import Scenario
from utm_protocol.ports import network_of, system_id_of

DEFINITIONS = {
    "separation": "gap between two discs: centre distance minus both radii (m; negative = overlap)",
    "clearance": "gap between a UAV's disc and a static obstacle or a region of wind above zeta (m)",
    "flight_time_s": "simulated seconds from the first state heard after the missions started",
}


def _finite(value: float | None, digits: int = 3) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), digits)


def strict(value: Any) -> Any:
    """A copy of a JSON-able value with every non-finite float replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    return value


def report(monitor: Monitor, scenario: Scenario, planning: dict) -> dict:
    uavs = []
    for uav_id, r in sorted(monitor.uavs.items()):
        uavs.append({
            "id": uav_id,
            "mavlink": {"network": network_of(uav_id), "system_id": system_id_of(uav_id)},
            "outcome": r.outcome,
            "crash_reason": r.crash_reason,
            "flight_time_s": _finite(r.flight_time),
            "planned_length_m": round(polyline_length(r.planned), 3),
            "flown_length_m": round(r.flown_length(), 3),
            "min_separation_to_uavs_m": _finite(r.min_separation_uav),
            "min_separation_to_dynamic_obstacles_m": _finite(r.min_separation_obstacle),
            "min_clearance_to_static_obstacles_m": _finite(r.min_clearance_static),
            "min_clearance_to_strong_wind_m": _finite(r.min_clearance_strong_wind),
            "separation_violations": r.separation_violations,
            "max_cross_track_m": round(r.max_cross_track, 3),
            "mean_cross_track_m": round(r.cross_track_sum / r.cross_track_count, 3) if r.cross_track_count else None,
            "entered_strong_wind": r.entered_strong_wind,
            "avoider_filter_override_pct": _finite(r.filter_override_pct, 1),
            "replans": r.replans,
            "hold_time_s": round(monitor.hold_seconds(uav_id), 2),
        })
    times = [u["flight_time_s"] for u in uavs]
    return {
        "scenario": scenario.name,
        "interrupted": monitor.interrupted,
        "uavs": uavs,
        "J_total_flight_time_s": round(sum(times), 3) if all(t is not None for t in times) else None,
        "all_reached": all(u["outcome"] == "completed" for u in uavs),
        "events": monitor.events,
        "events_not_listed": dict(monitor.events_beyond),  # past the first MAX_EVENTS, counted by kind
        "planning": planning,
        "definitions": DEFINITIONS,
    }


LEGEND_UAVS = 20  # more UAVs than this: the legend counts outcomes instead of naming each UAV
TIMELINE_STEP_S = 0.5  # a dynamic obstacle's track in the timeline: one point per this many flight seconds


def timeline(monitor: Monitor) -> dict:
    """What a replay needs beyond the telemetry logs (``gcs replay``): the vehicles' clock at flight
    time 0 (a tlog's ``time_boot_ms`` / 1000 minus it is flight time), the wind snapshots, each UAV's
    activities and plans as they changed, and the dynamic obstacles' tracks. Times are flight time."""
    began = monitor.began if monitor.began is not None else 0.0
    obstacles = {}
    for ident, track in monitor.obstacles.items():
        kept, last = [], -math.inf
        for t, x, y in track:
            if t - last >= TIMELINE_STEP_S:
                kept.append([round(t - began, 2), round(x, 2), round(y, 2)])
                last = t
        obstacles[str(ident)] = kept
    return {
        "flight_start_vehicle_s": began,
        "flight_end_s": round(monitor.flight_time(), 2),
        "winds": [{"t": round(t, 2), "speeds": np.round(speeds, 3).tolist()} for t, speeds in monitor.flight_winds()],
        "uavs": {str(uav_id): {"activity": [[t, a] for t, a in r.status_log],
                               "plans": [{"t": t, "waypoints": np.round(np.asarray(w), 2).tolist()} for t, w in r.plan_log]}
                 for uav_id, r in sorted(monitor.uavs.items())},
        "obstacles": obstacles,
    }


def write_report(out: Path, data: dict) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(strict(data), indent=2, allow_nan=False))
    return out


def trajectory_figure(out: Path, monitor: Monitor, scenario: Scenario, wind: np.ndarray,
                      title: str = "flown trajectories (planned dashed)") -> Path:
    from planner.plots import OBSTACLE_COLOUR, draw_plan, plt, strong_wind_handle, uav_colour

    fig, ax = plt.subplots(figsize=(9.5, 6.5))
    draw_plan(ax, scenario, wind, {}, f"{scenario.name}: {title}")
    handles = []
    for ident, track in monitor.obstacles.items():  # under the UAVs, so that a UAV's line shows through
        points = np.asarray(track)[:, 1:]
        handles += ax.plot(points[:, 0], points[:, 1], "-", color=OBSTACLE_COLOUR, linewidth=4.0, alpha=0.35, zorder=3,
                           label=f"dynamic obstacle {ident}")
        handles += ax.plot(*points[0], "s", color=OBSTACLE_COLOUR, markerfacecolor="white", markersize=6, zorder=8,
                           label=f"obstacle {ident} start")
        handles += ax.plot(*points[-1], "X", color=OBSTACLE_COLOUR, markeredgecolor="white", markersize=8, zorder=8,
                           label=f"obstacle {ident} end")
    superseded = False
    for i, uav in enumerate(scenario.uavs):
        record = monitor.uavs.get(uav.id)
        if record is None:
            continue
        colour = uav_colour(i)
        for old in record.superseded:
            ax.plot(old[:, 0], old[:, 1], ":", color=colour, linewidth=1.0, alpha=0.6, zorder=5)
            superseded = True
        ax.plot(record.planned[:, 0], record.planned[:, 1], "--", color=colour, linewidth=1.0, alpha=0.8, zorder=5)
        if record.trajectory:
            points = np.asarray(record.trajectory)[:, 1:]
            drawn = ax.plot(points[:, 0], points[:, 1], "-", color=colour, linewidth=1.6, zorder=6, label=f"UAV {uav.id} ({record.outcome})")
            handles += drawn if len(scenario.uavs) <= LEGEND_UAVS else []
            if record.outcome == "crashed":
                handles += ax.plot(*points[-1], "X", color=colour, markeredgecolor="black", markersize=11, zorder=9,
                                   label=f"UAV {uav.id} crashed: {record.crash_reason}"[:60])
    if len(scenario.uavs) > LEGEND_UAVS:
        outcomes = collections.Counter(r.outcome for r in monitor.uavs.values())
        handles += ax.plot([], [], "-", color="grey", linewidth=1.6,
                           label=f"{len(monitor.uavs)} UAVs flown: " + ", ".join(f"{n} {o}" for o, n in sorted(outcomes.items())))
    handles += ax.plot([], [], "--", color="grey", linewidth=1.0, label="planned path" + (" (last)" if superseded else ""))
    if superseded:
        handles += ax.plot([], [], ":", color="grey", linewidth=1.0, label="superseded plan (replanned in flight)")
    handles += ax.plot([], [], "o", color="grey", markeredgecolor="black", label="UAV start")
    handles += ax.plot([], [], "*", color="grey", markeredgecolor="black", markersize=10, label="UAV goal")
    handles.append(strong_wind_handle(scenario))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.2, 1.0), fontsize=8, framealpha=0.9, borderaxespad=0.0)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
