"""Ground inputs and feature lifting (paper III-B): lidar points projected into every camera of the rig, image
features sampled bilinearly where a point is visible, mean-pooled over the cameras that see it.

:func:`prepare_ground` does the geometry once per frame, without learning (so a training cache can hold it):
images resized to the model's input size, lidar points moved into the body frame (``Rig.T_body_lidar``; motion
within the sweep as the reader gives it), kept within the grid's reach, thinned on a voxel grid, projected into
each camera through the intrinsics' own ``project``; a point counts as seen by a camera when it is in front of
it, inside the image and inside the camera's valid image area (the fisheyes' lens circle: pixels that
``unproject`` accepts). Points no camera sees are dropped. :func:`lift_features` then samples the feature maps.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from geoloc.geometry import inv_T, transform_points
from geoloc.types import Camera, LidarScan, Rig

__all__ = ["GroundInput", "resized_size", "image_area_mask", "prepare_ground", "lift_features"]


@dataclass(frozen=True, eq=False)
class GroundInput:
    """What the ground branch needs of one frame.

    Attributes:
        camera_names: the cameras used, shape (n_cam,).
        images: per camera uint8 RGB resized to the model's input, shape (h_i, w_i, 3).
        xy_body_m: shape (N, 2) float32: the kept lidar points' x (forward) and y (left) in the body frame.
        z_body_m: shape (N,) float32: their height in the body frame.
        intensity: shape (N,) float32: their lidar intensity.
        grid_uv: shape (n_cam, N, 2) float32: each point's position in each image as grid_sample coordinates
            (-1..1, align_corners=False), independent of the image's resolution.
        seen: shape (n_cam, N) bool: the camera sees the point.
    """

    camera_names: tuple[str, ...]
    images: tuple[np.ndarray, ...]
    xy_body_m: np.ndarray
    z_body_m: np.ndarray
    intensity: np.ndarray
    grid_uv: np.ndarray
    seen: np.ndarray

    @property
    def n_points(self) -> int:
        return int(self.xy_body_m.shape[0])


def resized_size(width_px: int, height_px: int, target_pixels: int) -> tuple[int, int]:
    """(w, h) of an image scaled to about ``target_pixels`` pixels (never enlarged)."""
    s = min(1.0, math.sqrt(target_pixels / float(width_px * height_px)))
    return max(8, round(width_px * s)), max(8, round(height_px * s))


def image_area_mask(camera: Camera, size_wh: tuple[int, int]) -> np.ndarray:
    """Pixels of a (resized) image whose centres look through the lens: shape (h, w) bool.

    Pinhole images are valid everywhere; MEI fisheyes only inside the lens circle (``unproject`` accepts).
    """
    w, h = size_wh
    intr = camera.intrinsics
    if not hasattr(intr, "xi"):
        return np.ones((h, w), bool)
    sx, sy = intr.width_px / w, intr.height_px / h
    uu, vv = np.meshgrid((np.arange(w) + 0.5) * sx - 0.5, (np.arange(h) + 0.5) * sy - 0.5)
    _, ok = intr.unproject(np.stack([uu.ravel(), vv.ravel()], axis=1))
    return ok.reshape(h, w)


@functools.lru_cache(maxsize=64)
def _cached_area_mask(intrinsics, size_wh: tuple[int, int]) -> np.ndarray:
    """:func:`image_area_mask` per intrinsics and size (intrinsics are frozen, hence hashable)."""
    return image_area_mask(Camera("", intrinsics, np.eye(4)), size_wh)


def _voxel_keep(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices of the first point in each voxel (in input order)."""
    k = np.floor(points * (1.0 / voxel_m)).astype(np.int64)
    k += 1 << 20  # voxel indices within +-1e6 (+-350 km at 0.35 m): one 63-bit key of three 21-bit fields
    key = (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]
    _, first = np.unique(key, return_index=True)
    first.sort()
    return first


