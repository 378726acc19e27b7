"""The synthetic orthophoto: markings where geometry says, cast shadows, misregistration, determinism, layout."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_sim_world import single_road_town

from geoloc.aerial.tiles import TileSource, read_layout
from geoloc.geo import LocalFrame, latlon_to_global_px
from geoloc.sim.aerial_render import render_aerial_tiles
from geoloc.sim.town import generate_town, load_town_config
from geoloc.sim.world import World, WorldConfig

SUN_SOUTH_45 = np.array([0.0, -1.0, 1.0]) / np.sqrt(2.0)


def pixel_at(tiles_dir: Path, frame: LocalFrame, xy_m) -> np.ndarray:
    """The RGB of the tile pixel whose centre is nearest the world point (x, y), as float."""
    src = TileSource(tiles_dir)
    lay = src.layout
    lat, lon = frame.to_geo(np.array([xy_m[0]]), np.array([xy_m[1]]))
    u, v = latlon_to_global_px(lat, lon, lay.zoom, lay.tile_size_px)
    u, v = int(np.round(u[0])), int(np.round(v[0]))
    ts = lay.tile_size_px
    rgb, valid = src.read_tile(u // ts, v // ts)
    assert valid[v % ts, u % ts]
    return rgb[v % ts, u % ts].astype(float)


@pytest.fixture(scope="module")
def simple_tiles(tmp_path_factory):
    town = single_road_town()
    world = World.from_town(town, "aerial", 0, WorldConfig(margin_m=20.0))
    out = tmp_path_factory.mktemp("aerial") / "tiles"
    layout = render_aerial_tiles(
        world, out, (-30.0, -30.0, 40.0, 45.0), zoom=19, sun_direction=SUN_SOUTH_45, progress=False
    )
    return town, world, out, layout


def test_layout_covers_the_area(simple_tiles):
    town, _, out, layout = simple_tiles
    assert read_layout(out) == layout
    assert layout.zoom == 19 and layout.format == "jpg"
    b = layout.bounds
    files = sorted((out / "19").rglob("*.jpg"))
    assert len(files) == (b.x_max - b.x_min + 1) * (b.y_max - b.y_min + 1)
    frame = LocalFrame(town.anchor)
    for corner in ((-30.0, -30.0), (40.0, 45.0), (-30.0, 45.0), (40.0, -30.0)):
        pixel_at(out, frame, corner)  # asserts the pixel exists and is valid


def test_marking_appears_where_geometry_says(simple_tiles):
    town, world, out, _ = simple_tiles
    frame = LocalFrame(town.anchor)
    # the 0.5 m bar across the north lane at x = 20, y in [0.5, 3.0]
    bar = pixel_at(out, frame, (20.0, 1.75))
    asphalt = [pixel_at(out, frame, p) for p in ((20.0, -1.75), (21.5, 1.75), (18.5, 1.75))]
    for a in asphalt:
        assert bar.mean() > a.mean() + 60.0
    # the geometry agrees: the world says marking there, road beside it
    assert world.ground_class(np.array([[20.0, 1.75], [21.5, 1.75]])).tolist() == [7, 5]
    # the bar is narrow: 0.6 m to either side along the road it is gone (pixels are 0.2 m)
    assert pixel_at(out, frame, (20.6, 1.75)).mean() < bar.mean() - 40.0


def test_buildings_cast_shadows_away_from_the_sun(simple_tiles):
    town, _, out, _ = simple_tiles
    frame = LocalFrame(town.anchor)
    # sun from the south at 45 deg: the 12 m building (y in [15, 25]) shades the grass up to y = 37 north of it
    shade = np.mean([pixel_at(out, frame, (x, 30.0)).mean() for x in (-5.0, 0.0, 5.0)])
    sunny = np.mean([pixel_at(out, frame, (x, 42.0)).mean() for x in (-5.0, 0.0, 5.0)])
    south = np.mean([pixel_at(out, frame, (x, 10.0)).mean() for x in (-5.0, 0.0, 5.0)])
    assert shade < 0.7 * sunny
    assert abs(south - sunny) < 0.25 * sunny  # grass on the sunny side is not shaded
    roof = pixel_at(out, frame, (0.0, 20.0))
    assert abs(roof.mean() - shade) > 5.0


def _mosaic(out: Path, layout) -> np.ndarray:
    """The rendered tiles as one grey float image."""
    src = TileSource(out)
    b = layout.bounds
    rows = [
        np.hstack([src.read_tile(x, y)[0] for x in range(b.x_min, b.x_max + 1)]) for y in range(b.y_min, b.y_max + 1)
    ]
    return np.vstack(rows).astype(np.float64).mean(axis=2)


def test_misregistration_shifts_the_orthophoto(tmp_path):
    town = single_road_town()
    world = World.from_town(town, "aerial", 0, WorldConfig(margin_m=20.0))
    bounds = (10.0, -6.0, 30.0, 8.0)
    kw = dict(zoom=19, sun_direction=SUN_SOUTH_45, progress=False, rng=np.random.default_rng(3))
    lay0 = render_aerial_tiles(world, tmp_path / "a", bounds, misregistration_m=0.0, **kw)
    kw["rng"] = np.random.default_rng(3)
    lay1 = render_aerial_tiles(world, tmp_path / "b", bounds, misregistration_m=2.0, **kw)
    (du, dv), _ = cv2.phaseCorrelate(_mosaic(tmp_path / "a", lay0), _mosaic(tmp_path / "b", lay1))
    shift_px = np.hypot(du, dv)
    mpp = lay0.ground_mpp(town.anchor.lat_deg)
    assert shift_px * mpp == pytest.approx(2.0, abs=0.6)


def test_tiles_are_deterministic_and_depend_on_the_flight(tmp_path):
    town = generate_town(2, dataclasses.replace(load_town_config("urban"), size_m=300.0))
    world = World.from_town(town, "aerial", 0, WorldConfig(margin_m=20.0))
    bounds = (-20.0, -20.0, 20.0, 20.0)

    def digest(d: Path) -> str:
        h = hashlib.sha256()
        for f in sorted(d.rglob("*")):
            if f.is_file():
                h.update(f.relative_to(d).as_posix().encode() + f.read_bytes())
        return h.hexdigest()

    render_aerial_tiles(world, tmp_path / "a", bounds, progress=False)
    render_aerial_tiles(world, tmp_path / "b", bounds, progress=False)
    render_aerial_tiles(world, tmp_path / "c", bounds, progress=False, rng=np.random.default_rng(99))
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    assert digest(tmp_path / "a") != digest(tmp_path / "c")


def test_bad_arguments_are_named(tmp_path):
    world = World.from_town(single_road_town(), "aerial", 0, WorldConfig(margin_m=20.0))
    with pytest.raises(ValueError, match="bounds_m"):
        render_aerial_tiles(world, tmp_path, (10.0, 0.0, 0.0, 5.0), progress=False)
    with pytest.raises(ValueError, match="sun_direction"):
        render_aerial_tiles(
            world, tmp_path, (0.0, 0.0, 5.0, 5.0), sun_direction=np.array([1.0, 0.0, -0.2]), progress=False
        )
    with pytest.raises(ValueError, match="jpeg_quality"):
        render_aerial_tiles(world, tmp_path, (0.0, 0.0, 5.0, 5.0), jpeg_quality=0, progress=False)
