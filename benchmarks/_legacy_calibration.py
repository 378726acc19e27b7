"""The calibration geoloc shipped before issue 20, kept as the benchmark's peer: the paper's F^-1 as the
posterior's information less the prior's, directions clamped against one threshold set by yaw's floor/ceiling
ratio, z the posterior's maximum, the translational spread of the posterior, the best score and the Mahalanobis
distance as rejection rules (gamma 150, scale 0.438 as fitted then)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from geoloc.calibration import UNMEASURED_INFORMATION
from geoloc.geometry import rot_z
from geoloc.model.matching import crop_to_world, grid_resolution_var, hypothesis_poses
from geoloc.model.registration import crop_cov_to_world, peak_pose_crop


@dataclass(frozen=True)
class LegacyConfig:
    sharpness: float = 150.0
    cov_scale: float = 0.438
    max_translation_sigma_m: float = 5.0
    min_score: float = 0.0
    max_mahalanobis_sq: float = 16.27


def legacy_calibrate(scores, valid, rotations_deg, mpp, prior_xy_yaw, prior_cov, cfg: LegacyConfig):
    """The earlier ``calibrate_volume``: (xy_yaw, cov, accepted, position_measured, unmeasured) of one volume."""
    scores = np.asarray(scores, np.float64)
    valid = np.asarray(valid, bool) & np.isfinite(scores)
    prior = np.asarray(prior_xy_yaw, np.float64)
    J = rot_z(float(prior[2]))
    P = J.T @ np.asarray(prior_cov, np.float64) @ J
    info_prior = np.linalg.inv(0.5 * (P + P.T))
    D = (scores.shape[1] - 1) // 2
    h = hypothesis_poses(rotations_deg, D, mpp)
    log_post = np.full(scores.shape, -np.inf)
    hv = h[valid]
    log_post[valid] = cfg.sharpness * np.log(np.clip(scores[valid] + 1.0, 1e-12, None)) - 0.5 * np.einsum(
        "ki,ij,kj->k", hv, info_prior, hv
    )
    z_crop, _, flat = peak_pose_crop(log_post, valid, rotations_deg, mpp)
    p = np.exp(log_post[valid] - log_post[valid].max())
    p /= p.sum()
    d = hv - z_crop
    floor = grid_resolution_var(rotations_deg, mpp)
    post_cov = np.einsum("ki,kj->ij", d * p[:, None], d) + np.diag(floor)
    post_cov = 0.5 * (post_cov + post_cov.T)
    rot = np.deg2rad(np.asarray(rotations_deg, np.float64))
    span_m = (2 * D + 1) * mpp
    span_rad = float(rot.max() - rot.min()) + float(np.min(np.diff(rot)))
    ceiling = np.array([span_m**2 / 12.0, span_m**2 / 12.0, span_rad**2 / 12.0])
    s = np.sqrt(floor)
    w, V = np.linalg.eigh(0.5 * ((np.linalg.inv(post_cov) - info_prior) + (np.linalg.inv(post_cov) - info_prior).T)
                          * np.outer(s, s))  # fmt: skip
    w_ceiling = 1.0 / float(np.max(ceiling / floor))
    unmeasured = int(np.sum(w < w_ceiling))
    w = np.where(w < w_ceiling, UNMEASURED_INFORMATION * w_ceiling, np.minimum(w, 1.0))
    R_crop = cfg.cov_scale * np.linalg.inv(((V * w) @ V.T) / np.outer(s, s))
    R_crop = 0.5 * (R_crop + R_crop.T)
    trans_sigma_m = math.sqrt(max(float(np.linalg.eigvalsh(post_cov[:2, :2]).max()), 0.0))
    m2 = float(z_crop @ np.linalg.solve(P + R_crop, z_crop))
    best = float(scores.reshape(-1)[flat])
    accepted = trans_sigma_m <= cfg.max_translation_sigma_m and best >= cfg.min_score and m2 <= cfg.max_mahalanobis_sq
    xy_var = np.linalg.eigvalsh(R_crop[:2, :2])
    return SimpleNamespace(
        xy_yaw=crop_to_world(prior, z_crop),
        cov=crop_cov_to_world(R_crop, float(prior[2])),
        accepted=bool(accepted),
        position_measured=bool(xy_var.max() < 1e3),
        unmeasured=unmeasured,
    )
