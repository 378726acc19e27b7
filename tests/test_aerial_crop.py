"""Crops from tile folders: centre to 0.1 px, orientation and scale against an independent geodesic resampling,
anti-aliasing, validity of missing tiles, the LRU cache, crop_local."""

import math

import numpy as np
import pytest
from pyproj import Geod

from geoloc.aerial import TileLayout, TileSource, render_tiles
from geoloc.aerial import tiles as tiles_module
from geoloc.geo import (
    EARTH_RADIUS_M,
    GeoAnchor,
    LocalFrame,
    bearing_deg_to_yaw_rad,
    global_px_to_latlon,
    latlon_to_global_px,
    meters_per_pixel,
)

ZOOM = 19
TS = 256
LAT0, LON0 = 49.0, 8.4
U_REF, V_REF = (float(c) for c in latlon_to_global_px(LAT0, LON0, ZOOM, TS))
S_TILE = float(meters_per_pixel(LAT0, ZOOM, TS))  # ground metres per tile pixel
SPHERE = Geod(a=EARTH_RADIUS_M, b=EARTH_RADIUS_M)  # the sphere of Web Mercator


def make_tiles(tmp_path, texture, radius_tiles=2, keep=lambda x, y: True, fmt="png"):
    """Tiles around (LAT0, LON0) whose grey value is ``texture(U, V)`` of global pixel coordinates."""
    tx, ty = int(U_REF // TS), int(V_REF // TS)
    todo = [
        (x, y)
        for y in range(ty - radius_tiles, ty + radius_tiles + 1)
        for x in range(tx - radius_tiles, tx + radius_tiles + 1)
        if keep(x, y)
    ]

    def render(x, y, lat_deg, lon_deg):
        v, u = np.mgrid[0:TS, 0:TS].astype(np.float64)
        grey = np.clip(np.rint(texture(x * TS + u, y * TS + v)), 0, 255).astype(np.uint8)
        return np.repeat(grey[..., None], 3, axis=2), None

    render_tiles(tmp_path, TileLayout(zoom=ZOOM, format=fmt), render, todo, progress=False)
    return TileSource(tmp_path)


def blob(u0, v0, sigma_px):
    return lambda u, v: 20.0 + 200.0 * np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2.0 * sigma_px**2))


def smooth_texture(u, v):
    return (
        128.0
        + 50.0 * np.sin(2 * np.pi * (u - U_REF) / 37.0 + 0.3)
        + 40.0 * np.cos(2 * np.pi * (0.6 * (u - U_REF) + 0.8 * (v - V_REF)) / 23.0)
        + 25.0 * np.sin(2 * np.pi * (v - V_REF) / 29.0)
    )


def centroid_uv(image):
    w = np.clip(image[..., 0].astype(np.float64) - 20.0, 0.0, None)
    v, u = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    return float((w * u).sum() / w.sum()), float((w * v).sum() / w.sum())


@pytest.mark.parametrize(
    "scale, bearing_deg, size_px",
    [(0.45, 0.0, 96), (0.8, 33.0, 51), (1.0, 90.0, 40), (1.6, 200.0, 41), (2.0, 17.0, 40), (3.3, 301.0, 32)],
)
def test_centre_pixel_is_the_requested_point(tmp_path, scale, bearing_deg, size_px):
    # a marker off the pixel grid; scale = tile pixels per crop pixel (< 1 upsamples, > 1 anti-aliased levels)
    u_b, v_b = U_REF + 0.37, V_REF - 0.21
    tiles = make_tiles(tmp_path, blob(u_b, v_b, sigma_px=4.0), radius_tiles=1)
    lat, lon = (float(c) for c in global_px_to_latlon(u_b, v_b, ZOOM, TS))
    c = tiles.crop(lat, lon, bearing_deg, scale * S_TILE, size_px)
    assert c.image.shape == (size_px, size_px, 3) and c.valid.all()
    u, v = centroid_uv(c.image)
    cu, cv = c.centre_uv
    assert cu == (size_px - 1) / 2
    assert abs(u - cu) < 0.1 and abs(v - cv) < 0.1, (u - cu, v - cv)


