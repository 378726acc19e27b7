"""Training samples (paper IV-B): a cached frame, an aerial crop around its ground-truth pose with the positive
hypothesis placed exactly on the hypothesis grid, and the paper's augmentations.

For a sample, with the ground-truth pose (x, y, psi), a rotation hypothesis ``r_k`` and a shift (dv, du) in
pixels (uniform within ``shift_frac * h_A``, the paper's random shift of the aerial centre), plus a random
rotation ``beta`` of the whole scene (aerial image and lidar together) and a random mirror:

- the crop is taken with heading ``psi - r_k - beta`` up, centred so that the vehicle sits at crop pixel
  ``centre + (du, dv)``;
- the lidar points are turned by ``beta`` (then mirrored with the crop), so hypothesis ``(r_k, dv, du)`` (for a
  mirrored sample ``(-r_k, dv, -du)``; the rotation set is symmetric) is exactly the ground truth;
- colour jitter on the aerial and the ground images;
- with accumulation (``model.accumulate_s``), the earlier frames of the window are moved into the frame's body
  frame by the ground truth's relative motion perturbed by an estimator-sized error, turned and mirrored with it,
  and lifted into the same grid (some samples get fewer of them, down to none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from geoloc.aerial import TileSource
from geoloc.geo import LocalFrame
from geoloc.geometry import rot_z
from geoloc.model.accumulation import noisy_relative_xy_yaw, window_indices
from geoloc.model.config import ModelConfig
from geoloc.model.registration import PointSet, aerial_batch, ground_batch
from geoloc.train.cache import CachedDrive, load_ground

__all__ = ["AugmentConfig", "Sample", "SampleMaker", "colour_jitter"]


@dataclass
class AugmentConfig:
    """Augmentations of training samples.

    Attributes:
        shift_frac: the positive is shifted from the crop centre by up to this share of h_A, each axis (paper 0.4).
        rotate: random rotation of aerial image and lidar together.
        flip: random mirror of aerial image and lidar together.
        colour_jitter: strength of brightness, contrast, saturation and per-channel gain jitter (0: none).
        accumulate_keep: with accumulation (``model.accumulate_s``), the share of samples that get every earlier
            frame of the window; the others get a uniform draw of fewer, down to none (a drive's first frames, a
            frame after a gap).
        accumulate_noise_m_per_s: the relative motion that moves an earlier frame is perturbed by a position error
            of this sigma per second of separation, each axis (what an estimator's relative motion is off by) ...
        accumulate_noise_deg_per_s: ... and a yaw error of this sigma.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "shift_frac": "[0, 1]",
        "colour_jitter": ">=0",
        "accumulate_keep": "[0, 1]",
        "accumulate_noise_m_per_s": ">=0",
        "accumulate_noise_deg_per_s": ">=0",
    }

    shift_frac: float = 0.4
    rotate: bool = True
    flip: bool = True
    colour_jitter: float = 0.2
    accumulate_keep: float = 0.7
    accumulate_noise_m_per_s: float = 0.05
    accumulate_noise_deg_per_s: float = 0.1


