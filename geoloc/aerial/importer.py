"""Writing imagery into a tile folder: georeferenced images, and tiles rendered by a callback.

:func:`render_tiles` is the one tile-writing loop: for each tile it hands the latitudes of the pixel rows and
longitudes of the pixel columns to a callback that returns the tile's pixels and validity, composites partial
tiles over what the folder already holds, writes the tiles (:func:`geoloc.aerial.tiles.write_tile`) and finally
the layout. :func:`import_georaster` is such a callback for an orthophoto in any CRS (a GeoTIFF, an image with a
world file: :mod:`geoloc.aerial.georaster`); a renderer (the simulator) passes its own.

Geometry of a plain image given by centre, bearing and scale (:func:`import_georeferenced_image`): the image is a
local metric grid centred on ``(center_lat_deg,
center_lon_deg)`` with its up direction (-v) along ``bearing_deg`` and ``mpp`` metres per pixel, on the sphere of
Web Mercator (radius :data:`geoloc.geo.EARTH_RADIUS_M`): a point at latitude ``lat`` and longitude ``lon`` lies
``R * (lat - lat0)`` north and ``R * cos(lat) * (lon - lon0)`` east of the centre (radians). This is exactly the
scale of the tiles at every row (a tile pixel covers ``meters_per_pixel(lat, zoom)`` metres at its own latitude),
so large images are placed without the scale drift of a single linear map; for a crop-sized image it agrees with
the crop's linear map (:mod:`geoloc.aerial.crop`) to 1e-5 relative.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS, Transformer

from geoloc.aerial.crop import antialias_blur, box_reduce, en_from_uv_affine, invert_affine, reduction_plan
from geoloc.aerial.georaster import GeoRaster, read_georaster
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
from geoloc.progress import progress_bar

__all__ = [
    "TileRenderer",
    "render_tiles",
    "merged_layout",
    "interp_matrix",
    "import_georaster",
    "import_orthophotos",
    "import_georeferenced_image",
    "local_grid_raster",
    "native_zoom",
]

log = logging.getLogger("geoloc.tiles")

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


def merged_layout(out_dir: Path, layout: TileLayout) -> TileLayout:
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
    layout = merged_layout(out_dir, replace(layout, bounds=None))
    todo = tiles.tiles() if isinstance(tiles, TileBounds) else list(tiles)
    written: TileBounds | None = None
    for x, y in progress_bar(todo, desc=f"tiles z{layout.zoom}", unit="tile", enabled=progress):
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


def interp_matrix(n_out: int, n_knots: int) -> np.ndarray:
    """(n_out, n_knots) weights of linear interpolation from ``n_knots`` equally spaced knots spanning the
    ``n_out`` outputs' end points."""
    x = np.linspace(0.0, n_knots - 1.0, n_out)
    i0 = np.minimum(np.floor(x).astype(int), n_knots - 2)
    t = x - i0
    W = np.zeros((n_out, n_knots))
    W[np.arange(n_out), i0] = 1.0 - t
    W[np.arange(n_out), i0 + 1] = t
    return W


