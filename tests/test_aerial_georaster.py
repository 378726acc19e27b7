"""Orthophotos as delivered: GeoTIFFs in several CRSs and images with world files, imported into tile folders and
checked at known points against pyproj."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from pyproj import CRS, Geod, Transformer

from geoloc.aerial import TileSource, import_georeferenced_image, import_orthophotos, read_georaster, read_layout
from geoloc.aerial.georaster import world_file_of
from runners.cli import main as cli_main

rasterio = pytest.importorskip("rasterio")
from rasterio.enums import ColorInterp  # noqa: E402
from rasterio.transform import Affine  # noqa: E402

KARLSRUHE = (49.0069, 8.4037)
BOSTON = (42.360995, -71.051685)
# (crs, centre, pixel size in CRS units): Web Mercator (units shrink by cos(lat) on the ground), UTM 32N,
# ETRS89 / UTM 32N (Karlsruhe's orthophotos), NAD83 / Massachusetts Mainland (MassGIS's)
CASES = [
    ("EPSG:3857", KARLSRUHE, 0.45),
    ("EPSG:32632", KARLSRUHE, 0.3),
    ("EPSG:25832", KARLSRUHE, 0.3),
    ("EPSG:26986", BOSTON, 0.3),
]
MARKERS_UV = [(40, 50), (150, 30), (100, 100), (60, 160), (170, 170)]  # (u, v) pixel centres
SIZE = 200
ORTHO = (
    Path(__file__).resolve().parents[2] / "shared" / "data" / "orthophoto" / "massgis_42.360995_-71.051685_0.5mpp.jpg"
)


def _marker_image() -> np.ndarray:
    """Dark texture with bright 3x3 markers centred on MARKERS_UV."""
    rng = np.random.default_rng(0)
    img = rng.integers(20, 60, (SIZE, SIZE, 3), dtype=np.uint8)
    for u, v in MARKERS_UV:
        img[v - 1 : v + 2, u - 1 : u + 2] = 250
    return img


def _origin(crs: str, centre: tuple[float, float], px: float) -> tuple[float, float]:
    """CRS coordinates of the top-left corner of the image that centres on ``centre``."""
    x, y = Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(centre[1], centre[0])
    return x - px * SIZE / 2, y + px * SIZE / 2


def _write_geotiff(path: Path, img: np.ndarray, crs: str, x0: float, y0: float, px: float, **extra) -> None:
    bands = np.moveaxis(img, -1, 0)
    with rasterio.open(path, "w", driver="GTiff", width=img.shape[1], height=img.shape[0], count=bands.shape[0],
                       dtype="uint8", crs=crs, transform=Affine(px, 0, x0, 0, -px, y0), **extra) as ds:  # fmt: skip
        ds.write(bands)
        if bands.shape[0] == 4:
            ds.colorinterp = [ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha]


def _marker_latlon(crs: str, x0: float, y0: float, px: float, u: float, v: float) -> tuple[float, float]:
    lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(
        x0 + (u + 0.5) * px, y0 - (v + 0.5) * px
    )
    return lat, lon


def _centroid_offset_m(tiles: TileSource, lat: float, lon: float, mpp: float) -> float:
    """Distance of the brightest blob's centroid from the centre of a north-up crop at (lat, lon), metres."""
    c = tiles.crop(lat, lon, 0.0, mpp, 15)
    g = c.image.astype(np.float64).mean(axis=2)
    w = np.clip(g - 120.0, 0.0, None) * c.valid
    assert w.sum() > 0, "marker not found in the tiles"
    vv, uu = np.mgrid[0:15, 0:15]
    return float(np.hypot((w * uu).sum() / w.sum() - 7, (w * vv).sum() / w.sum() - 7) * mpp)


@pytest.mark.parametrize("crs,centre,px", CASES, ids=[c[0] for c in CASES])
def test_geotiff_markers_land_where_pyproj_puts_them(tmp_path, crs, centre, px):
    x0, y0 = _origin(crs, centre, px)
    _write_geotiff(tmp_path / "ortho.tif", _marker_image(), crs, x0, y0, px)
    raster = read_georaster(tmp_path / "ortho.tif")
    assert raster.crs == CRS.from_user_input(crs)
    layout = import_orthophotos([tmp_path / "ortho.tif"], tmp_path / "tiles", fmt="png", progress=False)
    assert read_layout(tmp_path / "tiles") == layout
    mpp = raster.ground_mpp()
    assert layout.ground_mpp(centre[0]) <= mpp  # native zoom keeps the detail
    tiles = TileSource(tmp_path / "tiles")
    for u, v in MARKERS_UV:
        lat, lon = _marker_latlon(crs, x0, y0, px, u, v)
        assert _centroid_offset_m(tiles, lat, lon, mpp) < 0.25 * mpp, (u, v)


