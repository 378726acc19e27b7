"""Importing georeferenced images into tiles: geometry (against a spherical geodesic), validity of partial tiles,
merging, anti-aliasing, the real MassGIS orthophoto, and the ``geoloc tiles`` commands."""

import math
from pathlib import Path

import numpy as np
import pytest
from pyproj import Geod

from geoloc.aerial import TileSource, import_georeferenced_image, native_zoom, read_layout
from geoloc.aerial.tiles import LAYOUT_FILENAME, mask_path
from geoloc.geo import EARTH_RADIUS_M, meters_per_pixel
from geoloc.io.images import read_image
from runners.cli import main as cli_main

ORTHO = Path(__file__).resolve().parents[2] / "shared" / "data" / "orthophoto"
ORTHO_JPG = ORTHO / "massgis_42.360995_-71.051685_0.5mpp.jpg"
ORTHO_LAT, ORTHO_LON, ORTHO_MPP = 42.360995, -71.051685, 0.5
SPHERE = Geod(a=EARTH_RADIUS_M, b=EARTH_RADIUS_M)
LAT0, LON0 = 49.0, 8.4


def ncc(a, b):
    a = a.astype(np.float64).mean(axis=-1)
    b = b.astype(np.float64).mean(axis=-1)
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / math.sqrt((a * a).sum() * (b * b).sum()))


