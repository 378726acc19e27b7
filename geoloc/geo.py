"""Geography: latitude/longitude <-> local metric frame, yaw <-> bearing, Web Mercator tile math.

The local ``world`` frame is east-north-up, anchored at a reference latitude/longitude. East and north are Web
Mercator (EPSG:3857, through pyproj) coordinates relative to the anchor, multiplied by ``cos(lat_ref)``: the
"scaled spherical Mercator" of the KITTI devkit and of the paper. The scale factor of Web Mercator at latitude
``lat`` is ``1/cos(lat)``; scaling by ``cos(lat_ref)`` makes distances metric at the anchor's latitude, and the
relative scale error at a point is ``cos(lat_ref)/cos(lat) - 1`` (north-south offsets), plus the spherical-vs-
ellipsoid difference of Web Mercator (at most about 0.7 % in the north-south direction, see below).

Validity (measured against the WGS84 geodesic, pyproj.Geod, tested in tests/test_geo.py): at 49 deg N the
distance from the anchor is off by at most 0.19 % (1.9 m) at 1 km and 0.20 % (20 m) at 10 km, in any direction;
directions are kept to better than 0.3 deg. The error is almost a uniform scale (Web Mercator is conformal on the
sphere, not on the ellipsoid, and the cos(lat_ref) scale is exact only at the anchor's latitude), so it cancels
when the orthophoto and the vehicle pass through the same projection, which is how geoloc uses it. Keep a drive
within about 10 km of its anchor; beyond that, re-anchor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pyproj import Transformer

from geoloc.geometry import wrap_angle_rad

__all__ = [
    "EARTH_RADIUS_M",
    "GeoAnchor",
    "LocalFrame",
    "yaw_rad_to_bearing_deg",
    "bearing_deg_to_yaw_rad",
    "mercator_from_latlon",
    "latlon_from_mercator",
    "latlon_to_tile",
    "tile_to_latlon",
    "latlon_to_global_px",
    "global_px_to_latlon",
    "meters_per_pixel",
]

#: Radius of the Web Mercator sphere (EPSG:3857), metres.
EARTH_RADIUS_M = 6378137.0
_HALF_CIRCUMFERENCE_M = math.pi * EARTH_RADIUS_M


def yaw_rad_to_bearing_deg(yaw_rad):
    """The one conversion from yaw to geographic bearing.

    Yaw: angle of the body x axis in the world frame, east = 0, counter-clockwise, radians.
    Bearing: clockwise from north, degrees in [0, 360).
    """
    return np.mod(90.0 - np.degrees(yaw_rad), 360.0)


def bearing_deg_to_yaw_rad(bearing_deg):
    """Inverse of :func:`yaw_rad_to_bearing_deg`; returns yaw wrapped to [-pi, pi)."""
    yaw = np.radians(90.0 - np.asarray(bearing_deg, dtype=np.float64))
    return wrap_angle_rad(yaw)


@dataclass(frozen=True)
class GeoAnchor:
    """The reference point of a local ``world`` frame.

    Attributes:
        lat_deg: latitude, WGS84 degrees (float64).
        lon_deg: longitude, WGS84 degrees (float64).
        alt_m: altitude of the frame origin, metres (informational; z is relative to it).
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.lat_deg) and -85.05 < self.lat_deg < 85.05):
            raise ValueError(f"GeoAnchor.lat_deg={self.lat_deg!r}: must be finite and within Web Mercator's range")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"GeoAnchor.lon_deg={self.lon_deg!r}: must be finite and in [-180, 180]")


_TO_3857 = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
_FROM_3857 = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)


