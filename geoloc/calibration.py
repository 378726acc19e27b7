"""Calibration of registration scores into a pose measurement with covariance (paper III-F).

The score volume of a registration (``S`` in [-1, 1] for every hypothesis ``h`` = (forward_m, left_m, yaw_rad)
in the crop frame of :mod:`geoloc.model.matching`) is not a likelihood. The paper turns it into one and reads a
measurement off it with the estimator's own prior:

- ``L(h) = (S_h + 1)^gamma / sum_h' (S_h' + 1)^gamma`` over the valid hypotheses (equation 8 for ``gamma = 1``;
  ``gamma`` is the sharpness, :class:`CalibrationConfig`);
- ``F(L) = P``, the posterior ``P(h) ~ L(h) * P_prior(h)`` with the estimator's Gaussian prior over (x, y, yaw)
  evaluated at the hypotheses; ``z`` = the maximum a posteriori hypothesis (refined below the hypothesis spacing);
- ``cov(P) = sum_h P(h) (h - z)(h - z)^T`` (equation 10), and ``R = F^-1(cov(P))``: for Gaussians the posterior's
  information is the prior's plus the measurement's, so ``R^-1 = cov(P)^-1 - Sigma_prior^-1`` (kept positive
  definite: no direction is given less variance than the hypothesis grid resolves; a direction with less
  information than a uniform draw over the search is not measured: a huge variance there);
- the rejection heuristic: the translational spread of ``P`` (its largest translational sigma), the score of the
  best hypothesis, and the Mahalanobis distance of ``z`` to the prior; a rejected registration is not used (the
  estimator goes on with the IMU).

The crop is centred on the prior with the prior heading up, so the prior's mean is the crop's origin and its
covariance is the world covariance turned into the crop frame. Results are returned in the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoloc.geometry import rot_z

__all__ = ["CalibrationConfig", "CalibratedRegistration", "calibrate_volume", "calibration_quality"]


@dataclass
class CalibrationConfig:
    """How a score volume becomes a measurement (``configs/calibration.yaml``).

    Attributes:
        sharpness: ``gamma`` of ``L ~ (S + 1)^gamma``: 1 is the paper's; larger trusts the peak more. Fitted on
            validation towns (``benchmarks/bench_calibration.py --fit``).
        cov_scale: ``R`` is multiplied by this (1: as the transform gives it).
        max_translation_sigma_m: reject when the posterior's largest translational sigma exceeds this (the
            registration is ambiguous within the prior's window).
        min_score: reject when the best hypothesis scores below this.
        max_mahalanobis_sq: reject when ``z``'s squared Mahalanobis distance to the prior (under
            ``Sigma_prior + R``) exceeds this (3 degrees of freedom; 16.27 is the 99.9 % quantile).
        z_from: ``map``: ``z`` is the posterior's maximum (the paper); ``map_unbiased``: the same mode with the
            prior's pull on it removed by the inverse transform that gives ``R`` (``z = R Sigma_post^-1 z_map``
            in the crop frame, where the prior's mean is 0), so that an estimator fusing ``z`` with its prior
            does not count the prior twice. Both are the likelihood's mean when it is Gaussian and the prior wide.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "sharpness": ">0",
        "cov_scale": ">0",
        "max_translation_sigma_m": ">0",
        "min_score": "[-1, 1]",
        "max_mahalanobis_sq": ">0",
    }

    sharpness: float = 1.0
    cov_scale: float = 1.0
    max_translation_sigma_m: float = 5.0
    min_score: float = 0.0
    max_mahalanobis_sq: float = 16.27  # chi2_quantile(0.999, 3)
    z_from: str = "map"

    def __post_init__(self):
        if self.z_from not in ("map", "map_unbiased"):
            raise ValueError(f"z_from: {self.z_from!r}, expected 'map' or 'map_unbiased'")


@dataclass(frozen=True, eq=False)
class CalibratedRegistration:
    """A registration read through the prior.

    Attributes:
        xy_yaw: ``z`` (x_m, y_m, yaw_rad) in the world frame, shape (3,).
        cov: ``R``, covariance of ``z`` (world frame), shape (3, 3), positive definite.
        posterior_cov: ``cov(P)`` in the world frame, shape (3, 3).
        score: S of the best hypothesis of the posterior.
        translation_sigma_m: the posterior's largest translational sigma.
        mahalanobis_sq: squared Mahalanobis distance of ``z`` to the prior under ``Sigma_prior + R``.
        accepted: passed the rejection heuristic.
        reason: why it was rejected (empty when accepted).
    """

    xy_yaw: np.ndarray
    cov: np.ndarray
    posterior_cov: np.ndarray
    score: float
    translation_sigma_m: float
    mahalanobis_sq: float
    accepted: bool
    reason: str = ""


