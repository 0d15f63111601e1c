"""Local metres (x east, y north) <-> WGS84, from the scenario's geodetic origin (pymap3d).

MAVLink carries positions as latitude and longitude x 1e7; the planner, the vehicles and the
ground station all work in the local frame whose (0, 0) is the scenario's origin.
"""

from __future__ import annotations

import math

from dataclasses import dataclass

import numpy as np
import pymap3d


@dataclass(frozen=True)
class LocalFrame:
    lat0: float
    lon0: float
    alt0: float

    def to_geodetic(self, x: float, y: float, up: float = 0.0) -> tuple[float, float, float]:
        """(lat, lon, alt above the ellipsoid) of local (x east, y north, up)."""
        lat, lon, alt = pymap3d.enu2geodetic(x, y, up, self.lat0, self.lon0, self.alt0)
        return float(lat), float(lon), float(alt)

    def to_geodetic_many(self, x: np.ndarray, y: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``to_geodetic`` for arrays of points in one pymap3d call (its cost is per call, not per point)."""
        lat, lon, alt = pymap3d.enu2geodetic(np.asarray(x, float), np.asarray(y, float), np.asarray(up, float),
                                             self.lat0, self.lon0, self.alt0)
        return np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(alt)

    def to_local(self, lat: float, lon: float, alt: float | None = None) -> tuple[float, float, float]:
        """(x east, y north, up) of a geodetic point; alt defaults to the origin's."""
        e, n, u = pymap3d.geodetic2enu(lat, lon, self.alt0 if alt is None else alt, self.lat0, self.lon0, self.alt0)
        return float(e), float(n), float(u)

    def to_local_many(self, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x east, y north) of arrays of geodetic points at the origin's altitude, in one pymap3d call."""
        lat = np.asarray(lat, float)
        e, n, _ = pymap3d.geodetic2enu(lat, np.asarray(lon, float), np.full_like(lat, self.alt0), self.lat0, self.lon0, self.alt0)
        return np.atleast_1d(e), np.atleast_1d(n)

    def to_int(self, x: float, y: float) -> tuple[int, int]:
        """MAVLink's lat/lon x 1e7 of local (x, y)."""
        lat, lon, _ = self.to_geodetic(x, y)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def to_int_many(self, x: np.ndarray, y: np.ndarray) -> tuple[list[int], list[int]]:
        """``to_int`` for arrays of points, in one pymap3d call."""
        lat, lon, _ = self.to_geodetic_many(x, y, np.zeros(np.shape(x)))
        return np.round(lat * 1e7).astype(np.int64).tolist(), np.round(lon * 1e7).astype(np.int64).tolist()

    def from_int(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        x, y, _ = self.to_local(lat_e7 / 1e7, lon_e7 / 1e7)
        return x, y


def ned_yaw(enu_heading: float) -> float:
    """Yaw clockwise from north (NED, as MAVLink's ATTITUDE), in [-pi, pi), of a heading counter-clockwise from east (ENU)."""
    return (math.pi / 2 - enu_heading + math.pi) % (2 * math.pi) - math.pi


def compass_degrees(enu_heading: float) -> float:
    """The same direction as a compass heading in [0, 360) degrees (GLOBAL_POSITION_INT.hdg, VFR_HUD.heading)."""
    return math.degrees(ned_yaw(enu_heading)) % 360.0