def test_world_file_matches_the_geotiff(tmp_path):
    crs, centre, px = CASES[2]
    x0, y0 = _origin(crs, centre, px)
    img = _marker_image()
    _write_geotiff(tmp_path / "a.tif", img, crs, x0, y0, px)
    cv2.imwrite(str(tmp_path / "b.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    # ESRI world file: A, D, B, E, then C, F at the top-left pixel's centre
    (tmp_path / "b.pgw").write_text(f"{px}\n0\n0\n{-px}\n{x0 + px / 2}\n{y0 - px / 2}\n")
    (tmp_path / "b.prj").write_text(CRS.from_user_input(crs).to_wkt("WKT1_ESRI"))
    assert world_file_of(tmp_path / "b.png") == tmp_path / "b.pgw"
    a, b = read_georaster(tmp_path / "a.tif"), read_georaster(tmp_path / "b.png")
    np.testing.assert_allclose(a.A_crs_px, b.A_crs_px, atol=1e-6)
    assert a.crs.equals(b.crs, ignore_axis_order=True)
    la = import_orthophotos([tmp_path / "a.tif"], tmp_path / "ta", fmt="png", progress=False)
    lb = import_orthophotos([tmp_path / "b.png"], tmp_path / "tb", fmt="png", progress=False)
    assert la == lb
    for x, y in la.bounds.tiles():
        ta, tb = (
            cv2.imread(str(d / str(la.zoom) / str(x) / f"{y}.png"), -1) for d in (tmp_path / "ta", tmp_path / "tb")
        )
        np.testing.assert_array_equal(ta, tb)


def test_nodata_and_alpha_are_invalid(tmp_path):
    crs, centre, px = CASES[1]
    x0, y0 = _origin(crs, centre, px)
    img = _marker_image()
    img[:, :100] = 0  # the west half: nodata 0
    _write_geotiff(tmp_path / "nodata.tif", img, crs, x0, y0, px, nodata=0)
    rgba = np.dstack([_marker_image(), np.where(np.arange(SIZE)[None, :] < 100, 0, 255).repeat(SIZE, 0)]).astype(
        np.uint8
    )
    _write_geotiff(tmp_path / "alpha.tif", rgba, crs, x0, y0, px)
    for name in ("nodata", "alpha"):
        r = read_georaster(tmp_path / f"{name}.tif")
        assert not r.valid[:, :100].any() and r.valid[:, 101:].all(), name
        import_orthophotos([tmp_path / f"{name}.tif"], tmp_path / name, fmt="png", progress=False)
        tiles = TileSource(tmp_path / name)
        west = _marker_latlon(crs, x0, y0, px, 40, 100)
        east = _marker_latlon(crs, x0, y0, px, 160, 100)
        assert not tiles.crop(*west, 0.0, 0.3, 11).valid.any(), name
        assert tiles.crop(*east, 0.0, 0.3, 11).valid.all(), name


def test_two_files_make_a_mosaic(tmp_path):
    crs, centre, px = CASES[2]
    x0, y0 = _origin(crs, centre, px)
    img = _marker_image()
    _write_geotiff(tmp_path / "w.tif", img[:, :110], crs, x0, y0, px)
    _write_geotiff(tmp_path / "e.tif", img[:, 100:], crs, x0 + 100 * px, y0, px)
    import_orthophotos([tmp_path / "w.tif", tmp_path / "e.tif"], tmp_path / "m", fmt="png", progress=False)
    tiles = TileSource(tmp_path / "m")
    for u, v in MARKERS_UV:
        lat, lon = _marker_latlon(crs, x0, y0, px, u, v)
        assert _centroid_offset_m(tiles, lat, lon, 0.3) < 0.1, (u, v)


def test_bad_georeference_is_named(tmp_path):
    img = _marker_image()
    cv2.imwrite(str(tmp_path / "p.jpg"), img)
    (tmp_path / "p.jgw").write_text("0.5\n0\n0\n-0.5\n1000\n")
    with pytest.raises(ValueError, match=r"p\.jgw.*6 numbers"):
        read_georaster(tmp_path / "p.jpg")
    (tmp_path / "p.jgw").write_text("0.5\n0\n0\nminus\n1000\n2000\n")
    with pytest.raises(ValueError, match=r"p\.jgw: line 4 \(E"):
        read_georaster(tmp_path / "p.jpg")
    (tmp_path / "p.jgw").write_text("0.5\n0\n0\n-0.5\n1000\n2000\n")
    with pytest.raises(ValueError, match=r"p\.jpg.*no p\.prj.*--crs"):
        read_georaster(tmp_path / "p.jpg")
    assert read_georaster(tmp_path / "p.jpg", crs="EPSG:25832").crs == CRS.from_epsg(25832)
    with pytest.raises(ValueError, match="cannot read the CRS"):
        read_georaster(tmp_path / "p.jpg", crs="EPSG:999999")
    cv2.imwrite(str(tmp_path / "plain.png"), img)
    with pytest.raises(ValueError, match=r"plain\.png.*no georeference"):
        read_georaster(tmp_path / "plain.png")
    with pytest.raises(FileNotFoundError, match="missing.tif"):
        import_orthophotos([tmp_path / "missing.tif"], tmp_path / "t")
    assert not (tmp_path / "t").exists()


def _massgis_world_file(path: Path) -> None:
    """A world file in EPSG:26986 for the north-up 0.5 m MassGIS image: its columns step 0.5 m east and its rows
    0.5 m south on the ground, each step put through pyproj."""
    h, w = cv2.imread(str(ORTHO)).shape[:2]
    lat0, lon0 = BOSTON
    to = Transformer.from_crs("EPSG:4326", "EPSG:26986", always_xy=True)
    geod = Geod(ellps="WGS84")
    lon_e, lat_e, _ = geod.fwd(lon0, lat0, 90.0, 0.5)
    lon_s, lat_s, _ = geod.fwd(lon0, lat0, 180.0, 0.5)
    xc, yc = to.transform(lon0, lat0)
    (xe, ye), (xs, ys) = to.transform(lon_e, lat_e), to.transform(lon_s, lat_s)
    a, d, b, e = xe - xc, ye - yc, xs - xc, ys - yc
    cu, cv = (w - 1) / 2, (h - 1) / 2
    path.write_text("\n".join(f"{val!r}" for val in (a, d, b, e, xc - a * cu - b * cv, yc - d * cu - e * cv)) + "\n")


@pytest.mark.skipif(not ORTHO.is_file(), reason="../shared/data is absent")
def test_real_massgis_jpeg_with_world_file(tmp_path):
    img_path = tmp_path / "massgis.jpg"
    img_path.write_bytes(ORTHO.read_bytes())
    _massgis_world_file(tmp_path / "massgis.jgw")
    assert cli_main(["tiles", "import", str(img_path), "--crs", "EPSG:26986", "--out", str(tmp_path / "wf")]) == 0
    image = cv2.cvtColor(cv2.imread(str(ORTHO)), cv2.COLOR_BGR2RGB)
    zoom = read_layout(tmp_path / "wf").zoom
    import_georeferenced_image(image, *BOSTON, 0.0, 0.5, tmp_path / "manual", zoom, progress=False)
    a, b = TileSource(tmp_path / "wf"), TileSource(tmp_path / "manual")
    ca, cb = a.crop(*BOSTON, 0.0, 0.5, 128), b.crop(*BOSTON, 0.0, 0.5, 128)
    assert ca.valid.all() and cb.valid.all()
    ga, gb = (np.float32(c.image.mean(axis=2)) for c in (ca, cb))
    (du, dv), _ = cv2.phaseCorrelate(ga, gb)
    assert np.hypot(du, dv) < 0.3  # the centre where pyproj puts it, to a third of a pixel (0.15 m)
    assert np.corrcoef(ga.ravel(), gb.ravel())[0, 1] > 0.97


def test_geotiff_without_crs_is_named(tmp_path):
    img = _marker_image()
    with rasterio.open(tmp_path / "nocrs.tif", "w", driver="GTiff", width=SIZE, height=SIZE, count=3, dtype="uint8",
                       transform=Affine(0.3, 0, 1000, 0, -0.3, 2000)) as ds:  # fmt: skip
        ds.write(np.moveaxis(img, -1, 0))
    with pytest.raises(ValueError, match=r"nocrs\.tif: the file has no CRS.*--crs"):
        read_georaster(tmp_path / "nocrs.tif")
    assert read_georaster(tmp_path / "nocrs.tif", crs="EPSG:25832").crs == CRS.from_epsg(25832)


def test_export_to_utm_and_back(tmp_path):
    """Tiles -> GeoTIFF in UTM 32N (geoloc tiles export) -> tiles again: the markers stay where pyproj puts them."""
    crs, centre, px = CASES[1]
    x0, y0 = _origin(crs, centre, px)
    _write_geotiff(tmp_path / "src.tif", _marker_image(), "EPSG:3857", *_origin("EPSG:3857", centre, 0.45), 0.45)
    import_orthophotos([tmp_path / "src.tif"], tmp_path / "tiles", fmt="png", progress=False)
    src = read_georaster(tmp_path / "src.tif")
    lat, lon = src.outline_latlon()
    bbox = f"{lat.min():.7f},{lon.min():.7f},{lat.max():.7f},{lon.max():.7f}"
    args = ["tiles", "export", str(tmp_path / "tiles"), "--bbox", bbox, "--crs", crs, "--pixel-size", "0.2"]
    assert cli_main([*args, "--out", str(tmp_path / "utm.tif")]) == 0
    utm = read_georaster(tmp_path / "utm.tif")
    assert utm.crs == CRS.from_user_input(crs) and utm.A_crs_px[0, 0] == pytest.approx(0.2)
    assert 0.2 < utm.valid.mean() < 1.0  # the source is a rotated square inside the UTM grid: alpha outside it
    import_orthophotos([tmp_path / "utm.tif"], tmp_path / "back", fmt="png", progress=False)
    tiles = TileSource(tmp_path / "back")
    x3857, y3857 = _origin("EPSG:3857", centre, 0.45)
    for u, v in MARKERS_UV:
        mlat, mlon = _marker_latlon("EPSG:3857", x3857, y3857, 0.45, u, v)
        assert _centroid_offset_m(tiles, mlat, mlon, 0.3) < 0.1, (u, v)
