"""Single-frame registration accuracy on cached drives: the prior is the ground truth moved by a seeded uniform
draw (within a disc of ``prior_offset_m`` and within ``prior_offset_deg`` of yaw), the search is centred on it,
and the best hypothesis is compared with the ground truth."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from geoloc.aerial import TileSource
from geoloc.geo import LocalFrame
from geoloc.geometry import wrap_angle_rad
from geoloc.model.accumulation import noisy_relative_xy_yaw, window_indices
from geoloc.model.config import ModelConfig
from geoloc.model.drive_registration import draw_prior, recall_summary
from geoloc.model.registration import PointSet, RegistrationModel, Registrator
from geoloc.train.cache import CachedDrive, load_ground
from geoloc.train.samples import AugmentConfig

__all__ = ["EvalResult", "VolumeSet", "collect_volumes", "draw_prior", "evaluate_cached", "recall_summary"]


@dataclass(frozen=True, eq=False)
class EvalResult:
    """Per-frame results of an evaluation.

    Attributes:
        drive: drive name per frame, shape (F,).
        frame: frame number, shape (F,).
        prior: shape (F, 3); estimate: shape (F, 3); truth: shape (F, 3): (x_m, y_m, yaw_rad), world frame.
        score: shape (F,).
        elapsed_s: registration time per frame, shape (F,).
    """

    drive: np.ndarray
    frame: np.ndarray
    prior: np.ndarray
    estimate: np.ndarray
    truth: np.ndarray
    score: np.ndarray
    elapsed_s: np.ndarray

    @property
    def pos_err_m(self) -> np.ndarray:
        return np.linalg.norm(self.estimate[:, :2] - self.truth[:, :2], axis=1)

    @property
    def yaw_err_deg(self) -> np.ndarray:
        return np.abs(np.degrees(wrap_angle_rad(self.estimate[:, 2] - self.truth[:, 2])))

    def summary(self, mask: np.ndarray | None = None) -> dict:
        m = np.ones(len(self.frame), bool) if mask is None else mask
        out = recall_summary(self.pos_err_m[m], self.yaw_err_deg[m])
        if m.any():
            out["frames_per_s"] = float(1.0 / np.mean(self.elapsed_s[m]))
        return out


class _Window:
    """The accumulation window of cached frames, as the closed loop keeps it: each frame lifted once, the earlier
    frames of the window (:func:`geoloc.model.accumulation.window_indices`) moved into a frame's body frame by the
    ground truth's relative motion with a drawn error of ``relative_noise`` = (m per s, deg per s)."""

    def __init__(self, reg: Registrator, drives: list[CachedDrive], relative_noise: tuple[float, float]):
        self.reg, self.drives, self.relative_noise = reg, drives, relative_noise
        self.accumulating = reg.cfg.accumulate_s > 0 and reg.cfg.accumulate_max_frames > 0
        self._lifted: dict[tuple[int, int], PointSet] = {}

    def lift(self, d: int, j: int) -> PointSet:
        if (d, j) not in self._lifted:
            self._lifted[(d, j)] = self.reg.lift(load_ground(self.drives[d].frame_path(j)))
        return self._lifted[(d, j)]

    def past(self, d: int, i: int, rng: np.random.Generator) -> list[PointSet]:
        drive, cfg = self.drives[d], self.reg.cfg
        truth = drive.xy_yaw[i]
        return [self.lift(d, j).moved(noisy_relative_xy_yaw(truth, drive.xy_yaw[j], float(drive.t_s[i] - drive.t_s[j]),
                                                           *self.relative_noise, rng))
                for j in window_indices(drive.t_s, i, cfg.accumulate_s, cfg.accumulate_max_frames)]  # fmt: skip


def evaluate_cached(
    model: RegistrationModel | None,
    cfg: ModelConfig,
    drives: list[CachedDrive],
    n_frames: int,
    prior_offset_m: float,
    prior_offset_deg: float,
    seed: int,
    method: str = "learned",
    relative_noise: tuple[float, float] | None = None,
) -> EvalResult:
    """Registers ``n_frames`` frames spread evenly over ``drives`` (all frames when fewer) at drawn priors.

    With accumulation (``cfg.accumulate_s``) the earlier frames of the window are accumulated, moved by the
    ground truth's relative motion with a drawn error of ``relative_noise`` = (m per s, deg per s) sigmas per second
    of separation (:func:`geoloc.model.accumulation.noisy_relative_xy_yaw`; default: the training augmentation's)."""
    if relative_noise is None:
        aug = AugmentConfig()
        relative_noise = (aug.accumulate_noise_m_per_s, aug.accumulate_noise_deg_per_s)
    was_training = model.training if model is not None else False
    device = next(model.parameters()).device.type if model is not None else "cpu"
    reg = Registrator(model, cfg, method=method, device=device)  # puts the model in eval mode
    index = [(d, i) for d, drive in enumerate(drives) for i in range(len(drive.frames))]
    if n_frames < len(index):
        index = [index[k] for k in np.linspace(0, len(index) - 1, n_frames).round().astype(int)]
    tiles = {d: TileSource(drive.tiles_dir) for d, drive in enumerate(drives)}
    window = _Window(reg, drives, relative_noise)
    rows = []
    with torch.inference_mode():
        for d, i in index:
            drive = drives[d]
            rng = np.random.default_rng([seed, d, int(drive.frames[i])])
            truth = drive.xy_yaw[i]
            prior = draw_prior(truth, prior_offset_m, prior_offset_deg, rng)
            past = window.past(d, i, rng)
            ground = load_ground(drive.frame_path(i))
            t0 = time.perf_counter()
            crop = tiles[d].crop_local(LocalFrame(drive.anchor), *prior, cfg.mpp, cfg.aerial_size_px)
            res = reg.register(ground, crop, prior, past=tuple(past))
            rows.append((drive.name, int(drive.frames[i]), prior, res.xy_yaw, truth, res.score,
                         time.perf_counter() - t0))  # fmt: skip
    if model is not None and was_training:
        model.train()
    return EvalResult(
        drive=np.array([r[0] for r in rows]),
        frame=np.array([r[1] for r in rows], np.int64),
        prior=np.array([r[2] for r in rows]).reshape(-1, 3),
        estimate=np.array([r[3] for r in rows]).reshape(-1, 3),
        truth=np.array([r[4] for r in rows]).reshape(-1, 3),
        score=np.array([r[5] for r in rows], np.float64),
        elapsed_s=np.array([r[6] for r in rows], np.float64),
    )


