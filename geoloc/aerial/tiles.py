"""A local folder of XYZ (slippy-map) Web Mercator tiles: layout file, tile files, and a cached tile source.

Folder layout (docs/formats/tiles.md)::

    DIR/layout.json            zoom, format, tile_size_px, attribution, optional bounds (tile indices)
    DIR/{z}/{x}/{y}.{png|jpg}  tile x (east), y (south) at zoom z
    DIR/{z}/{x}/{y}.mask.png   only for partly covered tiles of a JPEG layout: 255 = valid, 0 = no imagery

Missing and partial tiles: a tile file that does not exist is missing (no imagery). A partly covered tile marks
its pixels without imagery by alpha 0 (PNG layouts: RGBA tiles) or by its mask file (JPEG layouts, which cannot
carry alpha); its colour there is black. A reader honours both in any layout, so third-party PNG tiles with
transparency work too. An unreadable tile file gives a :class:`TileWarning` naming it and counts as missing.
"""

from __future__ import annotations

import json
import math
import threading
import warnings
from collections import OrderedDict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from geoloc.aerial.crop import AerialCrop, box_reduce
from geoloc.aerial.crop import crop as _crop
from geoloc.aerial.crop import crop_local as _crop_local
from geoloc.geo import LocalFrame, global_px_to_latlon, latlon_to_tile, meters_per_pixel
from geoloc.io.atomic import write_bytes_atomic, write_json_atomic
from geoloc.io.text import read_text

__all__ = [
    "LAYOUT_FILENAME",
    "TILE_FORMATS",
    "JPEG_QUALITY",
    "PNG_COMPRESSION",
    "TileWarning",
    "TileBounds",
    "TileLayout",
    "read_layout",
    "write_layout",
    "tile_path",
    "mask_path",
    "write_tile",
    "read_tile_rgba",
    "tile_pixel_latlon",
    "tiles_covering",
    "CacheInfo",
    "TileSource",
]

LAYOUT_FILENAME = "layout.json"
TILE_FORMATS = ("png", "jpg")
#: Fixed encoder settings, so that the same pixels always give the same bytes.
JPEG_QUALITY = 90
PNG_COMPRESSION = 6
_MAX_ZOOM = 30
_VALID = 255


class TileWarning(UserWarning):
    """A tile file exists but cannot be used (corrupt, wrong size or type); it is treated as missing."""


class _FieldError(ValueError):
    """A bad field of a :class:`TileLayout`; ``field`` names it, ``problem`` says what is wrong."""

    def __init__(self, field: str, value: Any, problem: str):
        super().__init__(f"TileLayout.{field}={value!r}: {problem}")
        self.field = field
        self.problem = f"{problem}, got {value!r}"


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class TileBounds:
    """An inclusive rectangle of tile indices at the layout's zoom (x east, y south)."""

    x_min: int
    y_min: int
    x_max: int
    y_max: int

    def __post_init__(self):
        if self.x_max < self.x_min or self.y_max < self.y_min:
            raise ValueError(f"TileBounds: empty range x {self.x_min}..{self.x_max}, y {self.y_min}..{self.y_max}")

    def union(self, other: TileBounds | None) -> TileBounds:
        """The smallest rectangle holding both (``self`` when ``other`` is None)."""
        if other is None:
            return self
        return TileBounds(
            min(self.x_min, other.x_min),
            min(self.y_min, other.y_min),
            max(self.x_max, other.x_max),
            max(self.y_max, other.y_max),
        )

    def tiles(self) -> list[tuple[int, int]]:
        """All (x, y) in the rectangle, row by row."""
        return [(x, y) for y in range(self.y_min, self.y_max + 1) for x in range(self.x_min, self.x_max + 1)]