def import_georaster(
    raster: GeoRaster,
    out_dir: str | Path,
    zoom: int | None = None,
    fmt: str = "jpg",
    attribution: str = "",
    *,
    tile_size_px: int = 256,
    progress: bool = True,
) -> TileLayout:
    """Reprojects a georeferenced orthophoto (any CRS) into the Web Mercator tile folder ``out_dir``.

    Each tile pixel's latitude/longitude goes through pyproj into the raster's CRS and its pixel grid (exactly on
    a 17 x 17 lattice of the tile, bilinear between: a projection is smooth over a tile, the interpolation error
    is far below a millimetre), then the image is sampled bilinearly, anti-aliased when the tiles are coarser than
    it (as :func:`geoloc.aerial.crop.crop`). Tile pixels whose bilinear neighbourhood is not entirely inside the
    image and its ``valid`` are left without imagery; tiles the image does not touch are not written. Tiles
    already in the folder are composited under the new ones (a mosaic: import several files into one folder).

    Args:
        raster: the orthophoto (:func:`geoloc.aerial.georaster.read_georaster`).
        out_dir: the tile folder (created if needed; may already hold tiles of the same zoom, format, size).
        zoom: the tiles' zoom; None: :func:`native_zoom` of the raster's ground resolution (no detail lost).
        fmt: "jpg" or "png".
        attribution: credit line of the imagery.
        tile_size_px: tile size (256 for standard XYZ tiles).
        progress: show a progress bar.

    Returns:
        The layout written to ``out_dir/layout.json``.
    """
    h, w = raster.height_px, raster.width_px
    lat_c, lon_c = raster.center_latlon()
    mpp = raster.ground_mpp()
    if zoom is None:
        zoom = native_zoom(lat_c, mpp, tile_size_px)
    layout = TileLayout(zoom=zoom, format=fmt, tile_size_px=tile_size_px, attribution=attribution)

    # prefilter the image when the tiles are coarser than it, as the crop does
    level, sigma_px = reduction_plan(layout.ground_mpp(lat_c) / mpp, max_level=12)
    f = 1 << level
    rgba = np.zeros((-(-h // f) * f, -(-w // f) * f, 4), np.uint8)
    rgba[:h, :w, :3] = raster.rgb
    rgba[:h, :w, 3] = np.where(raster.valid, np.uint8(_VALID), np.uint8(0))
    rgba[rgba[..., 3] == 0] = 0
    src = antialias_blur(box_reduce(rgba, level), sigma_px)
    if max(src.shape[:2]) >= _REMAP_MAX_PX:
        raise ValueError(
            f"{raster.source}: the image ({w}x{h} px) is too large to resample at once; split it into pieces "
            f"under {_REMAP_MAX_PX} px (e.g. gdal_retile.py) and import each into the same folder"
        )
    # tile pixel -> CRS -> image pixel centre (u, v) -> reduced pixel ((u - (f - 1) / 2) / f)
    A_px_crs = invert_affine(raster.A_crs_px)
    A_src_crs = (A_px_crs - np.array([[0.0, 0.0, (f - 1) / 2.0]])) / f
    to_crs = Transformer.from_crs("EPSG:4326", raster.crs, always_xy=True)
    knots = 17
    W = interp_matrix(tile_size_px, knots)
    pick = np.linspace(0, tile_size_px - 1, knots)

    def render(x: int, y: int, lat_deg: np.ndarray, lon_deg: np.ndarray):
        lat_k = np.interp(pick, np.arange(tile_size_px), lat_deg)
        lon_k = np.interp(pick, np.arange(tile_size_px), lon_deg)
        cx, cy = to_crs.transform(*np.meshgrid(lon_k, lat_k))
        cx, cy = W @ np.asarray(cx) @ W.T, W @ np.asarray(cy) @ W.T
        if not (np.all(np.isfinite(cx)) and np.all(np.isfinite(cy))):
            return None  # outside the CRS's domain: no imagery there
        map_u = (A_src_crs[0, 0] * cx + A_src_crs[0, 1] * cy + A_src_crs[0, 2]).astype(np.float32)
        map_v = (A_src_crs[1, 0] * cx + A_src_crs[1, 1] * cy + A_src_crs[1, 2]).astype(np.float32)
        out = cv2.remap(src, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        tile_valid = out[..., 3] == _VALID
        return (np.ascontiguousarray(out[..., :3]), tile_valid) if tile_valid.any() else None

    lat_deg, lon_deg = raster.outline_latlon()
    bounds = tiles_covering(zoom, lat_deg.min(), lon_deg.min(), lat_deg.max(), lon_deg.max())
    return render_tiles(out_dir, layout, render, bounds, progress=progress)


def local_grid_raster(
    image_rgb: np.ndarray,
    center_lat_deg: float,
    center_lon_deg: float,
    bearing_deg: float,
    mpp: float,
    valid: np.ndarray | None = None,
    source: str = "image",
) -> GeoRaster:
    """A plain image given by its centre, the bearing of its up direction and its metres per pixel, as a
    :class:`GeoRaster` (module docstring: a local metric grid on the Web Mercator sphere, which is the sinusoidal
    projection about the centre's meridian, offset to the centre)."""
    img = np.asarray(image_rgb)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"{source}: image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    for name, value in (("center_lat_deg", center_lat_deg), ("center_lon_deg", center_lon_deg)):
        if not math.isfinite(value):
            raise ValueError(f"{source}: {name}={value!r} must be finite")
    if not (math.isfinite(bearing_deg) and math.isfinite(mpp) and mpp > 0):
        raise ValueError(f"{source}: bearing_deg={bearing_deg!r}, mpp={mpp!r}: need finite, mpp > 0")
    h, w = img.shape[:2]
    if valid is None:
        valid = np.ones((h, w), bool)
    valid = np.asarray(valid, bool)
    if valid.shape != (h, w):
        raise ValueError(f"{source}: valid must have shape {(h, w)}, got {valid.shape}")
    crs = CRS.from_proj4(f"+proj=sinu +lon_0={center_lon_deg!r} +R={EARTH_RADIUS_M!r} +units=m +no_defs")
    A = en_from_uv_affine(bearing_deg, mpp, h, w)
    A[1, 2] += EARTH_RADIUS_M * math.radians(center_lat_deg)
    return GeoRaster(img, valid, crs, A, source)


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
    """Writes a plain image, given by its centre, bearing and scale, into the tile folder ``out_dir``
    (:func:`local_grid_raster` then :func:`import_georaster`).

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
    raster = local_grid_raster(image_rgb, center_lat_deg, center_lon_deg, bearing_deg, mpp, valid,
                               "import_georeferenced_image")  # fmt: skip
    return import_georaster(raster, out_dir, zoom, fmt, attribution, tile_size_px=tile_size_px, progress=progress)


def import_orthophotos(
    paths: Iterable[str | Path],
    out_dir: str | Path,
    zoom: int | None = None,
    *,
    crs: str | CRS | None = None,
    fmt: str = "jpg",
    attribution: str = "",
    progress: bool = True,
) -> TileLayout:
    """Imports orthophoto files (GeoTIFF, image + world file; :func:`geoloc.aerial.georaster.read_georaster`)
    into one tile folder, a mosaic where they overlap (a later file's valid pixels win).

    Args:
        paths: the image files.
        out_dir: the tile folder.
        zoom: the tiles' zoom; None: the folder's if it has tiles, else the native zoom of the first file.
        crs: the CRS of every file (overrides the files' own; needed for world files without ``.prj``).
        fmt: tile format of a new folder ("jpg" or "png").
        attribution: credit line of the imagery.
        progress: show progress bars.

    Returns:
        The layout written to ``out_dir/layout.json``.

    Raises:
        FileNotFoundError: a file does not exist (checked before anything is written).
        ValueError: no files, or a file cannot be read (named); the files before it stay imported.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("import_orthophotos: no image files given")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"no such image file: {', '.join(missing)}")
    out_dir = Path(out_dir)
    if zoom is None and (out_dir / LAYOUT_FILENAME).is_file():
        zoom = read_layout(out_dir).zoom
    layout = None
    for i, path in enumerate(paths):  # one at a time: a mosaic of large files is never in memory at once
        raster = read_georaster(path, crs)
        if zoom is None:
            zoom = native_zoom(raster.center_latlon()[0], raster.ground_mpp())
        if progress:
            log.info("%s (%d of %d): %d x %d px, %.3f m per pixel, %s", path, i + 1, len(paths), raster.width_px,
                     raster.height_px, raster.ground_mpp(), raster.crs.to_string())  # fmt: skip
        layout = import_georaster(raster, out_dir, zoom, fmt, attribution, progress=progress)
    return layout
