"""Metric, oriented crops of aerial imagery: an image of exactly the requested size, centred on a point.

Orientation and pixel mapping (docs/formats/tiles.md): the crop is rotated so that the **bearing points up** in the
image (towards -v) and the bearing's left towards -u; the crop centre, the requested point, is at
``((W - 1) / 2, (H - 1) / 2)`` in the ``uv`` convention (u right, v down, integer coordinates at pixel centres).
With the centre pixel ``(cu, cv)``, the bearing ``b`` and ``mpp`` metres per pixel, a crop pixel maps to east and
north metres relative to the centre:

    east_m  = mpp * ( cos(b) * (u - cu) - sin(b) * (v - cv))
    north_m = mpp * (-sin(b) * (u - cu) - cos(b) * (v - cv))

Scale: ``mpp`` is true ground metres per pixel at the crop's latitude, in the spherical model of Web Mercator that
:func:`geoloc.geo.meters_per_pixel` uses (a tile pixel covers ``meters_per_pixel(lat, zoom)`` metres). The scale of
Web Mercator varies as ``1/cos(lat)``; the crop uses the scale at its centre for all its pixels, which over a crop
of 100 m is off by ``tan(lat) * 50 m / 6378 km``, under 1e-5 relative (0.5 mm at the crop's edge) below 60 degrees
of latitude: negligible. The spherical model's own difference to the WGS84 ellipsoid (up to a few tenths of a
percent, see :mod:`geoloc.geo`) cancels when imagery and vehicle go through the same projection.

Resampling: one bilinear ``cv2.warpAffine`` from a mosaic of only the tiles that the crop's footprint touches.
When the crop downsamples (a crop pixel spans ``scale > 1`` tile pixels) the tiles are first reduced by a power of
two ``f <= scale / 2`` (exact box averaging of aligned ``f x f`` blocks, cached per tile by the tile source), then
blurred with a Gaussian so that the whole chain (box, blur, bilinear) has the variance of a Gaussian prefilter of
sigma ``scale / 2`` tile pixels (:func:`reduction_plan`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Protocol

import cv2
import numpy as np

from geoloc.geo import LocalFrame, latlon_to_global_px, meters_per_pixel, yaw_rad_to_bearing_deg

if TYPE_CHECKING:
    from geoloc.aerial.tiles import TileLayout

__all__ = [
    "AerialCrop",
    "TileReader",
    "crop",
    "crop_local",
    "en_from_uv_affine",
    "invert_affine",
    "reduction_plan",
    "box_reduce",
    "antialias_blur",
    "MAX_CROP_TILES",
    "MAX_LAT_DEG",
]

#: A crop that would need more tiles than this raises (import the imagery at a coarser zoom instead).
MAX_CROP_TILES = 4096
#: Web Mercator's latitude limit, degrees.
MAX_LAT_DEG = 85.0511

_VALID = 255  # alpha value of a valid pixel in the RGBA arrays that carry imagery and validity together


def en_from_uv_affine(bearing_deg: float, mpp: float, height_px: int, width_px: int) -> np.ndarray:
    """The affine map ``A_en_uv`` from crop pixels to metres east/north of the crop centre.

    Args:
        bearing_deg: direction that points up in the image (towards -v), clockwise from north, degrees.
        mpp: metres per pixel.
        height_px: crop height H.
        width_px: crop width W.

    Returns:
        shape (2, 3) float64: ``[east_m, north_m] = A_en_uv @ [u, v, 1]``; ``((W-1)/2, (H-1)/2)`` maps to (0, 0).
    """
    b = math.radians(bearing_deg)
    c, s = math.cos(b), math.sin(b)
    cu, cv = (width_px - 1) / 2.0, (height_px - 1) / 2.0
    lin = mpp * np.array([[c, -s], [-s, -c]])
    return np.hstack([lin, -lin @ np.array([[cu], [cv]])])


def invert_affine(A: np.ndarray) -> np.ndarray:
    """Inverse of a (2, 3) affine map ``y = A @ [x, 1]``, shape (2, 3)."""
    lin_inv = np.linalg.inv(A[:, :2])
    return np.hstack([lin_inv, -lin_inv @ A[:, 2:3]])


@dataclass(frozen=True, eq=False)
class AerialCrop:
    """An aerial image of a square or rectangular patch of ground, centred on a point and rotated by a bearing.

    Attributes:
        image: shape (H, W, 3) uint8 RGB; zero where ``valid`` is False.
        valid: shape (H, W) bool: the pixel was interpolated from imagery only (no missing tile or pixel
            contributes more than 0.2 % of its value: validity is an 8-bit channel resampled with the colours).
        mpp: ground metres per pixel.
        lat_deg: latitude of the crop centre ``((W-1)/2, (H-1)/2)``, degrees.
        lon_deg: longitude of the crop centre, degrees.
        bearing_deg: the direction that points up in the image (towards -v), clockwise from north, degrees.

    Frames: ``uv`` pixels (u right, v down, integer = pixel centre); ``en``: metres east and north of the centre
    (the local metric frame around the centre); ``body``: metres forward (along the bearing) and left of the
    centre, which is the vehicle's body frame (x forward, y left) translated to the centre when the crop is taken
    at the vehicle's position and heading.
    """

    image: np.ndarray
    valid: np.ndarray
    mpp: float
    lat_deg: float
    lon_deg: float
    bearing_deg: float

    def __post_init__(self):
        img = np.asarray(self.image)
        valid = np.asarray(self.valid)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"AerialCrop.image: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
        if valid.shape != img.shape[:2] or valid.dtype != np.bool_:
            raise ValueError(f"AerialCrop.valid: expected {img.shape[:2]} bool, got {valid.shape} {valid.dtype}")
        if not (math.isfinite(self.mpp) and self.mpp > 0):
            raise ValueError(f"AerialCrop.mpp={self.mpp!r}: must be finite and > 0")
        img.setflags(write=False)
        valid.setflags(write=False)
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "valid", valid)

    @property
    def height_px(self) -> int:
        return int(self.image.shape[0])

    @property
    def width_px(self) -> int:
        return int(self.image.shape[1])

    @property
    def centre_uv(self) -> tuple[float, float]:
        """Pixel coordinates ``((W-1)/2, (H-1)/2)`` of the crop centre."""
        return (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0

    @cached_property
    def A_en_uv(self) -> np.ndarray:
        """Shape (2, 3): ``[east_m, north_m] = A_en_uv @ [u, v, 1]``, metres relative to the crop centre."""
        return en_from_uv_affine(self.bearing_deg, self.mpp, self.height_px, self.width_px)

    @cached_property
    def A_uv_en(self) -> np.ndarray:
        """Shape (2, 3): ``[u, v] = A_uv_en @ [east_m, north_m, 1]``, the inverse of :attr:`A_en_uv`."""
        return invert_affine(self.A_en_uv)

    @cached_property
    def A_body_uv(self) -> np.ndarray:
        """Shape (2, 3): ``[forward_m, left_m] = A_body_uv @ [u, v, 1]``; forward is -v, left is -u."""
        cu, cv = self.centre_uv
        m = self.mpp
        return np.array([[0.0, -m, m * cv], [-m, 0.0, m * cu]])

    def uv_to_en(self, uv_px: np.ndarray) -> np.ndarray:
        """Crop pixels, shape (N, 2), to metres east/north of the centre, shape (N, 2)."""
        uv = np.asarray(uv_px, np.float64)
        return uv @ self.A_en_uv[:, :2].T + self.A_en_uv[:, 2]

    def en_to_uv(self, en_m: np.ndarray) -> np.ndarray:
        """Metres east/north of the centre, shape (N, 2), to crop pixels, shape (N, 2)."""
        en = np.asarray(en_m, np.float64)
        return en @ self.A_uv_en[:, :2].T + self.A_uv_en[:, 2]


class TileReader(Protocol):
    """What :func:`crop` needs from a tile source (implemented by :class:`geoloc.aerial.tiles.TileSource`)."""

    @property
    def layout(self) -> TileLayout: ...

    @property
    def max_level(self) -> int:
        """The coarsest reduction level ``L`` that :meth:`read_level` serves (tile size divisible by ``2**L``)."""
        ...

    def read_level(self, x: int, y: int, level: int) -> np.ndarray:
        """Tile (x, y) box-reduced by ``2**level``: shape (T, T, 4) uint8 RGBA with T = tile size >> level.

        Alpha is 255 where valid and 0 where not; a missing tile is all zeros.
        """
        ...


def reduction_plan(scale: float, max_level: int) -> tuple[int, float]:
    """How to prefilter a source for sampling it every ``scale`` source pixels (``scale > 1`` downsamples).

    The source is box-reduced by ``f = 2**level <= scale / 2`` and then blurred with ``sigma_px`` (in reduced pixels),
    so that box (variance f^2/12), blur and the final bilinear interpolation (variance about 1/6 of a reduced pixel
    squared, times f^2) add up to the variance of a Gaussian of sigma ``scale / 2`` source pixels.

    Args:
        scale: source pixels per output pixel.
        max_level: the coarsest level available.

    Returns:
        (level, sigma_px); sigma_px is 0 when no blur is needed (upsampling or an exact power-of-two reduction).
    """
    if scale <= 1.0:
        return 0, 0.0
    # box-reduce to at most half the scale (the box alone lets too much of what lies beyond Nyquist through)
    level = max(0, min(int(math.floor(math.log2(scale) + 1e-12)) - 1, max_level))
    residual = scale / 2.0**level
    sigma_px = 0.5 * math.sqrt(max(residual * residual - 1.0, 0.0))
    return level, (sigma_px if sigma_px >= 0.15 else 0.0)


def box_reduce(image: np.ndarray, level: int) -> np.ndarray:
    """Averages aligned ``2**level`` blocks: shape (H, W, C) -> (H / 2**level, W / 2**level, C), same dtype.

    Reduced pixel ``i`` has its centre at source coordinate ``f * i + (f - 1) / 2`` (f = 2**level).

    Raises:
        ValueError: H or W is not divisible by 2**level.
    """
    if level == 0:
        return image
    f = 1 << level
    h, w = image.shape[:2]
    if h % f or w % f:
        raise ValueError(f"box_reduce: size {w}x{h} is not divisible by {f}")
    return cv2.resize(image, (w // f, h // f), interpolation=cv2.INTER_AREA)


def antialias_blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of sigma ``sigma_px`` with zero borders (pixels beyond the edge count as invalid)."""
    radius = _blur_radius_px(sigma_px)
    if radius == 0:
        return image
    return cv2.GaussianBlur(image, (2 * radius + 1, 2 * radius + 1), sigma_px, borderType=cv2.BORDER_CONSTANT)


