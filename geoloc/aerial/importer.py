"""Writing imagery into a tile folder: georeferenced images, and tiles rendered by a callback.

:func:`render_tiles` is the one tile-writing loop: for each tile it hands the latitudes of the pixel rows and
longitudes of the pixel columns to a callback that returns the tile's pixels and validity, composites partial
tiles over what the folder already holds, writes the tiles (:func:`geoloc.aerial.tiles.write_tile`) and finally
the layout. :func:`import_georeferenced_image` is such a callback for a single image; a renderer (the simulator)
passes its own.

Geometry of a georeferenced image: the image is a local metric grid centred on ``(center_lat_deg,
center_lon_deg)`` with its up direction (-v) along ``bearing_deg`` and ``mpp`` metres per pixel, on the sphere of
Web Mercator (radius :data:`geoloc.geo.EARTH_RADIUS_M`): a point at latitude ``lat`` and longitude ``lon`` lies
``R * (lat - lat0)`` north and ``R * cos(lat) * (lon - lon0)`` east of the centre (radians). This is exactly the
scale of the tiles at every row (a tile pixel covers ``meters_per_pixel(lat, zoom)`` metres at its own latitude),
so large images are placed without the scale drift of a single linear map; for a crop-sized image it agrees with
the crop's linear map (:mod:`geoloc.aerial.crop`) to 1e-5 relative.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from geoloc.aerial.crop import antialias_blur, box_reduce, en_from_uv_affine, invert_affine, reduction_plan
from geoloc.aerial.tiles import (
    LAYOUT_FILENAME,
    TileBounds,
    TileLayout,
    read_layout,
    read_tile_rgba,
    tile_pixel_latlon,
    tiles_covering,
    write_layout,
    write_tile,
)
from geoloc.geo import EARTH_RADIUS_M, meters_per_pixel
from geoloc.geometry import wrap_angle_rad

__all__ = ["TileRenderer", "render_tiles", "import_georeferenced_image", "native_zoom"]

#: ``render(x, y, lat_deg (T,), lon_deg (T,)) -> (rgb (T, T, 3) uint8, valid (T, T) bool or None) or None``:
#: pixel (row i, column j) of tile (x, y) is at (lat_deg[i], lon_deg[j]); None = nothing to write for this tile.
TileRenderer = Callable[[int, int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None] | None]

_VALID = 255
_REMAP_MAX_PX = 32767  # cv2.remap keeps source coordinates in 16-bit integers


def native_zoom(lat_deg: float, mpp: float, tile_size_px: int = 256) -> int:
    """The coarsest zoom whose tile pixels are at most ``mpp`` ground metres at ``lat_deg`` (no detail lost)."""
    for zoom in range(31):
        if meters_per_pixel(lat_deg, zoom, tile_size_px) <= mpp:
            return zoom
    return 30


def _merged_layout(out_dir: Path, layout: TileLayout) -> TileLayout:
    """``layout`` merged with an existing layout of ``out_dir`` (which must agree on zoom, format, tile size)."""
    if not (out_dir / LAYOUT_FILENAME).is_file():
        return layout
    old = read_layout(out_dir)
    for field in ("zoom", "format", "tile_size_px"):
        if getattr(old, field) != getattr(layout, field):
            raise ValueError(
                f"{out_dir / LAYOUT_FILENAME}: field {field!r}: the folder has {getattr(old, field)!r}, the new tiles "
                f"{getattr(layout, field)!r}; write them to another folder"
            )
    attribution = old.attribution
    if layout.attribution and layout.attribution not in attribution:
        attribution = f"{attribution}; {layout.attribution}" if attribution else layout.attribution
    bounds = old.bounds if layout.bounds is None else layout.bounds.union(old.bounds)
    return replace(old, attribution=attribution, bounds=bounds)


def render_tiles(
    out_dir: str | Path,
    layout: TileLayout,
    render: TileRenderer,
    tiles: TileBounds | Iterable[tuple[int, int]],
    *,
    progress: bool = True,
) -> TileLayout:
    """Renders tiles into a folder and writes its layout (last, so a folder with a layout is complete).

    If ``out_dir`` already holds tiles, the layouts must agree (zoom, format, tile size); a new tile that is only
    partly valid is composited over the existing tile (new valid pixels win), so several images can share a
    folder. ``layout.bounds`` is ignored: the written layout's bounds are those of the tiles that exist.

    Args:
        out_dir: the tile folder (created if needed).
        layout: zoom, format, tile size and attribution of the tiles.
        render: the callback (:data:`TileRenderer`).
        tiles: the tiles to render.
        progress: show a progress bar.

    Returns:
        The layout written to ``out_dir/layout.json``.

    Raises:
        ValueError: ``out_dir`` is a file, or holds tiles of another zoom, format or tile size.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir}: exists and is not a folder; tiles are written into a folder")
    layout = _merged_layout(out_dir, replace(layout, bounds=None))
    todo = tiles.tiles() if isinstance(tiles, TileBounds) else list(tiles)
    written: TileBounds | None = None
    for x, y in tqdm(todo, desc=f"tiles z{layout.zoom}", unit="tile", disable=not progress):
        lat_deg, lon_deg = tile_pixel_latlon(layout, x, y)
        result = render(x, y, lat_deg, lon_deg)
        if result is None:
            continue
        rgb, valid = result
        if valid is not None and not np.all(valid):
            old = read_tile_rgba(out_dir, layout, x, y)
            if old is not None:
                keep_old = ~np.asarray(valid, bool) & (old[..., 3] == _VALID)
                rgb = np.where(keep_old[..., None], old[..., :3], rgb)
                valid = np.asarray(valid, bool) | keep_old
        if write_tile(out_dir, layout, x, y, rgb, valid) is not None:
            written = TileBounds(x, y, x, y).union(written)
    if written is not None:
        layout = replace(layout, bounds=written.union(layout.bounds))
    write_layout(out_dir, layout)
    return layout