def _search_ceiling(rotations_deg: np.ndarray, search_px: int, mpp: float) -> np.ndarray:
    """Variances of a uniform draw over the whole search: what no registration can be less sure of, shape (3,)."""
    rot = np.deg2rad(np.asarray(rotations_deg, np.float64))
    span_m = (2 * search_px + 1) * mpp
    span_rad = float(rot.max() - rot.min()) + (float(np.min(np.diff(rot))) if len(rot) > 1 else math.radians(1.0))
    return np.array([span_m**2 / 12.0, span_m**2 / 12.0, span_rad**2 / 12.0])


#: information left in a direction the registration does not measure, relative to a uniform draw over the search
UNMEASURED_INFORMATION = 1e-4


def _clamp_information(info: np.ndarray, floor: np.ndarray, ceiling: np.ndarray) -> np.ndarray:
    """A positive definite information matrix whose covariance is no smaller than ``floor`` (variances, shape (3,))
    in any direction; a direction with less information than a uniform draw over the search (``ceiling``) is not
    measured at all (its information becomes ``UNMEASURED_INFORMATION`` of the ceiling's): the posterior there is
    the prior, and a measurement claiming "the prior, within the search" at every frame would confirm the prior's
    drift (an along-road bias between uniform fields, say) instead of measuring it. Directions are measured in
    units of the floor's sigmas (metres and radians mix in one matrix, so eigenvalues are clipped in coordinates
    scaled by ``sqrt(floor)``)."""
    s = np.sqrt(floor)
    w, V = np.linalg.eigh(0.5 * (info + info.T) * np.outer(s, s))
    w_ceiling = 1.0 / float(np.max(ceiling / floor))
    w = np.where(w < w_ceiling, UNMEASURED_INFORMATION * w_ceiling, np.minimum(w, 1.0))
    return ((V * w) @ V.T) / np.outer(s, s)


