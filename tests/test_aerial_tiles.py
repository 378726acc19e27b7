"""The tile folder format: layout file, tile files (deterministic, partial tiles), the tile source."""

import json

import cv2
import numpy as np
import pytest

from geoloc.aerial import (
    TileBounds,
    TileLayout,
    TileSource,
    TileWarning,
    read_layout,
    read_tile_rgba,
    tile_path,
    tile_pixel_latlon,
    tiles_covering,
    write_layout,
    write_tile,
)
from geoloc.aerial import tiles as tiles_module
from geoloc.aerial.tiles import LAYOUT_FILENAME, mask_path
from geoloc.geo import latlon_to_global_px, latlon_to_tile

LAYOUT = TileLayout(zoom=18, format="png", tile_size_px=256, attribution="test imagery")
X, Y = 135000, 90000


def noise_tile(seed=0, size=256):
    return np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)


def _tile_centre_latlon(x, y):
    lat, lon = tile_pixel_latlon(LAYOUT, x, y)
    return lat[128], lon[128]


def test_layout_round_trip(tmp_path):
    layout = TileLayout(zoom=19, format="jpg", tile_size_px=512, attribution="MassGIS", bounds=TileBounds(1, 2, 3, 4))
    path = write_layout(tmp_path, layout)
    assert path == tmp_path / LAYOUT_FILENAME
    assert read_layout(tmp_path) == layout
    assert json.loads(path.read_text())["tile_size_px"] == 512
    assert [p.name for p in tmp_path.iterdir()] == [LAYOUT_FILENAME]  # atomic: no temporary left behind
    write_layout(tmp_path, LAYOUT)
    assert read_layout(tmp_path) == LAYOUT
    assert "bounds" not in json.loads(path.read_text())


@pytest.mark.parametrize(
    "content, field",
    [
        ({"format": "png"}, "zoom"),
        ({"zoom": "18"}, "zoom"),
        ({"zoom": 31}, "zoom"),
        ({"zoom": True}, "zoom"),
        ({"zoom": float("nan")}, "zoom"),
        ({"zoom": 18, "tile_size_px": float("inf")}, "tile_size_px"),
        ({"zoom": 2, "bounds": {"x_min": float("nan"), "y_min": 0, "x_max": 1, "y_max": 1}}, "bounds"),
        ({"zoom": 18, "format": "gif"}, "format"),
        ({"zoom": 18, "tile_size_px": 300}, "tile_size_px"),
        ({"zoom": 18, "tile_size_px": 256.0}, "tile_size_px"),
        ({"zoom": 18, "attribution": 7}, "attribution"),
        ({"zoom": 18, "bounds": [1, 2, 3, 4]}, "bounds"),
        ({"zoom": 2, "bounds": {"x_min": 0, "y_min": 0, "x_max": 4, "y_max": 1}}, "bounds"),
        ({"zoom": 2, "bounds": {"x_min": 2, "y_min": 0, "x_max": 1, "y_max": 1}}, "bounds"),
        ({"zoom": 18, "tilesize": 256}, "tilesize"),
    ],
)
def test_bad_layout_names_file_and_field(tmp_path, content, field):
    (tmp_path / LAYOUT_FILENAME).write_text(json.dumps(content))
    with pytest.raises(ValueError, match=rf"{LAYOUT_FILENAME}: field '{field}'"):
        read_layout(tmp_path)


def test_layout_file_missing_or_not_json(tmp_path):
    with pytest.raises(FileNotFoundError, match=LAYOUT_FILENAME):
        read_layout(tmp_path)
    (tmp_path / LAYOUT_FILENAME).write_text('{\n  "zoom": 18,\n  "format": png\n}\n')
    with pytest.raises(ValueError, match=rf"{LAYOUT_FILENAME}: line 3: invalid JSON"):
        read_layout(tmp_path)
    (tmp_path / LAYOUT_FILENAME).write_text("[18]")
    with pytest.raises(ValueError, match="expected a JSON object"):
        read_layout(tmp_path)


def test_tile_path_is_xyz(tmp_path):
    assert tile_path(tmp_path, LAYOUT, X, Y) == tmp_path / "18" / str(X) / f"{Y}.png"
    jpg = TileLayout(zoom=3, format="jpg")
    assert tile_path(tmp_path, jpg, 5, 2) == tmp_path / "3" / "5" / "2.jpg"


