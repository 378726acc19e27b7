import numpy as np
import pytest
from pyproj import Geod

from geoloc.geo import (
    GeoAnchor,
    LocalFrame,
    bearing_deg_to_yaw_rad,
    global_px_to_latlon,
    latlon_to_global_px,
    latlon_to_tile,
    meters_per_pixel,
    tile_to_latlon,
    yaw_rad_to_bearing_deg,
)

GEOD = Geod(ellps="WGS84")
ANCHOR = GeoAnchor(49.0, 8.4)


def test_round_trip_1e9_deg():
    frame = LocalFrame(ANCHOR)
    rng = np.random.default_rng(0)
    lat = 49.0 + rng.uniform(-0.1, 0.1, 1000)
    lon = 8.4 + rng.uniform(-0.1, 0.1, 1000)
    e, n = frame.to_local(lat, lon)
    lat2, lon2 = frame.to_geo(e, n)
    assert np.max(np.abs(lat2 - lat)) < 1e-9
    assert np.max(np.abs(lon2 - lon)) < 1e-9
    e0, n0 = frame.to_local(49.0, 8.4)
    assert abs(e0) < 1e-6 and abs(n0) < 1e-6


@pytest.mark.parametrize(("dist_m", "max_rel_err"), [(1000.0, 0.0025), (10000.0, 0.0025)])
def test_distortion_against_geodesic(dist_m, max_rel_err):
    frame = LocalFrame(ANCHOR)
    az = np.arange(0.0, 360.0, 15.0)
    lon, lat, _ = GEOD.fwd(
        np.full_like(az, ANCHOR.lon_deg), np.full_like(az, ANCHOR.lat_deg), az, np.full_like(az, dist_m)
    )
    e, n = frame.to_local(lat, lon)
    rel = np.abs(np.hypot(e, n) - dist_m) / dist_m
    assert rel.max() < max_rel_err
    # directions are preserved to better than 0.3 deg (Web Mercator is conformal on the sphere)
    bearing = np.degrees(np.arctan2(e, n)) % 360.0
    d = (bearing - az + 180.0) % 360.0 - 180.0
    assert np.abs(d).max() < 0.3


def test_yaw_bearing():
    assert yaw_rad_to_bearing_deg(0.0) == pytest.approx(90.0)  # east
    assert yaw_rad_to_bearing_deg(np.pi / 2) == pytest.approx(0.0)  # north
    assert yaw_rad_to_bearing_deg(-np.pi / 2) == pytest.approx(180.0)  # south
    yaw = np.linspace(-np.pi, np.pi - 1e-6, 50)
    assert np.allclose(bearing_deg_to_yaw_rad(yaw_rad_to_bearing_deg(yaw)), yaw, atol=1e-12)


def test_tiles():
    tx, ty = latlon_to_tile(49.0, 8.4, 19)
    lat, lon = tile_to_latlon(tx, ty, 19)
    assert abs(lat - 49.0) < 1e-10 and abs(lon - 8.4) < 1e-10
    # tile (0, 0) at zoom 0 spans the world; its north-west corner is (85.05, -180)
    lat0, lon0 = tile_to_latlon(0, 0, 0)
    assert lon0 == pytest.approx(-180.0) and lat0 == pytest.approx(85.0511287798, abs=1e-8)
    u, v = latlon_to_global_px(49.0, 8.4, 18)
    assert np.allclose(global_px_to_latlon(u, v, 18), (49.0, 8.4), atol=1e-10)
    # metres per pixel: equator zoom 0 = circumference / 256
    assert meters_per_pixel(0.0, 0) == pytest.approx(156543.03392804097)
    assert meters_per_pixel(49.0, 19) == pytest.approx(0.19585, rel=1e-3)


def test_anchor_validation():
    with pytest.raises(ValueError, match="lat_deg"):
        GeoAnchor(float("nan"), 8.4)