def calibrate_volume(
    scores: np.ndarray,
    valid: np.ndarray,
    rotations_deg: np.ndarray,
    mpp: float,
    prior_xy_yaw: np.ndarray,
    prior_cov: np.ndarray,
    cfg: CalibrationConfig | None = None,
) -> CalibratedRegistration:
    """Turns one score volume into a measurement with the prior the crop was centred on.

    Args:
        scores: shape (R, 2D+1, 2D+1), S in [-1, 1] (:class:`geoloc.model.matching.ScoreVolume` of one frame).
        valid: same shape, bool: hypotheses with enough overlap.
        rotations_deg: shape (R,), the rotation of each hypothesis.
        mpp: metres per pixel of the hypothesis grid.
        prior_xy_yaw: (x_m, y_m, yaw_rad) in the world frame: the prior mean, where the crop was taken.
        prior_cov: shape (3, 3), the prior's (x_m, y_m, yaw_rad) covariance, world frame.
        cfg: calibration settings.

    Returns:
        The calibrated measurement (world frame) and the heuristic's verdict.

    Raises:
        ValueError: no valid hypothesis, or a prior covariance that is not positive definite.
    """
    # local import: the configs of this module load without torch (geoloc.model imports it)
    from geoloc.model.matching import crop_to_world, grid_resolution_var, hypothesis_poses
    from geoloc.model.registration import crop_cov_to_world, peak_pose_crop

    cfg = cfg or CalibrationConfig()
    scores = np.asarray(scores, np.float64)
    valid = np.asarray(valid, bool) & np.isfinite(scores)
    if not valid.any():
        raise ValueError("calibrate_volume: no valid hypothesis")
    prior = np.asarray(prior_xy_yaw, np.float64)
    J = rot_z(float(prior[2]))  # crop (forward, left, yaw) -> world (x, y, yaw)
    prior_cov_crop = J.T @ np.asarray(prior_cov, np.float64) @ J
    try:
        info_prior = np.linalg.inv(np.linalg.cholesky(0.5 * (prior_cov_crop + prior_cov_crop.T)))
    except np.linalg.LinAlgError as e:
        raise ValueError(f"calibrate_volume: prior covariance is not positive definite: {prior_cov.tolist()}") from e
    info_prior = info_prior.T @ info_prior
    D = (scores.shape[1] - 1) // 2
    h = hypothesis_poses(rotations_deg, D, mpp)  # (R, 2D+1, 2D+1, 3), crop frame; the prior is at 0

    # log P = gamma * log(S + 1) + log P_prior (+ const), -inf where invalid
    log_l = np.full(scores.shape, -np.inf)
    log_l[valid] = cfg.sharpness * np.log(np.clip(scores[valid] + 1.0, 1e-12, None))
    hv = h[valid]
    log_post = np.full(scores.shape, -np.inf)
    log_post[valid] = log_l[valid] - 0.5 * np.einsum("ki,ij,kj->k", hv, info_prior, hv)
    z_crop, _, flat = peak_pose_crop(log_post, valid, rotations_deg, mpp)
    p = np.exp(log_post[valid] - log_post[valid].max())
    p /= p.sum()
    d = hv - z_crop
    floor = grid_resolution_var(rotations_deg, mpp)
    post_cov = np.einsum("ki,kj->ij", d * p[:, None], d) + np.diag(floor)  # no BLAS (idle threads would spin)
    post_cov = 0.5 * (post_cov + post_cov.T)

    # F^-1: remove the prior's information; clip to what the grid resolves and the search spans
    info_meas = np.linalg.inv(post_cov) - info_prior
    ceiling = _search_ceiling(rotations_deg, D, mpp)
    info_meas = _clamp_information(info_meas, floor, ceiling)
    R_crop = np.linalg.inv(info_meas)
    R_crop = 0.5 * (R_crop + R_crop.T)
    if cfg.z_from == "map_unbiased":
        z_crop = R_crop @ np.linalg.solve(post_cov, z_crop)
    R_crop = cfg.cov_scale * R_crop

    z = crop_to_world(prior, z_crop)
    R = crop_cov_to_world(R_crop, float(prior[2]))
    trans_sigma_m = float(math.sqrt(max(np.linalg.eigvalsh(post_cov[:2, :2]).max(), 0.0)))
    S = prior_cov_crop + R_crop
    m2 = float(z_crop @ np.linalg.solve(S, z_crop))
    best_score = float(scores.reshape(-1)[flat])
    reasons = []
    if trans_sigma_m > cfg.max_translation_sigma_m:
        reasons.append(f"ambiguous: translational sigma {trans_sigma_m:.2f} m > {cfg.max_translation_sigma_m}")
    if best_score < cfg.min_score:
        reasons.append(f"low score {best_score:.3f} < {cfg.min_score}")
    if m2 > cfg.max_mahalanobis_sq:
        reasons.append(f"far from the prior: Mahalanobis^2 {m2:.1f} > {cfg.max_mahalanobis_sq}")
    return CalibratedRegistration(
        xy_yaw=z,
        cov=R,
        posterior_cov=crop_cov_to_world(post_cov, float(prior[2])),
        score=best_score,
        translation_sigma_m=trans_sigma_m,
        mahalanobis_sq=m2,
        accepted=not reasons,
        reason="; ".join(reasons),
    )


def calibration_quality(errors_xy_yaw: np.ndarray, covs: np.ndarray) -> dict:
    """How well covariances describe the errors they claim to.

    Args:
        errors_xy_yaw: shape (N, 3), estimate minus truth (x_m, y_m, yaw_rad; yaw wrapped).
        covs: shape (N, 3, 3), the claimed covariances.

    Returns:
        ``inside_1sigma`` / ``inside_2sigma`` / ``inside_3sigma``: share of the 2-D position errors inside the
        1, 2, 3 sigma ellipses of the xy block (ideal 39.3 %, 86.5 %, 98.9 %); ``nees_mean`` / ``nees_median``:
        the normalised estimation error squared of (x, y, yaw) (ideal mean 3, median 2.37);
        ``nees_xy_mean`` (ideal 2); ``frames``.
    """
    e = np.asarray(errors_xy_yaw, np.float64).reshape(-1, 3)
    C = np.asarray(covs, np.float64).reshape(-1, 3, 3)
    if len(e) == 0:
        return {"frames": 0}
    m2_xy = np.einsum("ni,nij,nj->n", e[:, :2], np.linalg.inv(C[:, :2, :2]), e[:, :2])
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(C), e)
    return {
        "frames": int(len(e)),
        "inside_1sigma": float(np.mean(m2_xy <= 1.0)),
        "inside_2sigma": float(np.mean(m2_xy <= 4.0)),
        "inside_3sigma": float(np.mean(m2_xy <= 9.0)),
        "nees_mean": float(np.mean(nees)),
        "nees_median": float(np.median(nees)),
        "nees_xy_mean": float(np.mean(m2_xy)),
    }
