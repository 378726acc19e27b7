"""The synthetic orthophoto: a world (its aerial epoch) rendered from straight above into XYZ tiles.

Each tile pixel is sampled at its centre's world position (tile pixel -> latitude/longitude by the tile math of
:mod:`geoloc.geo` -> ``LocalFrame.to_local``), optionally on a ``supersample x supersample`` sub-pixel grid that is
averaged. Per sample: a vertical ray gives the top surface (roofs, canopies, cars, markings); a ray towards the
sun decides whether it is in cast shadow; shading is Lambertian sun + sky ambient. Then the photograph's own
look: a slight blur (rendered with an apron, so tiles join without seams), colour balance and haze of that
flight, sensor noise, the JPEG compression of the source imagery
(``jpeg_quality``; the tile files themselves are written by :func:`geoloc.aerial.tiles.write_tile`). An optional
misregistration shifts the whole orthophoto by ``misregistration_m`` in a random direction.

Tiles are written in the foundation's layout (``layout.json`` + ``{z}/{x}/{y}.jpg``), deterministic bytes for a
given world, area and ``rng`` seed (each tile's noise is seeded by the tile index, so the order does not matter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from geoloc.aerial.tiles import TileBounds, TileLayout, tiles_covering, write_layout, write_tile
from geoloc.geo import LocalFrame, global_px_to_latlon
from geoloc.progress import progress_bar

if TYPE_CHECKING:
    from geoloc.sim.world import World

__all__ = ["AerialLook", "render_aerial_tiles", "render_aerial_tile", "aerial_look"]


@dataclass(frozen=True)
class AerialLook:
    """The photographic look of one flight.

    Attributes:
        sun_dir_world: (3,) unit vector towards the sun.
        sun_rgb, ambient_rgb: (3,) linear light colours.
        gain_rgb: (3,) white balance of the camera.
        haze_rgb: (3,) additive haze (linear).
        saturation: colour saturation factor.
        gamma: encoding gamma.
        noise_sigma: sensor noise (in [0, 1] units of the encoded image).
        blur_sigma_px: optical and resampling blur of the orthophoto (Gaussian, tile pixels).
        jpeg_quality: quality of the source imagery's JPEG compression (100: none).
        offset_m: (2,) misregistration: the orthophoto shows the world at ``xy + offset_m`` at the position xy.
    """

    sun_dir_world: np.ndarray
    sun_rgb: np.ndarray
    ambient_rgb: np.ndarray
    gain_rgb: np.ndarray
    haze_rgb: np.ndarray
    saturation: float
    gamma: float
    noise_sigma: float
    blur_sigma_px: float
    jpeg_quality: int
    offset_m: np.ndarray


def aerial_look(
    world: World,
    rng: np.random.Generator,
    sun_direction: np.ndarray | None = None,
    jpeg_quality: int = 70,
    misregistration_m: float = 0.0,
) -> AerialLook:
    """Draws the look of a flight over ``world`` (sun from the world's epoch unless given)."""
    sun = np.asarray(world.sun_dir_world if sun_direction is None else sun_direction, np.float64)
    if sun.shape != (3,) or sun[2] <= 0.05:
        raise ValueError(f"sun_direction={sun_direction!r}: expected (3,) pointing above the horizon")
    sun = sun / np.linalg.norm(sun)
    if not 1 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality={jpeg_quality}: expected 1..100")
    if misregistration_m < 0:
        raise ValueError(f"misregistration_m={misregistration_m}: must be >= 0")
    theta = rng.uniform(-math.pi, math.pi)
    warm = rng.uniform(-0.06, 0.06)
    return AerialLook(
        sun_dir_world=sun,
        sun_rgb=np.array([1.0 + warm, 0.97, 0.92 - warm]) * rng.uniform(0.95, 1.15),
        ambient_rgb=np.array([0.36, 0.40, 0.47]) * rng.uniform(0.85, 1.15),
        gain_rgb=np.array([1.0, 1.0, 1.0]) + rng.normal(0.0, 0.05, 3),
        haze_rgb=np.array([0.025, 0.03, 0.045]) * rng.uniform(0.3, 1.5),
        saturation=float(rng.uniform(0.75, 1.05)),
        gamma=float(rng.uniform(2.0, 2.4)),
        noise_sigma=float(rng.uniform(0.006, 0.014)),
        blur_sigma_px=float(rng.uniform(0.35, 0.75)),
        jpeg_quality=int(jpeg_quality),
        offset_m=misregistration_m * np.array([math.cos(theta), math.sin(theta)]),
    )


def render_aerial_tile(
    world: World,
    frame: LocalFrame,
    layout: TileLayout,
    x: int,
    y: int,
    look: AerialLook,
    seed: int,
    supersample: int = 2,
) -> np.ndarray:
    """Renders tile (x, y) of ``layout``: (T, T, 3) uint8 RGB, row 0 at the north edge."""
    ts = layout.tile_size_px
    ss = int(supersample)
    pad = 3  # an apron of pixels around the tile, so that the blur has no seams at tile edges
    n = ts + 2 * pad
    sub = (np.arange(ss) + 0.5) / ss - 0.5  # sub-pixel offsets around the pixel centre
    u = (x * ts + np.arange(-pad, ts + pad)[:, None] + sub[None, :]).ravel()  # columns, west to east
    v = (y * ts + np.arange(-pad, ts + pad)[:, None] + sub[None, :]).ravel()  # rows, north to south
    # Web Mercator is separable: east depends on the column only, north on the row only
    lat_v, _ = global_px_to_latlon(np.full(len(v), x * ts, np.float64), v, layout.zoom, ts)
    _, lon_u = global_px_to_latlon(u, np.full(len(u), y * ts, np.float64), layout.zoom, ts)
    east, _ = frame.to_local(np.full(len(u), frame.anchor.lat_deg), lon_u)
    _, north = frame.to_local(lat_v, np.full(len(v), frame.anchor.lon_deg))
    ex, ny = np.meshgrid(np.asarray(east) + look.offset_m[0], np.asarray(north) + look.offset_m[1])
    xy = np.column_stack([ex.ravel(), ny.ravel()])
    top = float(world.max_height_m) + 5.0
    origins = np.column_stack([xy, np.full(len(xy), top)])
    down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), origins.shape)
    t_s = world.snapshot_t_s
    hits = world.raycast(origins, down, top + 2.0, t_s=t_s)
    albedo = hits.albedo_rgb.astype(np.float64)
    normal = hits.normal_world.astype(np.float64)
    ndotl = np.clip(normal @ look.sun_dir_world, 0.0, 1.0)
    lit_idx = np.flatnonzero(ndotl > 0.0)
    if len(lit_idx):
        p = hits.point_world_m[lit_idx] + 0.03 * normal[lit_idx]
        sh = world.raycast(p, np.broadcast_to(look.sun_dir_world, p.shape), 200.0, t_s=t_s)
        ndotl[lit_idx[np.isfinite(sh.range_m)]] = 0.0
    light = look.ambient_rgb[None, :] * (0.6 + 0.4 * normal[:, 2:3]) + ndotl[:, None] * look.sun_rgb[None, :]
    lin = albedo * light
    # average the sub-samples of each pixel: rows (v, sub_v), columns (u, sub_u)
    lin = lin.reshape(n, ss, n, ss, 3).mean(axis=(1, 3))
    if look.blur_sigma_px > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), look.blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    lin = lin[pad : pad + ts, pad : pad + ts]
    lin = lin * look.gain_rgb + look.haze_rgb
    grey = lin.mean(axis=2, keepdims=True)
    lin = grey + look.saturation * (lin - grey)
    rng = np.random.default_rng([seed & 0xFFFFFFFF, x, y])
    enc = np.clip(lin, 0.0, 1.0) ** (1.0 / look.gamma) + rng.normal(0.0, look.noise_sigma, lin.shape)
    rgb = np.round(np.clip(enc, 0.0, 1.0) * 255.0).astype(np.uint8)
    if look.jpeg_quality < 100:
        ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, look.jpeg_quality])
        if not ok:
            raise RuntimeError(f"render_aerial_tile: JPEG encoding of tile ({x}, {y}) failed")
        rgb = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
    return rgb


