"""One colour scheme for every picture of a flight: the summary PNG and the live map.

Each UAV keeps its scenario index's colour; none is a blue or a cyan, so a UAV never disappears in
the wind's blues. Obstacles are black, strong wind is hatched (PNG) or outlined red (map).
"""

from __future__ import annotations

WIND_COLOUR_MAP = "Blues"  # matplotlib's; the map samples the same map (``wind_palette``)
UAV_COLOURS = ("#d62728", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#7f7f7f")
OBSTACLE_COLOUR = "black"
STRONG_WIND_COLOUR = "#b2182b"  # the outline of a region above zeta on the map


def uav_colour(index: int) -> str:
    """The colour of the scenario's index-th UAV, in every picture."""
    return UAV_COLOURS[index % len(UAV_COLOURS)]


def wind_palette(count: int = 256) -> list[str]:
    """``WIND_COLOUR_MAP`` as `count` hex colours, low speed first."""
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    cmap = colormaps[WIND_COLOUR_MAP]
    return [to_hex(cmap(i / (count - 1))) for i in range(count)]