def colour_jitter(image: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """Random brightness, contrast, saturation and per-channel gains of a uint8 RGB image."""
    if strength <= 0:
        return image
    x = image.astype(np.float32) / 255.0
    x = x * rng.uniform(1 - strength / 2, 1 + strength / 2, 3).astype(np.float32)
    x = x * rng.uniform(1 - strength, 1 + strength)
    mean = x.mean()
    x = (x - mean) * rng.uniform(1 - strength, 1 + strength) + mean
    grey = x.mean(axis=2, keepdims=True)
    x = (x - grey) * rng.uniform(1 - strength, 1 + strength) + grey
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class Sample:
    """One training sample: the model's inputs and the flat index of its positive hypothesis."""

    aerial: torch.Tensor  # (3, A, A)
    aerial_valid: torch.Tensor  # (A, A) bool
    ground: dict
    positive: int
    rotation_index: int
    shift_px: tuple[int, int]  # (dv, du) of the positive


class SampleMaker:
    """Makes training samples from cached drives.

    Args:
        cfg: the model config (crop size, mpp, grid).
        augment: augmentations.
        rotations_deg: the rotation hypotheses the loss is computed over (symmetric about 0).
    """

    def __init__(self, cfg: ModelConfig, augment: AugmentConfig, rotations_deg: np.ndarray):
        rot = np.asarray(rotations_deg, np.float64)
        if not np.allclose(rot, -rot[::-1]):
            raise ValueError("training rotations must be symmetric about 0 (the mirror augmentation maps r to -r)")
        self.cfg = cfg
        self.augment = augment
        self.rotations_deg = rot
        self.search_px = int(math.floor(augment.shift_frac * cfg.aerial_size_px))
        self._tiles: dict[str, TileSource] = {}

    def _tiles_of(self, drive: CachedDrive) -> TileSource:
        key = str(drive.tiles_dir)
        if key not in self._tiles:
            self._tiles[key] = TileSource(drive.tiles_dir)
        return self._tiles[key]

    def rotation_subset(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` of the rotation hypotheses (all when n <= 0 or n >= R), symmetric about 0 so the mirror
        augmentation stays inside the subset: indices, increasing. An odd ``n`` needs the 0 rotation: from a set
        of even size (which lacks it) the subset has ``n - 1``."""
        R = len(self.rotations_deg)
        if n <= 0 or n >= R:
            return np.arange(R)
        half = R // 2
        pick = rng.choice(np.arange(half + R % 2, R), size=n // 2, replace=False)
        centre = [half] if (R % 2 and n % 2) else []
        return np.sort(np.concatenate([pick, R - 1 - pick, centre]).astype(np.int64))

    def _past(self, drive: CachedDrive, i: int, rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
        """The earlier frames accumulated with frame ``i`` and each one's pose in frame ``i``'s body frame
        ((x_m, y_m, yaw_rad), the ground truth's relative motion with a drawn error), newest first."""
        cfg, aug = self.cfg, self.augment
        js = window_indices(drive.t_s, i, cfg.accumulate_s, cfg.accumulate_max_frames)
        if js and rng.random() >= aug.accumulate_keep:
            js = js[: int(rng.integers(len(js)))]
        out = []
        for j in js:
            dt = float(drive.t_s[i] - drive.t_s[j])
            rel = noisy_relative_xy_yaw(drive.xy_yaw[i], drive.xy_yaw[j], dt, aug.accumulate_noise_m_per_s,
                                        aug.accumulate_noise_deg_per_s, rng)  # fmt: skip
            out.append((j, rel))
        return out

    def make(self, drive: CachedDrive, i: int, rng: np.random.Generator, subset: np.ndarray | None = None) -> Sample:
        """The sample of frame ``i`` of ``drive`` for the draws of ``rng``.

        Args:
            subset: indices of the rotation hypotheses the loss uses (symmetric, :meth:`rotation_subset`); the
                positive is one of them and ``positive`` indexes the volume over this subset (default: all).
        """
        cfg, aug = self.cfg, self.augment
        g = load_ground(drive.frame_path(i))
        x, y, psi = drive.xy_yaw[i]
        subset = np.arange(len(self.rotations_deg)) if subset is None else np.asarray(subset)
        R = len(subset)
        k = int(rng.integers(R))
        D = self.search_px
        dv, du = (int(v) for v in rng.integers(-D, D + 1, size=2))
        beta = float(rng.uniform(0, 2 * math.pi)) if aug.rotate else 0.0
        flip = bool(aug.flip and rng.random() < 0.5)
        psi_crop = psi - math.radians(self.rotations_deg[subset[k]]) - beta
        # vehicle in the crop frame: forward = -dv q, left = -du q; crop centre = vehicle - R(psi_crop) (fwd, left)
        cx, cy = np.array([x, y]) - rot_z(psi_crop)[:2, :2] @ np.array([-dv * cfg.mpp, -du * cfg.mpp])
        crop = self._tiles_of(drive).crop_local(LocalFrame(drive.anchor), cx, cy, psi_crop, cfg.mpp, cfg.aerial_size_px)
        xy = g.xy_body_m.astype(np.float64) @ rot_z(beta)[:2, :2].T  # the points turned by +beta
        image, valid = crop.image, crop.valid
        if flip:
            image, valid = image[:, ::-1], valid[:, ::-1]
            xy = xy * np.array([1.0, -1.0])
            k, du = R - 1 - k, -du  # the subset is symmetric: its mirror index holds -r_k
        image = colour_jitter(np.ascontiguousarray(image), aug.colour_jitter, rng)
        jittered = type(g)(
            g.camera_names,
            tuple(colour_jitter(im, aug.colour_jitter, rng) for im in g.images),
            g.xy_body_m,
            g.z_body_m,
            g.intensity,
            g.grid_uv,
            g.seen,
        )
        past = []
        for j, rel in self._past(drive, i, rng):  # earlier frames in this frame's body frame, turned and mirrored
            gj = load_ground(drive.frame_path(j))
            pj = PointSet(gj.xy_body_m.astype(np.float64), torch.empty(0)).moved(rel).xy_m @ rot_z(beta)[:2, :2].T
            if flip:
                pj = pj * np.array([1.0, -1.0])
            gj = type(gj)(gj.camera_names, tuple(colour_jitter(im, aug.colour_jitter, rng) for im in gj.images),
                          gj.xy_body_m, gj.z_body_m, gj.intensity, gj.grid_uv, gj.seen)  # fmt: skip
            past.append(ground_batch(gj, pj.astype(np.float32)))
        gb = ground_batch(jittered, xy.astype(np.float32), past)
        side = 2 * D + 1
        positive = (k * side + (dv + D)) * side + (du + D)
        a_img, a_valid = aerial_batch([type(crop)(np.ascontiguousarray(image), np.ascontiguousarray(valid), crop.mpp,
                                                  crop.lat_deg, crop.lon_deg, crop.bearing_deg)])  # fmt: skip
        return Sample(a_img[0], a_valid[0], gb, positive, k, (dv, du))
