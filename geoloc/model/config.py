"""The model's config (schema of the ``model:`` section of ``configs/train/*.yaml`` and of a model file)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from geoloc.model.matching import paper_rotations_deg

__all__ = ["ModelConfig"]


@dataclass
class ModelConfig:
    """Sizes and hyper-parameters of the registration model.

    Attributes:
        backbone: ``small`` (default, CPU-sized) or ``convnext_t`` (the paper's ConvNeXt-T + UperNet).
        backbone_weights: a local torchvision ``convnext_tiny`` weights file for ``convnext_t`` (none: random).
        feature_dim: c, channels of the per-pixel features (paper: 32).
        widths: channels of the small network's levels (strides 2, 4, 8, 16).
        mpp: q, metres per pixel of the aerial crop and the ground grid (paper: 0.2).
        aerial_size_px: h_A = w_A, the aerial crop (paper: 512).
        grid_size_px: G, the ground grid; lidar points farther than its half-diagonal are not used.
        search_radius_m: translations searched around the prior in inference, each axis.
        n_rotations: rotation hypotheses (paper: 21) ...
        max_rotation_deg: ... from -max to +max (paper: 8) ...
        rotation_power: ... spaced as max * sign(x) |x|^power (denser near 0).
        alpha: minimum overlap share of a hypothesis in inference (paper: 0.6).
        ground_pixels: each camera image is resized to about this many pixels (paper: at least 320 x 240).
        voxel_m: lidar points are thinned to one per voxel of this edge.
        max_points: at most this many lidar points per frame.
        cov_temperature: temperature of the softmax over scores that gives a registration's (uncalibrated)
            covariance.
        accumulate_s: the lifted points of the frames of the last this many seconds are moved into the current
            frame by the relative motion and accumulated into its grid (0: the single frame, the paper's).
        accumulate_max_frames: at most this many earlier frames.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "feature_dim": ">=1",
        "widths": ">=1",
        "mpp": ">0",
        "aerial_size_px": ">=1",
        "grid_size_px": ">=1",
        "search_radius_m": ">0",
        "n_rotations": ">=1",
        "max_rotation_deg": ">=0",
        "rotation_power": ">0",
        "alpha": "[0, 1]",
        "ground_pixels": ">=1",
        "voxel_m": ">=0",
        "max_points": ">=1",
        "cov_temperature": ">0",
        "accumulate_s": ">=0",
        "accumulate_max_frames": ">=0",
    }

    backbone: str = "small"
    backbone_weights: str | None = None
    feature_dim: int = 8
    widths: list[int] = field(default_factory=lambda: [16, 24, 48, 96])
    mpp: float = 0.5
    aerial_size_px: int = 160
    grid_size_px: int = 112
    search_radius_m: float = 12.0
    n_rotations: int = 21
    max_rotation_deg: float = 8.0
    rotation_power: float = 1.5
    alpha: float = 0.6
    ground_pixels: int = 25000
    voxel_m: float = 0.35
    max_points: int = 12000
    cov_temperature: float = 0.02
    accumulate_s: float = 0.0
    accumulate_max_frames: int = 4

    def __post_init__(self):
        if self.backbone not in ("small", "convnext_t"):
            raise ValueError(f"model.backbone={self.backbone!r}: expected 'small' or 'convnext_t'")
        for name in ("feature_dim", "aerial_size_px", "grid_size_px", "n_rotations", "ground_pixels", "max_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"model.{name}={getattr(self, name)}: must be >= 1")
        if (self.aerial_size_px - self.grid_size_px) % 2:
            raise ValueError(
                f"model.aerial_size_px={self.aerial_size_px} and grid_size_px={self.grid_size_px}: their difference "
                "must be even (the grid centre falls on the crop centre)"
            )
        for name in ("mpp", "search_radius_m", "cov_temperature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"model.{name}={getattr(self, name)}: must be > 0")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"model.alpha={self.alpha}: must be in [0, 1]")

    @property
    def search_px(self) -> int:
        """D: shifts searched, pixels each way."""
        return int(math.ceil(self.search_radius_m / self.mpp))

    @property
    def reach_m(self) -> float:
        """Largest distance from the body origin at which a lidar point can fall in the grid."""
        return self.grid_size_px / 2.0 * self.mpp * math.sqrt(2.0)

    def rotations_deg(self) -> np.ndarray:
        """The inference rotation hypotheses, degrees, shape (n_rotations,)."""
        return paper_rotations_deg(self.n_rotations, self.max_rotation_deg, self.rotation_power)