def import_georeferenced_image(
    image_rgb: np.ndarray,
    center_lat_deg: float,
    center_lon_deg: float,
    bearing_deg: float,
    mpp: float,
    out_dir: str | Path,
    zoom: int,
    fmt: str = "jpg",
    attribution: str = "",
    *,
    valid: np.ndarray | None = None,
    tile_size_px: int = 256,
    progress: bool = True,
) -> TileLayout:
    """Writes a georeferenced image into the tile folder ``out_dir`` (module docstring for the geometry).

    Resampling is bilinear, anti-aliased when the tiles are coarser than the image (as in
    :func:`geoloc.aerial.crop.crop`). Tile pixels whose bilinear neighbourhood is not entirely inside the image
    (and inside ``valid``) are left without imagery: partly covered tiles carry their validity, tiles not touched
    by the image are not written (docs/formats/tiles.md).

    Args:
        image_rgb: shape (H, W, 3) uint8 RGB (or (H, W) grey).
        center_lat_deg: latitude of the image centre ((W-1)/2, (H-1)/2), degrees.
        center_lon_deg: longitude of the image centre, degrees.
        bearing_deg: the direction of the image's up (-v), clockwise from north (0 for a north-up image).
        mpp: ground metres per image pixel.
        out_dir: the tile folder (created if needed; may already hold tiles of the same zoom, format, size).
        zoom: the zoom of the tiles (:func:`native_zoom` keeps the image's detail).
        fmt: "jpg" or "png".
        attribution: credit line of the imagery.
        valid: shape (H, W) bool, pixels of the image that hold imagery; None = all.
        tile_size_px: tile size (256 for standard XYZ tiles).
        progress: show a progress bar.

    Returns:
        The layout written to ``out_dir/layout.json``.
    """
    img = np.asarray(image_rgb)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"import_georeferenced_image: image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    h, w = img.shape[:2]
    for name, value in (("center_lat_deg", center_lat_deg), ("center_lon_deg", center_lon_deg)):
        if not math.isfinite(value):
            raise ValueError(f"import_georeferenced_image: {name}={value!r} must be finite")
    if not (math.isfinite(bearing_deg) and math.isfinite(mpp) and mpp > 0):
        raise ValueError(f"import_georeferenced_image: bearing_deg={bearing_deg!r}, mpp={mpp!r}: need finite, mpp > 0")
    alpha = np.full((h, w), _VALID, np.uint8)
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.shape != (h, w):
            raise ValueError(f"import_georeferenced_image: valid must have shape {(h, w)}, got {valid.shape}")
        alpha[~valid] = 0
    layout = TileLayout(zoom=zoom, format=fmt, tile_size_px=tile_size_px, attribution=attribution)

    # prefilter the image when the tiles are coarser than it, as the crop does
    scale = layout.ground_mpp(center_lat_deg) / mpp  # image pixels per tile pixel
    level, sigma_px = reduction_plan(scale, max_level=12)
    f = 1 << level
    rgba = np.zeros((-(-h // f) * f, -(-w // f) * f, 4), np.uint8)
    rgba[:h, :w, :3] = img
    rgba[:h, :w, 3] = alpha
    rgba[rgba[..., 3] == 0] = 0
    src = antialias_blur(box_reduce(rgba, level), sigma_px)
    if max(src.shape[:2]) >= _REMAP_MAX_PX:
        raise ValueError(
            f"import_georeferenced_image: the image ({w}x{h} px) is too large to resample at once; split it into "
            f"pieces under {_REMAP_MAX_PX} px and import each"
        )

    A_uv_en = invert_affine(en_from_uv_affine(bearing_deg, mpp, h, w))
    A_src_en = (A_uv_en - np.array([[0.0, 0.0, (f - 1) / 2.0]])) / f
    lat0_rad, lon0_rad = math.radians(center_lat_deg), math.radians(center_lon_deg)

    def render(x: int, y: int, lat_deg: np.ndarray, lon_deg: np.ndarray):
        lat = np.radians(lat_deg)
        north_m = EARTH_RADIUS_M * (lat - lat0_rad)
        dlon = wrap_angle_rad(np.radians(lon_deg) - lon0_rad)
        east_m = EARTH_RADIUS_M * np.cos(lat)[:, None] * dlon[None, :]
        map_u = (A_src_en[0, 0] * east_m + A_src_en[0, 1] * north_m[:, None] + A_src_en[0, 2]).astype(np.float32)
        map_v = (A_src_en[1, 0] * east_m + A_src_en[1, 1] * north_m[:, None] + A_src_en[1, 2]).astype(np.float32)
        out = cv2.remap(src, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        tile_valid = out[..., 3] == _VALID
        return (np.ascontiguousarray(out[..., :3]), tile_valid) if tile_valid.any() else None

    # the tiles under the image: its outline (grown by a pixel) through the inverse of the geometry above
    s = np.linspace(0.0, 1.0, 33)
    us, vs = -1.5 + s * (w + 2), -1.5 + s * (h + 2)
    edge_u = np.concatenate([us, us, np.full_like(s, -1.5), np.full_like(s, w + 0.5)])
    edge_v = np.concatenate([np.full_like(s, -1.5), np.full_like(s, h + 0.5), vs, vs])
    A_en_uv = en_from_uv_affine(bearing_deg, mpp, h, w)
    east_m = A_en_uv[0, 0] * edge_u + A_en_uv[0, 1] * edge_v + A_en_uv[0, 2]
    north_m = A_en_uv[1, 0] * edge_u + A_en_uv[1, 1] * edge_v + A_en_uv[1, 2]
    lat_rad = lat0_rad + north_m / EARTH_RADIUS_M
    lat_deg = np.degrees(lat_rad)
    lon_deg = center_lon_deg + np.degrees(east_m / (EARTH_RADIUS_M * np.cos(lat_rad)))
    bounds = tiles_covering(zoom, lat_deg.min(), lon_deg.min(), lat_deg.max(), lon_deg.max())
    return render_tiles(out_dir, layout, render, bounds, progress=progress)