def smooth_image(h, w, seed=0):
    """Smooth random colour texture (features of about 10 px)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.zeros((h, w, 3))
    for c in range(3):
        for _ in range(6):
            k = rng.uniform(0.2, 0.6, 2) * rng.choice([-1, 1], 2)
            img[..., c] += 20.0 * np.sin(k[0] * u + k[1] * v + rng.uniform(0, 6.3))
    return np.clip(128 + img, 0, 255).astype(np.uint8)


def offset_latlon(lat, lon, bearing_deg, forward_m, right_m):
    """Where a point ``forward_m`` up and ``right_m`` right of an image centre lies (spherical geodesic)."""
    az = bearing_deg + math.degrees(math.atan2(right_m, forward_m))
    lon2, lat2, _ = SPHERE.fwd(lon, lat, az, math.hypot(forward_m, right_m))
    return lat2, lon2


def blob_centroid(image):
    w = np.clip(image[..., 0].astype(np.float64) - 20.0, 0.0, None)
    v, u = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    return float((w * u).sum() / w.sum()), float((w * v).sum() / w.sum())


@pytest.mark.parametrize("bearing_deg, zoom", [(0.0, 19), (30.0, 19), (247.0, 20)])
def test_marker_lands_where_the_georeference_puts_it(tmp_path, bearing_deg, zoom):
    h, w, mpp = 160, 200, 0.3
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    du, dv = 40.0, -25.0  # marker 40 px right of and 25 px above the image centre
    img = 20.0 + 200.0 * np.exp(-((u - (w - 1) / 2 - du) ** 2 + (v - (h - 1) / 2 - dv) ** 2) / (2 * 3.0**2))
    img = np.repeat(img.astype(np.uint8)[..., None], 3, axis=2)
    import_georeferenced_image(img, LAT0, LON0, bearing_deg, mpp, tmp_path, zoom, fmt="png", progress=False)
    lat, lon = offset_latlon(LAT0, LON0, bearing_deg, -dv * mpp, du * mpp)
    c = TileSource(tmp_path).crop(lat, lon, bearing_deg, mpp, 41)
    cu, cv = blob_centroid(c.image)
    assert abs(cu - 20.0) < 0.1 and abs(cv - 20.0) < 0.1, (cu - 20.0, cv - 20.0)


@pytest.mark.parametrize("fmt", ["png", "jpg"])
def test_round_trip_and_partial_tiles(tmp_path, fmt):
    img = smooth_image(120, 150)
    bearing_deg, mpp = 20.0, 0.25
    layout = import_georeferenced_image(img, LAT0, LON0, bearing_deg, mpp, tmp_path, 19, fmt=fmt, progress=False)
    assert read_layout(tmp_path) == layout and layout.format == fmt and layout.bounds is not None
    # a crop 20 px larger on each side: valid inside the image (less the pixel or so that bilinear interpolation,
    # once into the tiles and once out of them, needs beyond the image's edge pixels), invalid outside
    c = TileSource(tmp_path).crop(LAT0, LON0, bearing_deg, mpp, (160, 190))
    inside = np.zeros((160, 190), bool)
    inside[20:140, 20:170] = True
    assert not c.valid[~inside].any() and not c.image[~inside].any()
    assert c.valid[22:138, 22:168].all()
    assert ncc(c.image[22:138, 22:168], img[2:-2, 2:-2]) > 0.98
    n_masks = sum(mask_path(tmp_path, layout, x, y).is_file() for x, y in layout.bounds.tiles())
    assert (n_masks > 0) == (fmt == "jpg")


def test_input_validity_mask_is_kept(tmp_path):
    img = smooth_image(100, 100)
    valid = np.ones((100, 100), bool)
    valid[:, 60:] = False  # right part of the image has no data
    import_georeferenced_image(img, LAT0, LON0, 0.0, 0.3, tmp_path, 19, fmt="png", valid=valid, progress=False)
    c = TileSource(tmp_path).crop(LAT0, LON0, 0.0, 0.3, 100)
    assert c.valid[5:-5, 5:55].all() and not c.valid[:, 61:].any()


def test_two_images_merge_into_one_folder(tmp_path):
    img = smooth_image(100, 160, seed=3)
    mpp = 0.3
    # left and right halves, each georeferenced on its own centre (80 px = 24 m apart along east)
    lat_l, lon_l = offset_latlon(LAT0, LON0, 0.0, 0.0, -40 * mpp)
    lat_r, lon_r = offset_latlon(LAT0, LON0, 0.0, 0.0, 40 * mpp)
    import_georeferenced_image(img[:, :80], lat_l, lon_l, 0.0, mpp, tmp_path, 19, "png", "left", progress=False)
    layout = import_georeferenced_image(img[:, 80:], lat_r, lon_r, 0.0, mpp, tmp_path, 19, "png", "right")
    assert layout.attribution == "left; right"
    c = TileSource(tmp_path).crop(LAT0, LON0, 0.0, mpp, (100, 160))
    assert c.valid[3:-3, 3:77].all() and c.valid[3:-3, 83:-3].all()
    assert c.valid[3:-3, 3:-3].mean() > 0.97  # at most a seam of a pixel or two between the halves
    assert ncc(c.image[c.valid], img[c.valid]) > 0.98
    with pytest.raises(ValueError, match=rf"{LAYOUT_FILENAME}: field 'zoom'"):
        import_georeferenced_image(img, LAT0, LON0, 0.0, mpp, tmp_path, 18, "png", progress=False)


def test_import_to_coarser_tiles_is_anti_aliased(tmp_path):
    v, u = np.mgrid[0:400, 0:400]
    board = np.where((u + v) % 2 == 0, 255, 0).astype(np.uint8)
    mpp = meters_per_pixel(LAT0, 19) / 3.3  # 3.3 image pixels per tile pixel
    import_georeferenced_image(board, LAT0, LON0, 10.0, mpp, tmp_path, 19, fmt="png", progress=False)
    c = TileSource(tmp_path).crop(LAT0, LON0, 0.0, meters_per_pixel(LAT0, 19), 80)
    grey = c.image[c.valid][:, 0].astype(np.float64)
    assert abs(grey.mean() - 127.5) < 3.0 and grey.std() < 6.0


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        import_georeferenced_image(np.zeros((10, 10, 3)), LAT0, LON0, 0.0, 0.3, tmp_path, 19)
    with pytest.raises(ValueError, match="mpp"):
        import_georeferenced_image(np.zeros((10, 10, 3), np.uint8), LAT0, LON0, 0.0, -1.0, tmp_path, 19)
    with pytest.raises(ValueError, match="format"):
        import_georeferenced_image(np.zeros((10, 10, 3), np.uint8), LAT0, LON0, 0.0, 0.3, tmp_path, 19, fmt="tif")


def test_native_zoom():
    z = native_zoom(ORTHO_LAT, ORTHO_MPP)
    assert meters_per_pixel(ORTHO_LAT, z) <= ORTHO_MPP < meters_per_pixel(ORTHO_LAT, z - 1)


def _ortho():
    if not ORTHO_JPG.is_file():
        pytest.skip(f"{ORTHO_JPG} not available (../shared/data is absent)")
    return read_image(ORTHO_JPG)


@pytest.mark.parametrize("zoom", [18, 19])
def test_real_orthophoto_round_trip(tmp_path, zoom):
    img = _ortho()
    layout = import_georeferenced_image(img, ORTHO_LAT, ORTHO_LON, 0.0, ORTHO_MPP, tmp_path, zoom, "jpg", "MassGIS")
    assert layout.attribution == "MassGIS"
    tiles = TileSource(tmp_path)
    c = tiles.crop(ORTHO_LAT, ORTHO_LON, 0.0, ORTHO_MPP, 512)
    assert c.valid[8:-8, 8:-8].all()
    assert ncc(c.image[32:-32, 32:-32], img[32:-32, 32:-32]) > 0.9
    # facing east: east (the image's right) is up
    east_up = tiles.crop(ORTHO_LAT, ORTHO_LON, 90.0, ORTHO_MPP, 512)
    assert ncc(east_up.image[32:-32, 32:-32], np.rot90(img)[32:-32, 32:-32]) > 0.9
    # a shifted crop is the shifted image: 40 m north = 80 px up
    lat, lon = offset_latlon(ORTHO_LAT, ORTHO_LON, 0.0, 40.0, 0.0)
    north = tiles.crop(lat, lon, 0.0, ORTHO_MPP, (256, 256))
    assert ncc(north.image, img[48:304, 128:384]) > 0.9
    assert ncc(north.image, img[128:384, 128:384]) < 0.5


def test_cli_import_and_crop(tmp_path):
    img = _ortho()
    out = tmp_path / "tiles"
    args = ["tiles", "import", str(ORTHO_JPG), "--lat", str(ORTHO_LAT), "--lon", str(ORTHO_LON)]
    assert cli_main([*args, "--bearing-deg", "0", "--mpp", "0.5", "--zoom", "18", "--out", str(out)]) == 0
    png = tmp_path / "crop.png"
    args = ["tiles", "crop", str(out), "--lat", str(ORTHO_LAT), "--lon", str(ORTHO_LON), "--bearing-deg", "0"]
    assert cli_main([*args, "--mpp", "0.5", "--size-px", "300", "--out", str(png)]) == 0
    crop = read_image(png)
    assert crop.shape == (300, 300, 3)
    assert ncc(crop[20:-20, 20:-20], img[126:386, 126:386]) > 0.9
    assert cli_main(["tiles", "crop", str(tmp_path / "nothing"), "--lat", "0", "--lon", "0", "--out", str(png)]) == 1
    # --out that is a folder (crop) or a file (import): an error, no traceback
    assert (
        cli_main(["tiles", "crop", str(out), "--lat", str(ORTHO_LAT), "--lon", str(ORTHO_LON), "--out", str(out)]) == 1
    )
    args = ["tiles", "import", str(ORTHO_JPG), "--lat", str(ORTHO_LAT), "--lon", str(ORTHO_LON), "--zoom", "18"]
    assert cli_main([*args, "--out", str(png)]) == 1
    assert read_image(png).shape == (300, 300, 3)  # untouched