def _blur_radius_px(sigma_px: float) -> int:
    return int(math.ceil(3.0 * sigma_px)) if sigma_px > 0.0 else 0


def _size_hw(size_px: int | tuple[int, int]) -> tuple[int, int]:
    if isinstance(size_px, int | np.integer):
        h = w = int(size_px)
    else:
        h, w = (int(s) for s in size_px)
    if h <= 0 or w <= 0:
        raise ValueError(f"crop: size_px={size_px!r} must be positive (an int, or (height, width))")
    return h, w


def crop(
    tiles: TileReader,
    lat_deg: float,
    lon_deg: float,
    bearing_deg: float,
    mpp: float,
    size_px: int | tuple[int, int],
) -> AerialCrop:
    """Crops the tiles around a point, rotated so that ``bearing_deg`` points up (see the module docstring).

    Args:
        tiles: the tile source (:class:`geoloc.aerial.tiles.TileSource`).
        lat_deg: latitude of the crop centre, degrees.
        lon_deg: longitude of the crop centre, degrees.
        bearing_deg: the direction that points up (-v) in the crop, clockwise from north, degrees.
        mpp: ground metres per crop pixel at ``lat_deg``.
        size_px: the crop's size: an int for a square crop, or (height, width).

    Returns:
        The crop; pixels that need a missing tile or pixel are zero and ``valid`` False.

    Raises:
        ValueError: non-finite or non-positive arguments, a latitude beyond MAX_LAT_DEG, or a crop that needs more
            than MAX_CROP_TILES tiles.
    """
    h, w = _size_hw(size_px)
    for name, value in (("lat_deg", lat_deg), ("lon_deg", lon_deg), ("bearing_deg", bearing_deg), ("mpp", mpp)):
        if not math.isfinite(value):
            raise ValueError(f"crop: {name}={value!r} must be finite")
    if mpp <= 0:
        raise ValueError(f"crop: mpp={mpp!r} must be > 0")
    if abs(lat_deg) > MAX_LAT_DEG:
        raise ValueError(f"crop: lat_deg={lat_deg!r} is beyond Web Mercator's +-{MAX_LAT_DEG} degrees")
    layout = tiles.layout
    zoom, tile_px = layout.zoom, layout.tile_size_px
    u0_px, v0_px = (float(c) for c in latlon_to_global_px(lat_deg, lon_deg, zoom, tile_px))
    tile_mpp = float(meters_per_pixel(lat_deg, zoom, tile_px))
    scale = mpp / tile_mpp  # tile pixels per crop pixel
    level, sigma_px = reduction_plan(scale, tiles.max_level)
    f = 1 << level
    tile_f = tile_px >> level

    # crop uv -> global pixels of the reduced level: p_f = (p_0 - (f - 1) / 2) / f
    A_en_uv = en_from_uv_affine(bearing_deg, mpp, h, w)
    A_px_uv = np.diag([1.0 / tile_mpp, -1.0 / tile_mpp]) @ A_en_uv
    A_px_uv[:, 2] += (u0_px, v0_px)
    A_f_uv = A_px_uv.copy()
    A_f_uv[:, 2] -= (f - 1) / 2.0
    A_f_uv /= f

    # footprint: the crop rectangle grown by the reach of bilinear + blur, in reduced pixels
    reach_f = 2.0 + _blur_radius_px(sigma_px)
    grow_uv = reach_f / (scale / f)
    half_u, half_v = w / 2.0 + grow_uv, h / 2.0 + grow_uv
    centre_f = A_f_uv @ np.array([(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
    axis_u, axis_v = A_f_uv[:, 0], A_f_uv[:, 1]
    corners = centre_f + np.array([su * half_u * axis_u + sv * half_v * axis_v for su in (-1, 1) for sv in (-1, 1)])
    tx0, ty0 = np.floor((corners.min(axis=0) + 0.5) / tile_f).astype(int)
    tx1, ty1 = np.floor((corners.max(axis=0) + 0.5) / tile_f).astype(int)
    n_tiles = (tx1 - tx0 + 1) * (ty1 - ty0 + 1)
    if n_tiles > MAX_CROP_TILES:
        raise ValueError(
            f"crop: {w}x{h} px at {mpp} m/px spans {n_tiles} tiles of zoom {zoom} (limit {MAX_CROP_TILES}); "
            "use tiles of a coarser zoom"
        )

    # only the tiles that the rotated footprint touches (separating axes: the tile grid's and the crop's)
    gx, gy = np.meshgrid(np.arange(tx0, tx1 + 1), np.arange(ty0, ty1 + 1))
    tile_centres = np.stack([gx, gy], axis=-1) * tile_f + (tile_f / 2.0 - 0.5) - centre_f
    needed = np.ones(gx.shape, bool)
    for axis, half in ((axis_u, half_u), (axis_v, half_v)):
        length = float(np.hypot(*axis))
        n = axis / length
        needed &= np.abs(tile_centres @ n) <= half * length + 0.5 * tile_f * (abs(n[0]) + abs(n[1]))

    mosaic = np.zeros(((ty1 - ty0 + 1) * tile_f, (tx1 - tx0 + 1) * tile_f, 4), np.uint8)
    for iy, ix in zip(*np.nonzero(needed), strict=True):
        tile = tiles.read_level(int(tx0 + ix), int(ty0 + iy), level)
        mosaic[iy * tile_f : (iy + 1) * tile_f, ix * tile_f : (ix + 1) * tile_f] = tile
    mosaic = antialias_blur(mosaic, sigma_px)

    M = A_f_uv.copy()
    M[:, 2] -= (tx0 * tile_f, ty0 * tile_f)
    out = cv2.warpAffine(
        mosaic, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    valid = out[..., 3] == _VALID
    image = np.ascontiguousarray(out[..., :3])
    image[~valid] = 0
    return AerialCrop(image, valid, float(mpp), float(lat_deg), float(lon_deg), float(bearing_deg) % 360.0)


def crop_local(
    tiles: TileReader,
    frame: LocalFrame,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    mpp: float,
    size_px: int | tuple[int, int],
) -> AerialCrop:
    """:func:`crop` at a pose of a local ``world`` frame (x east, y north, yaw east = 0 counter-clockwise).

    The pose's heading points up in the crop. ``mpp`` is ground metres per pixel; the world frame's metres
    agree with them to the frame's documented distortion (:mod:`geoloc.geo`), so ``A_en_uv`` maps crop pixels to
    world offsets from ``(x_m, y_m)`` to that accuracy.
    """
    lat, lon = frame.to_geo(x_m, y_m)
    return crop(tiles, float(lat), float(lon), float(yaw_rad_to_bearing_deg(yaw_rad)), mpp, size_px)