@dataclass(frozen=True)
class TileLayout:
    """The contents of ``layout.json``.

    Attributes:
        zoom: the zoom level z of all tiles (one zoom per folder), 0..30.
        format: "png" (lossless, partial tiles as RGBA) or "jpg" (JPEG quality JPEG_QUALITY, masks for partial
            tiles).
        tile_size_px: tile width and height, a power of two (256 for standard XYZ tiles).
        attribution: credit line of the imagery's source.
        bounds: tiles that may exist (inclusive tile indices), or None for unknown; informational, a tile outside
            still reads.
    """

    zoom: int
    format: str = "jpg"
    tile_size_px: int = 256
    attribution: str = ""
    bounds: TileBounds | None = None

    def __post_init__(self):
        if not _is_int(self.zoom) or not 0 <= self.zoom <= _MAX_ZOOM:
            raise _FieldError("zoom", self.zoom, f"expected an integer in [0, {_MAX_ZOOM}]")
        if self.format not in TILE_FORMATS:
            raise _FieldError("format", self.format, f"expected one of {TILE_FORMATS}")
        ts = self.tile_size_px
        if not _is_int(ts) or ts < 16 or ts & (ts - 1):
            raise _FieldError("tile_size_px", ts, "expected a power of two >= 16")
        if not isinstance(self.attribution, str):
            raise _FieldError("attribution", self.attribution, "expected a string")
        n = 1 << self.zoom
        b = self.bounds
        if b is not None and not (0 <= b.x_min and 0 <= b.y_min and b.x_max < n and b.y_max < n):
            raise _FieldError("bounds", b, f"outside the tiles 0..{n - 1} of zoom {self.zoom}")

    @property
    def tiles_per_axis(self) -> int:
        """2**zoom."""
        return 1 << self.zoom

    def ground_mpp(self, lat_deg: float) -> float:
        """Ground metres per tile pixel at ``lat_deg`` (:func:`geoloc.geo.meters_per_pixel`)."""
        return float(meters_per_pixel(lat_deg, self.zoom, self.tile_size_px))

    def to_json_dict(self) -> dict[str, Any]:
        """The fields as written to ``layout.json`` (``bounds`` left out when None)."""
        d = asdict(self)
        if self.bounds is None:
            del d["bounds"]
        return d


def _layout_from_json(data: Any, path: Path) -> TileLayout:
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    known = ("zoom", "format", "tile_size_px", "attribution", "bounds")
    for key in data:
        if key not in known:
            raise ValueError(f"{path}: field {key!r}: unknown (known fields: {', '.join(known)})")
    if "zoom" not in data:
        raise ValueError(f"{path}: field 'zoom': missing")
    bounds = data.get("bounds")
    if bounds is not None:
        keys = ("x_min", "y_min", "x_max", "y_max")
        if not isinstance(bounds, dict) or set(bounds) != set(keys) or not all(_is_int(bounds[k]) for k in keys):
            raise ValueError(f"{path}: field 'bounds': expected integers {', '.join(keys)}, got {bounds!r}")
        try:
            bounds = TileBounds(*(bounds[k] for k in keys))
        except ValueError as e:
            raise ValueError(f"{path}: field 'bounds': {e}") from None
    try:
        return TileLayout(**{**data, "bounds": bounds})
    except _FieldError as e:
        raise ValueError(f"{path}: field {e.field!r}: {e.problem}") from None