def render_aerial_tiles(
    world: World,
    out_dir: str | Path,
    bounds_m: tuple[float, float, float, float],
    zoom: int = 19,
    fmt: str = "jpg",
    sun_direction: np.ndarray | None = None,
    jpeg_quality: int = 70,
    misregistration_m: float = 0.0,
    rng: np.random.Generator | None = None,
    supersample: int = 2,
    progress: bool = True,
) -> TileLayout:
    """Renders the orthophoto of ``bounds_m`` and writes it as XYZ tiles (with ``layout.json``) to ``out_dir``.

    Args:
        world: the world at its aerial epoch (``World.from_town(town, "aerial", seed)``).
        out_dir: tile folder (created).
        bounds_m: (xmin, ymin, xmax, ymax) world metres to cover (every tile touching it is rendered whole).
        zoom: XYZ zoom (19: about 0.2 m per pixel at 49 N; 20: 0.1 m).
        fmt: tile format, "jpg" or "png".
        sun_direction: (3,) towards the sun; default the world's ``sun_dir_world``.
        jpeg_quality: JPEG quality of the source imagery (compression artefacts); 100 disables.
        misregistration_m: shift of the whole orthophoto in a random direction (0: exact).
        rng: draws the flight's look (colour balance, haze, noise, misregistration direction); default seeded by
            the world's town seed, so the same call writes the same bytes.
        supersample: sub-samples per pixel along each axis (anti-aliasing of markings and edges).
        progress: show a progress bar (on a terminal).

    Returns:
        The :class:`~geoloc.aerial.tiles.TileLayout` written (its ``bounds`` are the tiles rendered).
    """
    x0, y0, x1, y1 = (float(v) for v in bounds_m)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"render_aerial_tiles: bounds_m={bounds_m!r}: expected xmin < xmax and ymin < ymax")
    if supersample < 1:
        raise ValueError(f"render_aerial_tiles: supersample={supersample}: must be >= 1")
    rng = rng if rng is not None else np.random.default_rng([world.town.seed & 0xFFFFFFFF, 0xAE71])
    look = aerial_look(world, rng, sun_direction, jpeg_quality, misregistration_m)
    seed = int(rng.integers(0, 2**31))
    frame = LocalFrame(world.town.anchor)
    lat, lon = frame.to_geo(np.array([x0, x1]), np.array([y0, y1]))
    tb = tiles_covering(zoom, float(lat.min()), float(lon.min()), float(lat.max()), float(lon.max()))
    town = world.town
    layout = TileLayout(
        zoom=int(zoom),
        format=fmt,
        attribution=f"geoloc synthetic orthophoto: town seed {town.seed} ({town.config.style}), "
        f"{world.season}, generator {town.generator_version}",
        bounds=TileBounds(tb.x_min, tb.y_min, tb.x_max, tb.y_max),
    )
    out = Path(out_dir)
    tiles = tb.tiles()
    for tx, ty in progress_bar(tiles, desc="aerial tiles", unit="tile", enabled=progress, leave=False):
        rgb = render_aerial_tile(world, frame, layout, tx, ty, look, seed, supersample)
        write_tile(out, layout, tx, ty, rgb)
    write_layout(out, layout)
    return layout
