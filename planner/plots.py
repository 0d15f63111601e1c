"""Figures in the style of the paper: wind field, obstacles, starts, goals and paths (Figure 3)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.colours import OBSTACLE_COLOUR, WIND_COLOUR_MAP, uav_colour  # noqa: E402,F401 (the figures' scheme)
from planner.scenario import Scenario  # noqa: E402
from planner.world import Circle, Polygon, Raster, Rectangle, region_rectangles  # noqa: E402



def strong_wind_handle(scenario: Scenario) -> mpatches.Patch:
    """A legend entry for the hatching of regions above zeta."""
    return mpatches.Patch(fill=False, edgecolor="black", hatch="xx", label=f"wind above zeta = {scenario.wind.zeta:g} m/s")


def draw_wind(ax, scenario: Scenario, wind: np.ndarray) -> None:
    """Regions coloured by speed; regions above zeta outlined and hatched."""
    params = scenario.wind
    x_min, x_max, y_min, y_max = scenario.bounds
    image = np.asarray(wind).reshape(params.rows, params.cols)
    mesh = ax.imshow(
        image, origin="lower", extent=(x_min, x_max, y_min, y_max), cmap=WIND_COLOUR_MAP,
        vmin=params.w_min, vmax=params.w_max, interpolation="nearest", alpha=0.85,
    )
    for region, rect in enumerate(region_rectangles(scenario.regions)):
        if wind[region] > params.zeta:
            ax.add_patch(mpatches.Rectangle(
                (rect.x_min, rect.y_min), rect.x_max - rect.x_min, rect.y_max - rect.y_min,
                fill=False, edgecolor="black", hatch="xx", linewidth=0.8,
            ))
    ax.figure.colorbar(mesh, ax=ax, fraction=0.046, pad=0.04, label="wind speed (m/s)")


def draw_obstacles(ax, scenario: Scenario) -> None:
    style = dict(facecolor="dimgray", edgecolor="black", alpha=0.9)
    for shape in scenario.obstacles:
        if isinstance(shape, Rectangle):
            ax.add_patch(mpatches.Rectangle((shape.x_min, shape.y_min), shape.x_max - shape.x_min, shape.y_max - shape.y_min, **style))
        elif isinstance(shape, Circle):
            ax.add_patch(mpatches.Circle((shape.x, shape.y), shape.radius, **style))
        elif isinstance(shape, Polygon):
            ax.add_patch(mpatches.Polygon(np.asarray(shape.vertices), closed=True, **style))
        elif isinstance(shape, Raster):
            x0, x1, y0, y1 = shape.bounds
            ax.imshow(np.ma.masked_where(~shape.occupied, shape.occupied), extent=(x0, x1, y0, y1), cmap="gray_r", vmin=0, vmax=1.2, alpha=0.9)


def draw_paths(ax, scenario: Scenario, paths: dict[int, np.ndarray], style: str = "-") -> None:
    for i, uav in enumerate(scenario.uavs):
        colour = uav_colour(i)
        if uav.id in paths:
            points = np.asarray(paths[uav.id])
            ax.plot(points[:, 0], points[:, 1], style, color=colour, linewidth=1.6, label=f"UAV {uav.id}")
        ax.plot(*uav.start, "o", color=colour, markeredgecolor="black", markersize=7)
        ax.plot(*uav.goal, "*", color=colour, markeredgecolor="black", markersize=12)


def draw_plan(ax, scenario: Scenario, wind: np.ndarray, paths: dict[int, np.ndarray], title: str = "") -> None:
    draw_wind(ax, scenario, wind)
    draw_obstacles(ax, scenario)
    draw_paths(ax, scenario, paths)
    x_min, x_max, y_min, y_max = scenario.bounds
    ax.set_xlim(x_min, x_max)
    ax.set_ylim(y_min, y_max)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    if title:
        ax.set_title(title)
    if paths:
        handles, _ = ax.get_legend_handles_labels()
        ax.legend(handles=handles + [strong_wind_handle(scenario)], loc="upper left", fontsize=8, framealpha=0.8)


def save_panels(out: Path, scenario: Scenario, panels: Sequence[tuple[str, np.ndarray, dict[int, np.ndarray]]]) -> Path:
    """One figure with a panel per (title, wind, paths); 4 panels are laid out 2 x 2."""
    count = len(panels)
    cols = 2 if count == 4 else count
    rows = (count + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 5.4 * rows), squeeze=False)
    for ax, (title, wind, paths) in zip(axes.ravel(), panels):
        draw_plan(ax, scenario, wind, paths, title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