@pytest.mark.parametrize("bearing_deg", [0.0, 90.0, 37.0, 231.5])
def test_orientation_and_scale_match_geodesic_resampling(tmp_path, bearing_deg):
    """Each crop pixel must show the texture at the point a spherical geodesic reaches from the centre: distance
    = mpp * pixel offset, azimuth = bearing + the offset's angle clockwise from up."""
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=1)
    mpp = 0.7 * S_TILE
    h, w = 61, 80
    c = tiles.crop(LAT0, LON0, bearing_deg, mpp, (h, w))
    assert c.image.shape == (h, w, 3) and c.valid.all()
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    forward_m = ((h - 1) / 2 - v) * mpp
    right_m = (u - (w - 1) / 2) * mpp
    az_deg = bearing_deg + np.degrees(np.arctan2(right_m, forward_m))
    lon, lat, _ = SPHERE.fwd(
        np.full(u.size, LON0), np.full(u.size, LAT0), az_deg.ravel(), np.hypot(forward_m, right_m).ravel()
    )
    gu, gv = latlon_to_global_px(lat, lon, ZOOM, TS)
    expected = smooth_texture(gu, gv).reshape(h, w)
    err = c.image[..., 0].astype(np.float64) - expected
    assert np.abs(err).mean() < 1.0 and np.abs(err).max() < 4.0, (np.abs(err).mean(), np.abs(err).max())
    # the affine mapping says the same: pixel -> east/north -> the texture
    en = c.uv_to_en(np.stack([u.ravel(), v.ravel()], axis=1))
    np.testing.assert_allclose(en[:, 0], (gu - U_REF) * S_TILE, atol=1e-3 * mpp)
    np.testing.assert_allclose(en[:, 1], -(gv - V_REF) * S_TILE, atol=1e-3 * mpp)
    np.testing.assert_allclose(c.en_to_uv(en), np.stack([u.ravel(), v.ravel()], axis=1), atol=1e-9)


