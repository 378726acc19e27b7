"""Where a drive is and whether a tile folder covers it: checked before any work, so that imagery of another
place stops a run with the two places named instead of a run of untracked rows."""

from __future__ import annotations

import math

import numpy as np
from pyproj import Geod

from geoloc.aerial.tiles import TileSource, tile_path, tile_pixel_latlon
from geoloc.geo import EARTH_RADIUS_M, LocalFrame, latlon_to_tile

__all__ = ["route_latlon", "route_bbox_deg", "require_tiles_cover"]


def route_latlon(drive) -> tuple[np.ndarray, np.ndarray]:
    """The WGS84 route of a drive (its ground truth, else its pose measurements).

    Raises:
        ValueError: the drive has no geo anchor, or neither ground truth nor pose measurements.
    """
    where = drive.root or drive.name
    if drive.anchor is None:
        raise ValueError(f"{where}: the drive has no geo anchor; fetch by --bbox S,W,N,E instead")
    if drive.ground_truth is not None and len(drive.ground_truth):
        xy = drive.ground_truth.T_world_body[:, :2, 3]
    elif drive.measurements:
        xy = np.array([m.xy_m for m in drive.measurements])
    else:
        raise ValueError(f"{where}: no ground truth or pose measurements to take the route from; use --bbox S,W,N,E")
    lat, lon = LocalFrame(drive.anchor).to_geo(xy[:, 0], xy[:, 1])
    return np.asarray(lat), np.asarray(lon)


def route_bbox_deg(lat_deg: np.ndarray, lon_deg: np.ndarray, margin_m: float) -> tuple[float, float, float, float]:
    """(south, west, north, east) of a route grown by ``margin_m`` (metres on the sphere of Web Mercator)."""
    dlat = math.degrees(margin_m / EARTH_RADIUS_M)
    dlon = dlat / math.cos(math.radians(float(np.mean(lat_deg))))
    return (float(np.min(lat_deg)) - dlat, float(np.min(lon_deg)) - dlon, float(np.max(lat_deg)) + dlat,
            float(np.max(lon_deg)) + dlon)  # fmt: skip


def require_tiles_cover(tiles: TileSource, drive, max_points: int = 200) -> None:
    """Raises when no tile of the folder lies within one tile of the drive's route (ground truth, pose
    measurements, else its anchor alone).

    Raises:
        ValueError: names the tile folder and where its tiles are, the drive and where it is, and how far apart.
    """
    where = drive.root or drive.name
    if drive.anchor is None:
        raise ValueError(f"{where}: the drive has no geo anchor, so it cannot be placed on aerial imagery")
    try:
        lat, lon = route_latlon(drive)
    except ValueError:
        lat, lon = np.array([drive.anchor.lat_deg]), np.array([drive.anchor.lon_deg])
    step = max(1, len(lat) // max_points)
    lat, lon = lat[::step], lon[::step]
    layout = tiles.layout
    tx, ty = latlon_to_tile(lat, lon, layout.zoom)
    n = layout.tiles_per_axis
    for x, y in {(int(a), int(b)) for a, b in zip(tx, ty, strict=True)}:
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                if 0 <= x + dx < n and 0 <= y + dy < n and tile_path(tiles.directory, layout, x + dx, y + dy).is_file():
                    return
    here = f"the drive {where} is at {lat[0]:.5f}, {lon[0]:.5f} (lat, lon)"
    b = layout.bounds
    if b is None:
        raise ValueError(
            f"{tiles.directory}: no aerial tile near the drive's route; {here}; fetch or import the drive's area "
            "(geoloc tiles fetch --drive DRIVE ...)"
        )
    lat_n, _ = tile_pixel_latlon(layout, b.x_min, b.y_min)
    lat_s, _ = tile_pixel_latlon(layout, b.x_max, b.y_max)
    _, lon_w = tile_pixel_latlon(layout, b.x_min, b.y_min)
    _, lon_e = tile_pixel_latlon(layout, b.x_max, b.y_max)
    clat, clon = (lat_n[0] + lat_s[-1]) / 2, (lon_w[0] + lon_e[-1]) / 2
    area = f"{lat_s[-1]:.5f}..{lat_n[0]:.5f} N, {lon_w[0]:.5f}..{lon_e[-1]:.5f} E"
    km = Geod(ellps="WGS84").inv(clon, clat, float(lon[0]), float(lat[0]))[2] / 1000.0
    raise ValueError(
        f"{tiles.directory}: the aerial tiles cover {area} (zoom {layout.zoom}), but {here}, {km:,.0f} km away: "
        "give the tiles of the drive's area (geoloc tiles fetch --drive DRIVE ..., or geoloc tiles import)"
    )