def prepare_ground(
    images: dict[str, np.ndarray],
    scan: LidarScan,
    rig: Rig,
    *,
    reach_m: float,
    target_pixels: int,
    voxel_m: float,
    max_points: int,
    rng: np.random.Generator | None = None,
) -> GroundInput:
    """The ground branch's input of one frame.

    Args:
        images: camera name -> RGB uint8 image at the camera's calibrated size (grey images are repeated to RGB).
        scan: the lidar sweep, points in the lidar frame.
        rig: the drive's calibration.
        reach_m: keep points with sqrt(x^2 + y^2) <= reach_m in the body frame (the grid's half-diagonal).
        target_pixels: each image is resized to about this many pixels.
        voxel_m: keep one point per voxel of this edge (0: keep all).
        max_points: at most this many points, a uniform draw (from ``rng``, default seeded by the scan time).
        rng: generator for that draw.

    Returns:
        The ground input; cameras without an image are skipped.

    Raises:
        ValueError: no camera of the rig has an image.
    """
    cams = [c for c in rig.cameras if c.name in images]
    if not cams:
        raise ValueError(f"no image for any camera of the rig ({[c.name for c in rig.cameras]})")
    pts = transform_points(rig.T_body_lidar, scan.points_lidar.astype(np.float64))
    inten = scan.intensity
    near = np.hypot(pts[:, 0], pts[:, 1]) <= reach_m
    pts, inten = pts[near], inten[near]
    if voxel_m > 0 and len(pts):
        keep = _voxel_keep(pts, voxel_m)
        pts, inten = pts[keep], inten[keep]

    resized, grid_uv, seen = [], [], []
    for cam in cams:
        img = images[cam.name]
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        intr = cam.intrinsics
        size = resized_size(intr.width_px, intr.height_px, target_pixels)
        if (img.shape[1], img.shape[0]) != (intr.width_px, intr.height_px):
            raise ValueError(
                f"camera {cam.name}: image is {img.shape[1]}x{img.shape[0]}, calibration says "
                f"{intr.width_px}x{intr.height_px}"
            )
        resized.append(cv2.resize(img, size, interpolation=cv2.INTER_AREA) if size != img.shape[1::-1] else img)
        uv, ok = intr.project(transform_points(inv_T(cam.T_body_cam), pts))
        gx = (uv[:, 0] + 0.5) / intr.width_px * 2.0 - 1.0
        gy = (uv[:, 1] + 0.5) / intr.height_px * 2.0 - 1.0
        mask = _cached_area_mask(cam.intrinsics, size)
        w, h = size
        iu = np.clip(np.floor((gx + 1.0) / 2.0 * w), 0, w - 1).astype(np.int64)
        iv = np.clip(np.floor((gy + 1.0) / 2.0 * h), 0, h - 1).astype(np.int64)
        ok = ok & mask[iv, iu]
        grid_uv.append(np.stack([gx, gy], axis=1))
        seen.append(ok)
    seen_a = np.stack(seen)
    any_seen = seen_a.any(axis=0)
    idx = np.flatnonzero(any_seen)
    if len(idx) > max_points:
        rng = rng if rng is not None else np.random.default_rng(int(scan.t_s * 1000) % (2**32))
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    grid_uv_a = np.clip(np.nan_to_num(np.stack(grid_uv)[:, idx], nan=-2.0), -2.0, 2.0).astype(np.float32)
    return GroundInput(
        camera_names=tuple(c.name for c in cams),
        images=tuple(resized),
        xy_body_m=pts[idx, :2].astype(np.float32),
        z_body_m=pts[idx, 2].astype(np.float32),
        intensity=np.asarray(inten[idx], np.float32),
        grid_uv=grid_uv_a,
        seen=seen_a[:, idx],
    )


def lift_features(feature_maps: list[torch.Tensor], grid_uv: torch.Tensor, seen: torch.Tensor) -> torch.Tensor:
    """Per-point features: bilinear samples of each camera's feature map, mean-pooled over the cameras that see
    the point.

    Args:
        feature_maps: per camera, shape (c, h_i, w_i).
        grid_uv: shape (n_cam, N, 2), grid_sample coordinates.
        seen: shape (n_cam, N) bool.

    Returns:
        shape (N, c).
    """
    total = None
    for i, fmap in enumerate(feature_maps):
        s = F.grid_sample(fmap[None], grid_uv[i][None, None], mode="bilinear", align_corners=False)  # (1, c, 1, N)
        s = s[0, :, 0].T * seen[i, :, None].to(fmap.dtype)
        total = s if total is None else total + s
    count = seen.sum(dim=0).clamp(min=1).to(total.dtype)
    return total / count[:, None]