def mercator_from_latlon(lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
    """Web Mercator (EPSG:3857) x, y in metres from latitude/longitude in degrees (pyproj)."""
    x, y = _TO_3857.transform(np.asarray(lon_deg, np.float64), np.asarray(lat_deg, np.float64))
    return np.asarray(x), np.asarray(y)


def latlon_from_mercator(x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
    """Latitude/longitude in degrees from Web Mercator (EPSG:3857) x, y in metres (pyproj)."""
    lon, lat = _FROM_3857.transform(np.asarray(x_m, np.float64), np.asarray(y_m, np.float64))
    return np.asarray(lat), np.asarray(lon)


@dataclass(frozen=True)
class LocalFrame:
    """A local metric east-north frame anchored at ``anchor`` (scaled Web Mercator, see module docstring)."""

    anchor: GeoAnchor

    @cached_property
    def scale(self) -> float:
        """Metres of the local frame per Web Mercator metre: cos(reference latitude)."""
        return math.cos(math.radians(self.anchor.lat_deg))

    @cached_property
    def _origin_mercator_m(self) -> tuple[float, float]:
        x, y = mercator_from_latlon(self.anchor.lat_deg, self.anchor.lon_deg)
        return float(x), float(y)

    def to_local(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """East and north in metres of the local frame from latitude/longitude in degrees."""
        x, y = mercator_from_latlon(lat_deg, lon_deg)
        x0, y0 = self._origin_mercator_m
        return (x - x0) * self.scale, (y - y0) * self.scale

    def to_geo(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """Latitude and longitude in degrees (float64) from east and north in metres of the local frame."""
        x0, y0 = self._origin_mercator_m
        return latlon_from_mercator(
            np.asarray(east_m, np.float64) / self.scale + x0, np.asarray(north_m, np.float64) / self.scale + y0
        )


# ---- Web Mercator tiles (XYZ / slippy map): tile (0, 0) is the north-west corner, y grows southwards ----


def latlon_to_tile(lat_deg, lon_deg, zoom: int) -> tuple[np.ndarray, np.ndarray]:
    """Fractional tile coordinates (x east, y south) at ``zoom``; ``floor`` gives the tile index."""
    x_m, y_m = mercator_from_latlon(lat_deg, lon_deg)
    n = 2.0**zoom
    return (x_m / _HALF_CIRCUMFERENCE_M + 1.0) * 0.5 * n, (1.0 - y_m / _HALF_CIRCUMFERENCE_M) * 0.5 * n


def tile_to_latlon(tile_x, tile_y, zoom: int) -> tuple[np.ndarray, np.ndarray]:
    """Latitude/longitude of fractional tile coordinates (integers give a tile's north-west corner)."""
    n = 2.0**zoom
    x_m = (np.asarray(tile_x, np.float64) / n * 2.0 - 1.0) * _HALF_CIRCUMFERENCE_M
    y_m = (1.0 - np.asarray(tile_y, np.float64) / n * 2.0) * _HALF_CIRCUMFERENCE_M
    return latlon_from_mercator(x_m, y_m)


def latlon_to_global_px(lat_deg, lon_deg, zoom: int, tile_size_px: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Global pixel coordinates (u east, v south) at ``zoom``.

    Pixel convention: integer coordinates are pixel centres, so the centre of the north-west pixel of tile
    (0, 0) is (0, 0) and that tile covers [-0.5, tile_size_px - 0.5) in u and v.
    """
    tx, ty = latlon_to_tile(lat_deg, lon_deg, zoom)
    return tx * tile_size_px - 0.5, ty * tile_size_px - 0.5


def global_px_to_latlon(u_px, v_px, zoom: int, tile_size_px: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`latlon_to_global_px`."""
    return tile_to_latlon(
        (np.asarray(u_px, np.float64) + 0.5) / tile_size_px, (np.asarray(v_px, np.float64) + 0.5) / tile_size_px, zoom
    )


def meters_per_pixel(lat_deg, zoom: int, tile_size_px: int = 256):
    """Ground metres per pixel of Web Mercator tiles at ``lat_deg`` and ``zoom`` (true scale at that latitude)."""
    return 2.0 * _HALF_CIRCUMFERENCE_M * np.cos(np.radians(lat_deg)) / (tile_size_px * 2.0**zoom)