@pytest.mark.parametrize("fmt", ["png", "jpg"])
def test_write_tile_is_deterministic_and_reads_back(tmp_path, fmt):
    layout = TileLayout(zoom=18, format=fmt)
    rgb = noise_tile()
    rgb[:128] = (200, 30, 60)  # a flat region so that JPEG has something to keep exactly-ish
    path = write_tile(tmp_path / "a", layout, X, Y, rgb)
    write_tile(tmp_path / "b", layout, X, Y, rgb)
    assert path.read_bytes() == tile_path(tmp_path / "b", layout, X, Y).read_bytes()
    rgba = read_tile_rgba(tmp_path / "a", layout, X, Y)
    assert rgba.shape == (256, 256, 4) and (rgba[..., 3] == 255).all()
    if fmt == "png":
        np.testing.assert_array_equal(rgba[..., :3], rgb)
    else:
        assert np.abs(rgba[:120, :, :3].astype(int) - rgb[:120]).max() <= 3


@pytest.mark.parametrize("fmt", ["png", "jpg"])
def test_partial_tile_keeps_its_validity(tmp_path, fmt):
    layout = TileLayout(zoom=18, format=fmt)
    rgb = np.full((256, 256, 3), 180, np.uint8)
    valid = np.zeros((256, 256), bool)
    valid[:, :100] = True
    valid[200:, 150:] = True
    write_tile(tmp_path, layout, X, Y, rgb, valid)
    assert mask_path(tmp_path, layout, X, Y).is_file() == (fmt == "jpg")
    rgba = read_tile_rgba(tmp_path, layout, X, Y)
    np.testing.assert_array_equal(rgba[..., 3] == 255, valid)
    assert not rgba[~valid].any()
    assert np.abs(rgba[valid][:, :3].astype(int) - 180).max() <= (0 if fmt == "png" else 12)
    # rewriting it fully valid drops the mask; an all-invalid tile is no tile
    write_tile(tmp_path, layout, X, Y, rgb)
    assert not mask_path(tmp_path, layout, X, Y).exists()
    assert (read_tile_rgba(tmp_path, layout, X, Y)[..., 3] == 255).all()
    assert write_tile(tmp_path, layout, X, Y, rgb, np.zeros((256, 256), bool)) is None
    assert read_tile_rgba(tmp_path, layout, X, Y) is None


