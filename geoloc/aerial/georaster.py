"""Orthophotos as they are delivered: a GeoTIFF in any CRS, or an image with a world file, read into a
:class:`GeoRaster` (pixels, validity, CRS and the affine map from pixels to CRS coordinates).

Pixel convention: ``(u, v)`` = (column, row) of a pixel *centre*, the top-left pixel's centre at (0, 0). The
affine ``A_crs_px`` (2, 3) maps ``[u, v, 1]`` to the CRS's (x, y) in its "x first" order (easting/longitude first,
as pyproj's ``always_xy``), whatever the CRS's declared axis order.

- GeoTIFF (and any raster GDAL reads, through rasterio): the georeference, CRS, nodata, alpha band and internal
  masks come from the file (``dataset_mask``: 0 where any of them says no imagery). A GDAL geotransform names the
  top-left *corner*, so the centre convention adds half a pixel.
- An image with a world file (``.jgw``/``.pgw``/``.tfw``/``.wld`` ...): six lines A, D, B, E, C, F with
  ``x = A u + B v + C``, ``y = D u + E v + F`` (C, F: the top-left pixel's centre, the ESRI definition); the CRS
  from the ``.prj`` beside it (WKT) or given by the caller. PNG alpha marks pixels without imagery.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS, Geod, Transformer

from geoloc.io.images import rgb8_and_valid

__all__ = ["GeoRaster", "read_georaster", "world_file_of", "WORLD_FILE_SUFFIXES"]

#: World-file suffixes by image suffix: the three-letter form (first letters of the image suffix and "w"), the
#: suffix with "w" appended, and ``.wld``.
WORLD_FILE_SUFFIXES: dict[str, tuple[str, ...]] = {
    ".jpg": (".jgw", ".jpgw", ".wld"),
    ".jpeg": (".jgw", ".jpegw", ".wld"),
    ".png": (".pgw", ".pngw", ".wld"),
    ".tif": (".tfw", ".tifw", ".wld"),
    ".tiff": (".tfw", ".tiffw", ".wld"),
}
_GEOD = Geod(ellps="WGS84")


@dataclass(frozen=True, eq=False)
class GeoRaster:
    """An orthophoto with its georeference.

    Attributes:
        rgb: shape (H, W, 3) uint8 RGB.
        valid: shape (H, W) bool, pixels that hold imagery.
        crs: the coordinate reference system of ``A_crs_px``.
        A_crs_px: shape (2, 3) float64, ``[x, y] = A_crs_px @ [u, v, 1]`` at pixel centres (module docstring).
        source: where it was read from (for messages).
    """

    rgb: np.ndarray
    valid: np.ndarray
    crs: CRS
    A_crs_px: np.ndarray
    source: str = ""

    def __post_init__(self):
        h, w = self.rgb.shape[:2]
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(f"{self.source}: rgb must be (H, W, 3) uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if self.valid.shape != (h, w):
            raise ValueError(f"{self.source}: valid must have shape {(h, w)}, got {self.valid.shape}")
        A = np.asarray(self.A_crs_px, np.float64)
        if A.shape != (2, 3) or not np.all(np.isfinite(A)) or abs(np.linalg.det(A[:, :2])) < 1e-300:
            raise ValueError(f"{self.source}: the pixel-to-CRS affine is degenerate or not finite: {A.tolist()}")

    @property
    def height_px(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width_px(self) -> int:
        return int(self.rgb.shape[1])

    def to_latlon(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres (u, v) to WGS84 (lat_deg, lon_deg)."""
        u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
        A = self.A_crs_px
        x = A[0, 0] * u + A[0, 1] * v + A[0, 2]
        y = A[1, 0] * u + A[1, 1] * v + A[1, 2]
        lon, lat = Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True).transform(x, y)
        return np.asarray(lat), np.asarray(lon)

    def center_latlon(self) -> tuple[float, float]:
        """(lat_deg, lon_deg) of the image centre ((W-1)/2, (H-1)/2)."""
        lat, lon = self.to_latlon((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)
        return float(lat), float(lon)

    def ground_mpp(self) -> float:
        """Ground metres per pixel at the image centre (the geodesic length of one pixel step, the larger axis)."""
        cu, cv = (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0
        lat, lon = self.to_latlon(np.array([cu, cu + 1.0, cu]), np.array([cv, cv, cv + 1.0]))
        _, _, du = _GEOD.inv(lon[0], lat[0], lon[1], lat[1])
        _, _, dv = _GEOD.inv(lon[0], lat[0], lon[2], lat[2])
        return float(max(du, dv))

    def outline_latlon(self, n: int = 33) -> tuple[np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg) of ``4 n`` points on the image's outline, grown by a pixel."""
        s = np.linspace(0.0, 1.0, n)
        w, h = self.width_px, self.height_px
        us, vs = -1.5 + s * (w + 2), -1.5 + s * (h + 2)
        u = np.concatenate([us, us, np.full_like(s, -1.5), np.full_like(s, w + 0.5)])
        v = np.concatenate([np.full_like(s, -1.5), np.full_like(s, h + 0.5), vs, vs])
        return self.to_latlon(u, v)


def world_file_of(image: Path) -> Path | None:
    """The world file beside ``image`` (any of :data:`WORLD_FILE_SUFFIXES`, either case), or None."""
    for suffix in WORLD_FILE_SUFFIXES.get(image.suffix.lower(), (".wld",)):
        for cand in (image.with_suffix(suffix), image.with_suffix(suffix.upper())):
            if cand.is_file():
                return cand
    return None


def _read_world_file(path: Path) -> np.ndarray:
    """The six numbers of a world file as ``A_crs_px`` (2, 3)."""
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8-sig").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read the world file: {e}") from None
    if len(lines) != 6:
        raise ValueError(f"{path}: a world file has 6 numbers (A, D, B, E, C, F), one per line; found {len(lines)}")
    names = ("A (x per column)", "D (y per column)", "B (x per row)", "E (y per row)", "C (x of the top-left "
             "pixel's centre)", "F (y of the top-left pixel's centre)")  # fmt: skip
    vals = []
    for i, (ln, name) in enumerate(zip(lines, names, strict=True)):
        try:
            val = float(ln)
        except ValueError:
            raise ValueError(f"{path}: line {i + 1} ({name}): {ln!r} is not a number") from None
        if not math.isfinite(val):
            raise ValueError(f"{path}: line {i + 1} ({name}): {ln!r} is not finite")
        vals.append(val)
    a, d, b, e, c, f = vals
    return np.array([[a, b, c], [d, e, f]])


def _parse_crs(value: str | CRS, where: str) -> CRS:
    try:
        return CRS.from_user_input(value)
    except Exception as e:  # pyproj raises CRSError, a ValueError subclass, or others for odd input
        raise ValueError(f"{where}: cannot read the CRS {str(value)[:80]!r}: {e}") from None


def _read_with_world_file(path: Path, world: Path, crs: str | CRS | None) -> GeoRaster:
    A_crs_px = _read_world_file(world)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot decode the image (corrupt, or a format OpenCV does not read)")
    try:
        rgb, valid = rgb8_and_valid(img)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    if crs is None:
        prj = next((p for p in (path.with_suffix(".prj"), path.with_suffix(".PRJ")) if p.is_file()), None)
        if prj is None:
            raise ValueError(
                f"{path}: the world file {world.name} gives no CRS and there is no {path.with_suffix('.prj').name} "
                "beside it; name the CRS (e.g. --crs EPSG:25832)"
            )
        crs_value = _parse_crs(prj.read_text(encoding="utf-8-sig", errors="replace"), str(prj))
    else:
        crs_value = _parse_crs(crs, f"{path}: --crs")
    return GeoRaster(rgb, valid, crs_value, A_crs_px, str(path))


def _read_with_rasterio(path: Path, crs: str | CRS | None) -> GeoRaster:
    import rasterio
    from rasterio.enums import ColorInterp

    try:
        with warnings.catch_warnings():  # a file without georeference is reported below, not as a warning
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            ds = rasterio.open(path)
    except rasterio.errors.RasterioIOError as e:
        raise ValueError(f"{path}: cannot open as a raster: {e}") from None
    with ds:
        if ds.transform.is_identity:
            raise ValueError(
                f"{path}: no georeference in the file and no world file beside it (a plain image is placed by "
                "--lat, --lon, --bearing-deg and --mpp)"
            )
        if ds.crs is None and crs is None:
            raise ValueError(f"{path}: the file has no CRS; name it (e.g. --crs EPSG:25832)")
        crs_value = _parse_crs(crs, f"{path}: --crs") if crs is not None else CRS.from_user_input(ds.crs.to_wkt())
        interp = list(ds.colorinterp)
        if ds.count == 1 and interp[0] == ColorInterp.palette:
            idx = ds.read(1)
            lut = np.zeros((256, 4), np.uint8)
            for k, rgba in ds.colormap(1).items():
                if 0 <= k < 256:
                    lut[k] = rgba
            bands = np.moveaxis(lut[idx][..., :3], -1, 0)
        elif ds.count in (1, 2):  # grey, grey + alpha
            bands = np.repeat(ds.read(1)[None], 3, axis=0)
        else:
            order = [interp.index(c) + 1 if c in interp else i + 1 for i, c in
                     enumerate((ColorInterp.red, ColorInterp.green, ColorInterp.blue))]  # fmt: skip
            bands = ds.read(order)
        if bands.dtype == np.uint16:
            bands = (bands // 257).astype(np.uint8)
        if bands.dtype != np.uint8:
            raise ValueError(f"{path}: bands are {bands.dtype}; expected 8- or 16-bit imagery")
        valid = ds.dataset_mask() > 0
        t = ds.transform  # x = c + a col + b row at the top-left corner of pixel (col, row)
        A = np.array([[t.a, t.b, t.c + 0.5 * (t.a + t.b)], [t.d, t.e, t.f + 0.5 * (t.d + t.e)]])
    return GeoRaster(np.ascontiguousarray(np.moveaxis(bands, 0, -1)), valid, crs_value, A, str(path))


def read_georaster(path: str | Path, crs: str | CRS | None = None) -> GeoRaster:
    """Reads an orthophoto with its georeference: a world file beside the image if there is one, else the
    georeference inside the file (GeoTIFF and anything else GDAL reads).

    Args:
        path: the image file.
        crs: the CRS (anything pyproj reads: "EPSG:25832", WKT, a PROJ string); overrides the file's or the
            ``.prj``'s. Needed for a world file without ``.prj``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file, its world file or its CRS cannot be read (named, with the field and the problem).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such image file")
    world = world_file_of(path)
    if world is not None:
        return _read_with_world_file(path, world, crs)
    return _read_with_rasterio(path, crs)
