"""A tile folder's imagery out as a GeoTIFF in any CRS (e.g. a UTM zone or a national grid): for a GIS, for
another tool, or to hand geoloc imagery as orthophotos are delivered (``geoloc tiles export``).

The output grid is north-up in the target CRS (x right, y up), ``pixel_size`` CRS units per pixel, covering the
requested latitude/longitude box. Each output pixel centre goes through pyproj to latitude/longitude (exactly on
knots at most 16 pixels apart, bilinear between) and on to the tiles' global pixel coordinates, where the mosaic
of the tiles it needs is sampled bilinearly. Pixels without imagery are 0 in an alpha band (the GeoTIFF's mask).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS, Transformer

from geoloc.aerial.importer import interp_matrix
from geoloc.aerial.tiles import TileSource, tiles_covering
from geoloc.geo import latlon_to_global_px
from geoloc.io.atomic import atomic_path

__all__ = ["export_geotiff"]

_LATTICE_PX = 16


def export_geotiff(
    tiles: TileSource,
    path: str | Path,
    crs: str | CRS,
    bbox_deg: tuple[float, float, float, float],
    pixel_size: float,
    *,
    max_pixels: int = 200_000_000,
) -> Path:
    """Writes the tiles' imagery inside a box as a GeoTIFF in ``crs`` (written to a temporary file, then renamed).

    Args:
        tiles: the tile folder.
        path: the GeoTIFF to write.
        crs: the target CRS (anything pyproj reads).
        bbox_deg: (south, west, north, east), WGS84 degrees.
        pixel_size: output pixel size in the CRS's units (metres for UTM and national grids).
        max_pixels: refuse larger outputs (an error, not an exhausted memory).

    Returns:
        ``path``.

    Raises:
        ValueError: a bad box, pixel size or CRS, an output larger than ``max_pixels``, or a box without imagery.
    """
    import rasterio
    from rasterio.transform import Affine

    s, w, n, e = (float(v) for v in bbox_deg)
    if not (s < n and w < e):
        raise ValueError(f"export_geotiff: bbox {bbox_deg}: need south < north and west < east")
    if not (math.isfinite(pixel_size) and pixel_size > 0):
        raise ValueError(f"export_geotiff: pixel_size={pixel_size!r} must be > 0")
    try:
        crs = CRS.from_user_input(crs)
    except Exception as err:
        raise ValueError(f"export_geotiff: cannot read the CRS {crs!r}: {err}") from None
    to_crs = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    edge = np.linspace(0.0, 1.0, 33)
    lons = np.concatenate([w + (e - w) * edge, w + (e - w) * edge, np.full(33, w), np.full(33, e)])
    lats = np.concatenate([np.full(33, s), np.full(33, n), s + (n - s) * edge, s + (n - s) * edge])
    xs, ys = to_crs.transform(lons, lats)
    x0, x1 = math.floor(np.min(xs) / pixel_size) * pixel_size, math.ceil(np.max(xs) / pixel_size) * pixel_size
    y0, y1 = math.floor(np.min(ys) / pixel_size) * pixel_size, math.ceil(np.max(ys) / pixel_size) * pixel_size
    width, height = round((x1 - x0) / pixel_size), round((y1 - y0) / pixel_size)
    if width * height > max_pixels:
        raise ValueError(f"export_geotiff: {width} x {height} px is more than {max_pixels:,}; a coarser pixel or a "
                         "smaller box")  # fmt: skip

    # pixel centre (u, v) -> CRS -> lat/lon -> the tiles' global pixels, exact on the lattice
    to_geo = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    nu, nv = 2 + (width - 1) // _LATTICE_PX, 2 + (height - 1) // _LATTICE_PX  # knots spanning the pixel centres
    ku, kv = np.linspace(0.0, width - 1.0, nu), np.linspace(0.0, height - 1.0, nv)
    kx, ky = np.meshgrid(x0 + (ku + 0.5) * pixel_size, y1 - (kv + 0.5) * pixel_size)
    klon, klat = to_geo.transform(kx, ky)
    layout = tiles.layout
    gu, gv = latlon_to_global_px(np.asarray(klat), np.asarray(klon), layout.zoom, layout.tile_size_px)
    Wv, Wu = interp_matrix(height, nv), interp_matrix(width, nu)
    gu, gv = Wv @ np.asarray(gu) @ Wu.T, Wv @ np.asarray(gv) @ Wu.T
    klat, klon = np.asarray(klat), np.asarray(klon)
    b = tiles_covering(layout.zoom, klat.min(), klon.min(), klat.max(), klon.max())
    ts = layout.tile_size_px
    mosaic = np.zeros(((b.y_max - b.y_min + 1) * ts, (b.x_max - b.x_min + 1) * ts, 4), np.uint8)
    for x, y in b.tiles():
        mosaic[(y - b.y_min) * ts : (y - b.y_min + 1) * ts, (x - b.x_min) * ts : (x - b.x_min + 1) * ts] = (
            tiles.read_level(x, y)
        )
    if not mosaic[..., 3].any():
        raise ValueError(f"{tiles.directory}: no imagery in the box {bbox_deg}")
    map_u = (gu - b.x_min * ts).astype(np.float32)
    map_v = (gv - b.y_min * ts).astype(np.float32)
    out = cv2.remap(mosaic, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = np.where(out[..., 3] == 255, np.uint8(255), np.uint8(0))
    rgb = np.where(alpha[..., None] > 0, out[..., :3], 0)

    path = Path(path)
    profile = {"driver": "GTiff", "width": width, "height": height, "count": 4, "dtype": "uint8", "crs": crs.to_wkt(),
               "transform": Affine(pixel_size, 0.0, x0, 0.0, -pixel_size, y1), "photometric": "RGB", "alpha": "YES",
               "compress": "deflate", "tiled": True}  # fmt: skip
    with atomic_path(path) as tmp:
        from rasterio.enums import ColorInterp

        with rasterio.open(tmp, "w", **profile) as ds:
            ds.write(np.moveaxis(np.dstack([rgb, alpha]), -1, 0))
            ds.colorinterp = [ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha]
            if layout.attribution:
                ds.update_tags(ATTRIBUTION=layout.attribution)
    return path