def test_write_tile_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"\(256, 256, 3\) uint8"):
        write_tile(tmp_path, LAYOUT, X, Y, np.zeros((256, 255, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        write_tile(tmp_path, LAYOUT, X, Y, np.zeros((256, 256, 3), np.float32))
    with pytest.raises(ValueError, match="outside"):
        write_tile(tmp_path, LAYOUT, 1 << 18, 0, noise_tile())
    with pytest.raises(ValueError, match="valid"):
        write_tile(tmp_path, LAYOUT, X, Y, noise_tile(), np.ones((10, 10), bool))


def test_source_reads_tiles_and_missing_tiles_are_invalid(tmp_path):
    write_layout(tmp_path, LAYOUT)
    rgb = noise_tile(1)
    write_tile(tmp_path, LAYOUT, X, Y, rgb)
    src = TileSource(tmp_path)
    got, valid = src.read_tile(X, Y)
    np.testing.assert_array_equal(got, rgb)
    assert valid.all() and not got.flags.writeable
    got, valid = src.read_tile(X + 1, Y)
    assert not valid.any() and not got.any()
    got, valid = src.read_tile(-1, Y)
    assert not valid.any()
    # a reduced level is the 2x2 box average
    half = src.read_level(X, Y, 1)
    assert half.shape == (128, 128, 4)
    expect = rgb.astype(np.float64).reshape(128, 2, 128, 2, 3).mean(axis=(1, 3))
    assert np.abs(half[..., :3] - expect).max() <= 0.5 + 1e-9


def test_cache_evicts_the_least_recently_used_tile(tmp_path, monkeypatch):
    write_layout(tmp_path, LAYOUT)
    for i in range(3):
        write_tile(tmp_path, LAYOUT, X + i, Y, noise_tile(i))
    reads = []
    original = tiles_module.read_tile_rgba
    monkeypatch.setattr(tiles_module, "read_tile_rgba", lambda *a: reads.append(a[2]) or original(*a))
    src = TileSource(tmp_path, cache_tiles=2)
    for i in (0, 1, 0, 2):  # the hit on tile 0 makes tile 1 the least recently used: tile 2 evicts it
        src.read_tile(X + i, Y)
    assert reads == [X, X + 1, X + 2]
    src.read_tile(X, Y)
    assert reads == [X, X + 1, X + 2]  # still cached (a FIFO cache would have evicted it)
    src.read_tile(X + 1, Y)
    assert reads == [X, X + 1, X + 2, X + 1]
    assert src.cache_info() == (2, 4, 2, 2)  # hits, misses, maxsize, currsize
    src.clear_cache()
    assert src.cache_info() == (0, 0, 2, 0)


def test_unreadable_tile_warns_and_counts_as_missing(tmp_path):
    write_layout(tmp_path, LAYOUT)
    bad = tile_path(tmp_path, LAYOUT, X, Y)
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"not a png at all")
    src = TileSource(tmp_path)
    with pytest.warns(TileWarning, match=str(bad)):
        _, valid = src.read_tile(X, Y)
    assert not valid.any()
    small = tile_path(tmp_path, LAYOUT, X, Y + 1)
    write_tile(tmp_path, TileLayout(zoom=18, format="png", tile_size_px=128), X, Y + 1, noise_tile(size=128))
    with pytest.warns(TileWarning, match=rf"{small}.*expected \(256, 256\)"):
        _, valid = src.read_tile(X, Y + 1)
    assert not valid.any()
    c = src.crop(*(float(v) for v in _tile_centre_latlon(X, Y)), 0.0, 0.5, 64)  # a crop over it does not crash
    assert not c.valid.any()


def test_unreadable_mask_warns_and_counts_as_missing(tmp_path):
    layout = TileLayout(zoom=18, format="jpg")
    write_layout(tmp_path, layout)
    valid = np.zeros((256, 256), bool)
    valid[:, :100] = True
    write_tile(tmp_path, layout, X, Y, noise_tile(), valid)
    mask = mask_path(tmp_path, layout, X, Y)
    mask.write_bytes(b"broken")
    with pytest.warns(TileWarning, match=rf"{mask}: unreadable tile mask"):
        _, got = TileSource(tmp_path).read_tile(X, Y)
    assert not got.any()


def test_source_honours_third_party_alpha(tmp_path):
    write_layout(tmp_path, LAYOUT)
    bgra = np.zeros((256, 256, 4), np.uint8)
    bgra[..., :3] = 90
    bgra[:64, :, 3] = 255
    bgra[64:128, :, 3] = 200  # mostly opaque counts as valid
    bgra[128:, :, 3] = 20
    path = tile_path(tmp_path, LAYOUT, X, Y)
    path.parent.mkdir(parents=True)
    cv2.imwrite(str(path), bgra)
    _, valid = TileSource(tmp_path).read_tile(X, Y)
    assert valid[:128].all() and not valid[128:].any()


def test_tile_pixel_latlon_are_pixel_centres():
    lat, lon = tile_pixel_latlon(LAYOUT, X, Y)
    u, v = latlon_to_global_px(np.full(256, lat[7]), lon, 18, 256)
    np.testing.assert_allclose(u, X * 256 + np.arange(256), atol=1e-6)
    np.testing.assert_allclose(v, Y * 256 + 7, atol=1e-6)
    assert np.all(np.diff(lat) < 0) and np.all(np.diff(lon) > 0)


def test_tiles_covering():
    b = tiles_covering(18, 42.35, -71.06, 42.37, -71.04)
    tx, ty = latlon_to_tile(np.array([42.37, 42.35]), np.array([-71.06, -71.04]), 18)
    assert (b.x_min, b.x_max) == tuple(int(t) for t in np.floor(tx))
    assert (b.y_min, b.y_max) == tuple(int(t) for t in np.floor(ty))
    assert len(b.tiles()) == (b.x_max - b.x_min + 1) * (b.y_max - b.y_min + 1)
    assert tiles_covering(1, -89.0, -180.0, 89.0, 180.0) == TileBounds(0, 0, 1, 1)