def read_layout(directory: str | Path) -> TileLayout:
    """Reads ``directory/layout.json``.

    Raises:
        FileNotFoundError: no layout file.
        ValueError: invalid JSON (with its line) or a bad field (named).
    """
    path = Path(directory) / LAYOUT_FILENAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: tile layout file not found (is {directory} a geoloc tile folder?)")
    try:
        data = json.loads(read_text(path, "tile layout"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: line {e.lineno}: invalid JSON: {e.msg}") from None
    return _layout_from_json(data, path)


def write_layout(directory: str | Path, layout: TileLayout) -> Path:
    """Writes ``directory/layout.json`` atomically; returns its path."""
    path = Path(directory) / LAYOUT_FILENAME
    write_json_atomic(path, layout.to_json_dict())
    return path


def tile_path(directory: str | Path, layout: TileLayout, x: int, y: int) -> Path:
    """``directory/{zoom}/{x}/{y}.{format}``."""
    return Path(directory) / str(layout.zoom) / str(int(x)) / f"{int(y)}.{layout.format}"


def mask_path(directory: str | Path, layout: TileLayout, x: int, y: int) -> Path:
    """``directory/{zoom}/{x}/{y}.mask.png``: the validity mask of a partly covered tile of a JPEG layout."""
    return Path(directory) / str(layout.zoom) / str(int(x)) / f"{int(y)}.mask.png"


def _encode(image: np.ndarray, fmt: str, where: Path) -> bytes:
    params = (
        [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]
    )
    ok, buf = cv2.imencode("." + fmt, image, params)
    if not ok:
        raise ValueError(f"{where}: cannot encode the tile as {fmt}")
    return buf.tobytes()


def write_tile(
    directory: str | Path,
    layout: TileLayout,
    x: int,
    y: int,
    rgb: np.ndarray,
    valid: np.ndarray | None = None,
) -> Path | None:
    """Writes one tile atomically, with deterministic bytes (fixed JPEG quality / PNG compression).

    This is the writer for anything that produces tiles (the importer, a renderer); write the layout with
    :func:`write_layout` when done.

    Args:
        directory: the tile folder.
        layout: its layout.
        x: tile index east, 0 <= x < 2**zoom.
        y: tile index south, 0 <= y < 2**zoom.
        rgb: shape (T, T, 3) uint8 RGB, T = layout.tile_size_px; row 0 is the north edge.
        valid: shape (T, T) bool, or None for all valid. A partly valid tile is stored with its validity (PNG
            alpha or JPEG mask file, module docstring) and black where invalid; a tile without any valid pixel is
            not stored (an existing one is removed), since a missing tile means no imagery.

    Returns:
        The tile's path, or None when nothing was stored.
    """
    ts = layout.tile_size_px
    n = layout.tiles_per_axis
    if not (0 <= x < n and 0 <= y < n):
        raise ValueError(f"write_tile: tile ({x}, {y}) outside 0..{n - 1} of zoom {layout.zoom}")
    rgb = np.asarray(rgb)
    if rgb.shape != (ts, ts, 3) or rgb.dtype != np.uint8:
        raise ValueError(
            f"write_tile: rgb of tile ({x}, {y}) must be ({ts}, {ts}, 3) uint8, got {rgb.shape} {rgb.dtype}"
        )
    path = tile_path(directory, layout, x, y)
    mpath = mask_path(directory, layout, x, y)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.shape != (ts, ts):
            raise ValueError(f"write_tile: valid of tile ({x}, {y}) must be ({ts}, {ts}), got {valid.shape}")
        if not valid.any():
            path.unlink(missing_ok=True)
            mpath.unlink(missing_ok=True)
            return None
        if valid.all():
            valid = None
    if valid is None:
        write_bytes_atomic(path, _encode(bgr, layout.format, path))
        mpath.unlink(missing_ok=True)
        return path
    bgr[~valid] = 0
    if layout.format == "png":
        alpha = np.where(valid, np.uint8(_VALID), np.uint8(0))
        write_bytes_atomic(path, _encode(np.dstack([bgr, alpha]), "png", path))
        mpath.unlink(missing_ok=True)
    else:  # mask first: a reader never sees the black of a new partial tile without its mask
        write_bytes_atomic(mpath, _encode(np.where(valid, np.uint8(_VALID), np.uint8(0)), "png", mpath))
        write_bytes_atomic(path, _encode(bgr, "jpg", path))
    return path


def read_tile_rgba(directory: str | Path, layout: TileLayout, x: int, y: int) -> np.ndarray | None:
    """Reads one tile file with its validity.

    Returns:
        shape (T, T, 4) uint8 RGBA, alpha 255 = valid and 0 = no imagery (colour zero there), or None when the
        tile is missing or unreadable (unreadable: with a :class:`TileWarning` naming the file).
    """
    path = tile_path(directory, layout, x, y)
    if not path.is_file():
        return None
    ts = layout.tile_size_px
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        warnings.warn(f"{path}: cannot decode tile (corrupt or unsupported); treated as missing", TileWarning, 2)
        return None
    if img.dtype != np.uint8 or img.shape[:2] != (ts, ts) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        warnings.warn(
            f"{path}: tile is {img.shape} {img.dtype}, expected ({ts}, {ts}) uint8 grey, RGB or RGBA; treated as "
            "missing",
            TileWarning,
            2,
        )
        return None
    if img.ndim == 2:
        rgba = cv2.cvtColor(img, cv2.COLOR_GRAY2RGBA)
    elif img.shape[2] == 3:
        rgba = cv2.cvtColor(img, cv2.COLOR_BGR2RGBA)
    else:
        rgba = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
        rgba[..., 3] = np.where(rgba[..., 3] >= 128, np.uint8(_VALID), np.uint8(0))
    mpath = mask_path(directory, layout, x, y)
    if mpath.is_file():
        mask = cv2.imread(str(mpath), cv2.IMREAD_GRAYSCALE)
        if mask is None or mask.shape != (ts, ts):
            warnings.warn(f"{mpath}: unreadable tile mask; tile {path} treated as missing", TileWarning, 2)
            return None
        rgba[..., 3] &= np.where(mask >= 128, np.uint8(_VALID), np.uint8(0))
    rgba[rgba[..., 3] == 0] = 0
    return rgba


def tile_pixel_latlon(layout: TileLayout, x: int, y: int) -> tuple[np.ndarray, np.ndarray]:
    """Latitudes of the pixel rows and longitudes of the pixel columns of tile (x, y), at pixel centres.

    For renderers: pixel (row i, column j) of the tile is at ``(lat_deg[i], lon_deg[j])``.

    Returns:
        lat_deg: shape (T,) float64, north to south; lon_deg: shape (T,) float64, west to east.
    """
    ts = layout.tile_size_px
    i = np.arange(ts, dtype=np.float64)
    lat, _ = global_px_to_latlon(np.full(ts, x * ts, np.float64), y * ts + i, layout.zoom, ts)
    _, lon = global_px_to_latlon(x * ts + i, np.full(ts, y * ts, np.float64), layout.zoom, ts)
    return np.asarray(lat, np.float64), np.asarray(lon, np.float64)


def tiles_covering(
    zoom: int, lat_min_deg: float, lon_min_deg: float, lat_max_deg: float, lon_max_deg: float
) -> TileBounds:
    """The tiles of ``zoom`` that cover a latitude/longitude box (clipped to the world)."""
    tx, ty = latlon_to_tile(np.array([lat_max_deg, lat_min_deg]), np.array([lon_min_deg, lon_max_deg]), zoom)
    n = (1 << zoom) - 1
    x0, x1 = (int(np.clip(math.floor(v), 0, n)) for v in tx)
    y0, y1 = (int(np.clip(math.floor(v), 0, n)) for v in ty)
    return TileBounds(x0, y0, x1, y1)


class CacheInfo(NamedTuple):
    """Counters of a :class:`TileSource` cache, like functools' ``cache_info()``."""

    hits: int
    misses: int
    maxsize: int
    currsize: int


class TileSource:
    """Reads the tiles of a folder on demand, with an LRU cache of decoded (and reduced) tiles.

    A missing tile (or a tile outside the world, or an unreadable one, which warns) reads as zeros with alpha 0.
    The cache assumes the folder does not change while the source is in use (call :meth:`clear_cache` if it does).
    Thread-safe.

    Args:
        directory: the tile folder (with ``layout.json``).
        cache_tiles: how many decoded tiles to keep; an entry is one tile at one reduction level. 0 disables.
    """

    def __init__(self, directory: str | Path, cache_tiles: int = 256):
        if cache_tiles < 0:
            raise ValueError(f"TileSource: cache_tiles={cache_tiles} must be >= 0")
        self.directory = Path(directory)
        self._layout = read_layout(self.directory)
        self._cache_tiles = int(cache_tiles)
        self._cache: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()
        self._lock = threading.RLock()
        self._hits = 0
        self._misses = 0
        ts = self._layout.tile_size_px
        self._max_level = ts.bit_length() - 1 - 2  # keep reduced tiles >= 4 px
        self._empty: dict[int, np.ndarray] = {}
        for level in range(self._max_level + 1):
            empty = np.zeros((ts >> level, ts >> level, 4), np.uint8)
            empty.setflags(write=False)
            self._empty[level] = empty

    @property
    def layout(self) -> TileLayout:
        return self._layout

    @property
    def max_level(self) -> int:
        """The coarsest reduction level served by :meth:`read_level`."""
        return self._max_level

    def read_level(self, x: int, y: int, level: int = 0) -> np.ndarray:
        """Tile (x, y) box-reduced by ``2**level``, read-only shape (T, T, 4) uint8 RGBA, T = tile size >> level.

        Alpha is 255 where valid, 0 where not (colour 0 there); a missing tile is all zeros.
        """
        if not 0 <= level <= self._max_level:
            raise ValueError(f"TileSource.read_level: level {level} outside 0..{self._max_level}")
        key = (int(x), int(y), int(level))
        with self._lock:
            tile = self._cache.get(key)
            if tile is not None:
                self._cache.move_to_end(key)
                self._hits += 1
                return tile
            self._misses += 1
            if level == 0:
                n = self._layout.tiles_per_axis
                rgba = read_tile_rgba(self.directory, self._layout, x, y) if (0 <= x < n and 0 <= y < n) else None
                tile = self._empty[0] if rgba is None else rgba
            else:
                base = self.read_level(x, y, 0)
                tile = self._empty[level] if base is self._empty[0] else box_reduce(base, level)
            if tile is not self._empty[level]:
                tile.setflags(write=False)
            if self._cache_tiles > 0:
                self._cache[key] = tile
                while len(self._cache) > self._cache_tiles:
                    self._cache.popitem(last=False)
            return tile

    def read_tile(self, x: int, y: int) -> tuple[np.ndarray, np.ndarray]:
        """Tile (x, y) as (rgb (T, T, 3) uint8, valid (T, T) bool); a missing tile is zeros, all invalid."""
        rgba = self.read_level(x, y, 0)
        return rgba[..., :3], rgba[..., 3] == _VALID

    def cache_info(self) -> CacheInfo:
        """Hits, misses, capacity and size of the decoded-tile cache."""
        with self._lock:
            return CacheInfo(self._hits, self._misses, self._cache_tiles, len(self._cache))

    def clear_cache(self) -> None:
        """Empties the cache and resets its counters (e.g. after the folder changed)."""
        with self._lock:
            self._cache.clear()
            self._hits = self._misses = 0

    def crop(
        self, lat_deg: float, lon_deg: float, bearing_deg: float, mpp: float, size_px: int | tuple[int, int]
    ) -> AerialCrop:
        """:func:`geoloc.aerial.crop.crop` of this source: ``bearing_deg`` points up, centre at ((W-1)/2, (H-1)/2)."""
        return _crop(self, lat_deg, lon_deg, bearing_deg, mpp, size_px)

    def crop_local(
        self, frame: LocalFrame, x_m: float, y_m: float, yaw_rad: float, mpp: float, size_px: int | tuple[int, int]
    ) -> AerialCrop:
        """:func:`geoloc.aerial.crop.crop_local` of this source: the crop at a pose of a local world frame."""
        return _crop_local(self, frame, x_m, y_m, yaw_rad, mpp, size_px)