def bilinear(image, u, v):
    """Independent per-pixel bilinear sampling of a (H, W) float image at float coordinates (inside only)."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    return (
        image[v0, u0] * (1 - a) * (1 - b)
        + image[v0, u0 + 1] * a * (1 - b)
        + image[v0 + 1, u0] * (1 - a) * b
        + image[v0 + 1, u0 + 1] * a * b
    )


def test_rotated_crop_matches_rotating_an_unrotated_crop(tmp_path):
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=1)
    mpp, bearing_deg = 0.9 * S_TILE, 53.0
    north_up = tiles.crop(LAT0, LON0, 0.0, mpp, 201)
    rotated = tiles.crop(LAT0, LON0, bearing_deg, mpp, 101)
    # rotated pixel -> forward/right metres -> east/north -> pixel of the north-up crop
    v, u = np.mgrid[0:101, 0:101].astype(np.float64)
    fwd, right = (50.0 - v) * mpp, (u - 50.0) * mpp
    b = math.radians(bearing_deg)
    east, north = fwd * math.sin(b) + right * math.cos(b), fwd * math.cos(b) - right * math.sin(b)
    expected = bilinear(north_up.image[..., 0].astype(np.float64), 100.0 + east / mpp, 100.0 - north / mpp)
    err = np.abs(rotated.image[..., 0] - expected)
    assert err.mean() < 1.0 and err.max() < 5.0, (err.mean(), err.max())


def test_a_wrong_bearing_sense_would_fail(tmp_path):
    """Guard for the test above: the mirrored bearing (counter-clockwise) does not match."""
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=1)
    a = tiles.crop(LAT0, LON0, 53.0, S_TILE, 81)
    b = tiles.crop(LAT0, LON0, -53.0, S_TILE, 81)
    c = tiles.crop(LAT0, LON0, 53.0 + 360.0, S_TILE, 81)
    assert np.abs(a.image.astype(float) - b.image).mean() > 10.0
    np.testing.assert_array_equal(a.image, c.image)


def checkerboard(square_px):
    return lambda u, v: np.where((np.floor(u / square_px) + np.floor(v / square_px)) % 2 == 0, 255.0, 0.0)


@pytest.mark.parametrize("square_px, scale", [(1, 1.7), (1, 6.0), (2, 5.3), (3, 4.7), (4, 13.0)])
def test_downsampling_does_not_alias(tmp_path, square_px, scale):
    tiles = make_tiles(tmp_path, checkerboard(square_px), radius_tiles=2 if scale > 6 else 1)
    c = tiles.crop(LAT0, LON0, 20.0, scale * S_TILE, 48)
    grey = c.image[..., 0].astype(np.float64)
    assert c.valid.all()
    assert abs(grey.mean() - 127.5) < 4.0
    assert grey.std() < 0.06 * 127.5, grey.std()  # the pattern is beyond the crop's Nyquist: it must vanish
    # the same sampling without a prefilter aliases (this is what the anti-aliasing removes)
    v, u = np.mgrid[0:48, 0:48].astype(np.float64)
    b = math.radians(20.0)
    du, dv = (u - 23.5) * scale, (v - 23.5) * scale
    naive = checkerboard(square_px)(
        U_REF + du * math.cos(b) - dv * math.sin(b), V_REF + du * math.sin(b) + dv * math.cos(b)
    )
    assert naive.std() > 60.0


def test_downsampling_keeps_coarse_structure(tmp_path):
    # squares of 16 tile pixels seen at 2.5 tile pixels per crop pixel: still a checkerboard of 6.4 px squares
    tiles = make_tiles(tmp_path, checkerboard(16), radius_tiles=1)
    grey = tiles.crop(LAT0, LON0, 0.0, 2.5 * S_TILE, 64).image[..., 0].astype(np.float64)
    assert grey.std() > 80.0


def test_missing_tiles_give_a_validity_mask(tmp_path):
    tx = int(U_REF // TS)
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=1, keep=lambda x, y: x <= tx)
    mpp = 0.5 * S_TILE
    u_edge = (tx + 1) * TS - 1.0  # centre of the last column of tile pixels with imagery
    lat, lon = (float(c) for c in global_px_to_latlon(u_edge - 10.3, V_REF, ZOOM, TS))
    c = tiles.crop(lat, lon, 0.0, mpp, 64)
    global_u = u_edge - 10.3 + (np.arange(64) - 31.5) * 0.5
    expect = np.broadcast_to(global_u <= u_edge, (64, 64))
    clear = np.broadcast_to(np.abs(global_u - u_edge) > 0.05, (64, 64))
    np.testing.assert_array_equal(c.valid[clear], expect[clear])
    assert 0 < c.valid.mean() < 1
    assert not c.image[~c.valid].any()
    # rotated: invalid exactly where the pixel lies beyond the edge
    r = tiles.crop(lat, lon, 30.0, mpp, 64)
    gu = U_REF + (r.uv_to_en(np.stack(np.meshgrid(np.arange(64), np.arange(64)), -1).reshape(-1, 2))[:, 0] / S_TILE)
    gu = gu.reshape(64, 64) + (u_edge - 10.3 - U_REF)
    sure = np.abs(gu - u_edge) > 0.05
    np.testing.assert_array_equal(r.valid[sure], (gu <= u_edge)[sure])


def test_crop_without_any_tile_is_all_invalid(tmp_path):
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=0)
    c = tiles.crop(LAT0 + 0.01, LON0, 45.0, 0.2, 100)
    assert c.image.shape == (100, 100, 3) and not c.valid.any() and not c.image.any()
    # at the edge of the Web Mercator world: tiles beyond it are missing, no crash
    c = tiles.crop(85.05, 179.9999, 10.0, 5.0, 64)
    assert not c.valid.any()


def test_lru_cache_second_crop_reads_no_file(tmp_path, monkeypatch):
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=1)
    reads = []
    original = tiles_module.read_tile_rgba
    monkeypatch.setattr(tiles_module, "read_tile_rgba", lambda *a: reads.append(a[2:]) or original(*a))
    first = tiles.crop(LAT0, LON0, 45.0, 0.3, 200)
    n_first = len(reads)
    assert n_first >= 2
    second = tiles.crop(LAT0, LON0, 45.0, 0.3, 200)
    assert len(reads) == n_first
    np.testing.assert_array_equal(first.image, second.image)
    assert tiles.cache_info().hits >= n_first
    # a cache too small to hold the crop's tiles reads them again
    small = TileSource(tmp_path, cache_tiles=1)
    small.crop(LAT0, LON0, 45.0, 0.3, 200)
    n_small = len(reads)
    small.crop(LAT0, LON0, 45.0, 0.3, 200)
    assert len(reads) > n_small


def test_only_needed_tiles_are_read(tmp_path, monkeypatch):
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=2)
    reads = []
    original = tiles_module.read_tile_rgba
    monkeypatch.setattr(tiles_module, "read_tile_rgba", lambda *a: reads.append(a[2:]) or original(*a))
    # a small crop in the middle of a tile needs that tile only
    lat, lon = (float(c) for c in global_px_to_latlon((U_REF // TS + 0.5) * TS, (V_REF // TS + 0.5) * TS, ZOOM, TS))
    tiles.crop(lat, lon, 45.0, S_TILE, 64)
    assert reads == [(int(U_REF // TS), int(V_REF // TS))]


def test_crop_local_uses_the_world_pose(tmp_path):
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=1)
    frame = LocalFrame(GeoAnchor(LAT0 + 0.0002, LON0 - 0.0003))
    x_m, y_m = frame.to_local(LAT0, LON0)
    yaw_rad = float(bearing_deg_to_yaw_rad(120.0))
    a = tiles.crop_local(frame, float(x_m), float(y_m), yaw_rad, 0.25, 80)
    b = tiles.crop(LAT0, LON0, 120.0, 0.25, 80)
    assert a.lat_deg == pytest.approx(LAT0, abs=1e-9) and a.bearing_deg == pytest.approx(120.0)
    np.testing.assert_array_equal(a.image, b.image)
    # forward (yaw direction) is up: the body frame mapping puts x forward at -v
    np.testing.assert_allclose(a.A_body_uv @ [39.5, 0.0, 1.0], [39.5 * 0.25, 0.0])


def test_bad_arguments(tmp_path):
    tiles = make_tiles(tmp_path, smooth_texture, radius_tiles=0)
    for kwargs in ({"mpp": 0.0}, {"mpp": float("nan")}, {"size_px": 0}, {"bearing_deg": float("inf")}):
        args = {"lat_deg": LAT0, "lon_deg": LON0, "bearing_deg": 0.0, "mpp": 0.2, "size_px": 32, **kwargs}
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            tiles.crop(**args)
    with pytest.raises(ValueError, match="lat_deg"):
        tiles.crop(89.0, LON0, 0.0, 0.2, 32)
    with pytest.raises(ValueError, match="coarser zoom"):
        tiles.crop(LAT0, LON0, 0.0, 50.0, 2048)