@dataclass(frozen=True, eq=False)
class VolumeSet:
    """Score volumes of frames registered at priors drawn from a Gaussian, for calibration (geoloc.calibration).

    Attributes:
        drive: drive name per frame, shape (F,).
        frame: frame number, shape (F,).
        prior: shape (F, 3): the prior means (x_m, y_m, yaw_rad), world frame, drawn from N(truth, prior_cov).
        prior_cov: shape (3, 3), world frame.
        truth: shape (F, 3).
        scores: shape (F, R, 2D+1, 2D+1) float32; valid: same shape, bool.
        rotations_deg: shape (R,); mpp: of the hypothesis grid.
    """

    drive: np.ndarray
    frame: np.ndarray
    prior: np.ndarray
    prior_cov: np.ndarray
    truth: np.ndarray
    scores: np.ndarray
    valid: np.ndarray
    rotations_deg: np.ndarray
    mpp: float


def collect_volumes(
    model: RegistrationModel | None,
    cfg: ModelConfig,
    drives: list[CachedDrive],
    n_frames: int,
    prior_cov: np.ndarray,
    seed: int,
    method: str = "learned",
) -> VolumeSet:
    """Registers ``n_frames`` frames spread evenly over ``drives`` with priors drawn from ``N(truth, prior_cov)``
    (world (x_m, y_m, yaw_rad) covariance) and keeps their score volumes.

    With accumulation (``cfg.accumulate_s``) the earlier frames of the window are accumulated as in
    :func:`evaluate_cached` (moved by the ground truth's relative motion with the training augmentation's error),
    so that an accumulating model is calibrated on the volumes it gives in the loop."""
    aug = AugmentConfig()
    relative_noise = (aug.accumulate_noise_m_per_s, aug.accumulate_noise_deg_per_s)
    device = next(model.parameters()).device.type if model is not None else "cpu"
    reg = Registrator(model, cfg, method=method, device=device)
    window = _Window(reg, drives, relative_noise)
    index = [(d, i) for d, drive in enumerate(drives) for i in range(len(drive.frames))]
    if n_frames < len(index):
        index = [index[k] for k in np.linspace(0, len(index) - 1, n_frames).round().astype(int)]
    tiles = {d: TileSource(drive.tiles_dir) for d, drive in enumerate(drives)}
    L = np.linalg.cholesky(np.asarray(prior_cov, np.float64))
    rows, scores, valid = [], [], []
    with torch.inference_mode():
        for d, i in index:
            drive = drives[d]
            rng = np.random.default_rng([seed, d, int(drive.frames[i]), 7])
            truth = drive.xy_yaw[i]
            prior = truth + L @ rng.normal(size=3)
            prior[2] = wrap_angle_rad(prior[2])
            crop = tiles[d].crop_local(LocalFrame(drive.anchor), *prior, cfg.mpp, cfg.aerial_size_px)
            if window.accumulating:
                vol = reg.volume_of_points(PointSet.concat([window.lift(d, i), *window.past(d, i, rng)]), crop)
            else:
                vol = reg.volume(load_ground(drive.frame_path(i)), crop)
            scores.append(vol.scores[0].float().cpu().numpy())
            valid.append(vol.valid[0].cpu().numpy())
            rows.append((drive.name, int(drive.frames[i]), prior, truth))
    return VolumeSet(
        drive=np.array([r[0] for r in rows]),
        frame=np.array([r[1] for r in rows], np.int64),
        prior=np.array([r[2] for r in rows]).reshape(-1, 3),
        prior_cov=np.asarray(prior_cov, np.float64),
        truth=np.array([r[3] for r in rows]).reshape(-1, 3),
        scores=np.stack(scores),
        valid=np.stack(valid),
        rotations_deg=np.asarray(reg.rotations_deg, np.float64),
        mpp=float(cfg.mpp),
    )
