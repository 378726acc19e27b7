"""Calibration of registration scores into a pose measurement with covariance (paper III-F).

The score volume of a registration (``S`` in [-1, 1] for every hypothesis ``h`` = (forward_m, left_m, yaw_rad)
in the crop frame of :mod:`geoloc.model.matching`) is not a likelihood. The paper turns it into one and reads a
measurement off it with the estimator's own prior; geoloc keeps the paper's likelihood and judges what it
measures from the likelihood alone, so that a frame that cannot see along a uniform road says so:

- ``L(h) ~ (S_h + 1)^gamma * w(h)`` over the valid hypotheses (equation 8 for ``gamma = 1``; ``gamma`` is the
  sharpness, :class:`CalibrationConfig`; ``w`` the width of the hypothesis's rotation cell, since the rotations
  are spaced unevenly);
- ``cov(L) = sum_h L(h) (h - z_L)(h - z_L)^T`` about the likelihood's mode ``z_L``: what the frame measures,
  independent of the prior (for Gaussians it is the paper's ``F^-1(cov(P))``, the posterior's information less the
  prior's). ``R = cov_scale * cov(L)`` plus what the hypothesis grid cannot resolve (the spacing at the peak's own
  rotation step), in that order;
- **directions the frame does not measure** get no information (a huge variance in ``R``): in units of a uniform
  draw over the search (each axis by its own span, so metres and radians compare), a direction in which the
  likelihood spreads more than ``unmeasured_spread`` of such a draw; and the direction of any rival mode, a local
  maximum of ``L`` at least ``rival_distance_m`` from the mode whose likelihood is within ``rival_ratio`` of
  it (a second stretch of road that looks the same, lane markings one lane over);
- ``z``: the likelihood's mode (``z_from: likelihood``: what the frame says, for an estimator that adds its
  own prior, the default) or the paper's maximum a posteriori ``P(h) ~ L(h) P_prior(h)`` (``map``), in the
  directions it measures; in those it does not, the prior's (no innovation there);
- the rejection heuristic: no direction of translation measured (rivals in two directions, or a flat likelihood),
  the likelihood's best-measured translational sigma, the best score's prominence over the volume's median (the
  background), and the Mahalanobis distance of ``z`` to the prior; a rejected registration is not used (the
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

Z_FROM = ("likelihood", "map")


@dataclass
class CalibrationConfig:
    """How a score volume becomes a measurement (``configs/calibration.yaml``).

    Attributes:
        sharpness: ``gamma`` of ``L ~ (S + 1)^gamma``: 1 is the paper's; larger trusts the peak more. Fitted on
            validation towns (``benchmarks/bench_calibration.py --fit``).
        cov_scale: ``cov(L)`` is multiplied by this before the grid's resolution is added (1: as it is).
        floor_scale: the grid's resolution (a uniform error over one cell per axis and over the peak's rotation
            step, ``mpp^2 / 12`` and ``width^2 / 12``) is multiplied by this before it is added (1: as it is; 0:
            no floor).
        unmeasured_spread: a direction is not measured when the likelihood's variance along it exceeds this
            share of a uniform draw's over the search (1: as flat as no measurement at all).
        rival_ratio: a local maximum of ``L`` whose likelihood is at least this share of the mode's is a rival
            mode; the direction to it is not measured.
        rival_distance_m: ... when it lies at least this far from the mode (closer ones are the mode's own).
        max_translation_sigma_m: reject when the likelihood's translational sigma in its best-measured direction
            exceeds this.
        min_prominence: reject when the best score stands less than this above the volume's median score.
        max_mahalanobis_sq: reject when ``z``'s squared Mahalanobis distance to the prior (under
            ``Sigma_prior + R``, the measured directions) exceeds this (16.27: the 99.9 % quantile of 3 degrees of
            freedom).
        separate_heading: judge the translation's and the heading's spreads apart (an unmeasured direction is
            a pure translation or the heading), not as eigen-directions of the joint (x, y, yaw) spread, whose
            along-road direction carries a trace of yaw that leaves heading and along-road position mixed.
        z_from: ``likelihood``: ``z`` is the likelihood's mode (the prior does not pull it, so an estimator that
            fuses ``z`` with its prior does not count the prior twice); ``map``: the posterior's (the paper's).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "sharpness": ">0",
        "cov_scale": ">0",
        "floor_scale": ">=0",
        "unmeasured_spread": "(0, 1]",
        "rival_ratio": "(0, 1]",
        "rival_distance_m": ">0",
        "max_translation_sigma_m": ">0",
        "min_prominence": "[0, 2]",
        "max_mahalanobis_sq": ">0",
    }

    # the values of configs/calibration.yaml (tested equal): sharpness, cov_scale and min_prominence are fitted
    # for the shipped model (benchmarks/bench_calibration.py --fit); the paper's is sharpness 1, cov_scale 1
    sharpness: float = 100.0
    cov_scale: float = 0.221
    floor_scale: float = 1.0
    unmeasured_spread: float = 0.25
    rival_ratio: float = 0.1
    rival_distance_m: float = 2.0
    max_translation_sigma_m: float = 3.0
    min_prominence: float = 0.3
    max_mahalanobis_sq: float = 16.27  # chi2_quantile(0.999, 3)
    separate_heading: bool = False
    z_from: str = "likelihood"

    def __post_init__(self):
        if self.z_from not in Z_FROM:
            raise ValueError(f"z_from: {self.z_from!r}, expected one of {', '.join(map(repr, Z_FROM))}")


@dataclass(frozen=True, eq=False)
class CalibratedRegistration:
    """A registration read through the prior.

    Attributes:
        xy_yaw: ``z`` (x_m, y_m, yaw_rad) in the world frame, shape (3,).
        cov: ``R``, covariance of ``z`` (world frame), shape (3, 3), positive definite; huge in the directions the
            registration does not measure.
        likelihood_cov: ``cov(L)`` in the world frame, shape (3, 3) (no scale, no floor).
        score: S of the best hypothesis of the likelihood.
        prominence: that score less the median score of the valid hypotheses.
        translation_sigma_m: the likelihood's translational sigma in its best-measured direction.
        unmeasured: how many directions of (x, y, yaw) are not measured (0 to 3).
        position_measured: both directions of translation are measured (none is along a rival or flat).
        rival_ratio: likelihood of the strongest rival mode relative to the mode's (0: none).
        mahalanobis_sq: squared Mahalanobis distance of ``z`` to the prior under ``Sigma_prior + R``.
        accepted: passed the rejection heuristic.
        reason: why it was rejected (empty when accepted).
    """

    xy_yaw: np.ndarray
    cov: np.ndarray
    likelihood_cov: np.ndarray
    score: float
    prominence: float
    translation_sigma_m: float
    unmeasured: int
    position_measured: bool
    rival_ratio: float
    mahalanobis_sq: float
    accepted: bool
    reason: str = ""


#: information left in a direction the registration does not measure, relative to a uniform draw over the search
UNMEASURED_INFORMATION = 1e-4


def rotation_cell_widths_rad(rotations_deg: np.ndarray) -> np.ndarray:
    """The width of each rotation hypothesis's cell (halfway to its neighbours; the ends mirror their one
    neighbour), radians, shape (R,)."""
    rot = np.deg2rad(np.asarray(rotations_deg, np.float64))
    if len(rot) == 1:
        return np.array([math.radians(1.0)])
    d = np.diff(rot)
    return 0.5 * (np.concatenate([d[:1], d]) + np.concatenate([d, d[-1:]]))


def _search_ceiling(rotations_deg: np.ndarray, search_px: int, mpp: float) -> np.ndarray:
    """Variances of a uniform draw over the whole search: what no registration can be less sure of, shape (3,)."""
    span_m = (2 * search_px + 1) * mpp
    span_rad = float(np.sum(rotation_cell_widths_rad(rotations_deg)))
    return np.array([span_m**2 / 12.0, span_m**2 / 12.0, span_rad**2 / 12.0])


def _rivals(log_l: np.ndarray, h: np.ndarray, z: np.ndarray, cfg: CalibrationConfig) -> list[tuple[float, np.ndarray]]:
    """Rival modes of the likelihood: (log ratio to the best, offset from ``z`` in (forward_m, left_m, yaw_rad)),
    strongest first. A rival is a local maximum (3 x 3 cells) of the best log-likelihood over rotations, at least
    ``rival_distance_m`` from the mode, within ``rival_ratio`` of the best; its yaw is its best rotation's (on a
    curve, a stretch of road further on fits at another heading)."""
    m = log_l.max(axis=0)  # (2D+1, 2D+1): best over rotations
    r_best = log_l.argmax(axis=0)
    best = float(m.max())
    pad = np.pad(m, 1, constant_values=-np.inf)
    n = m.shape[0]
    neigh = np.max([pad[1 + di : 1 + di + n, 1 + dj : 1 + dj + n] for di in (-1, 0, 1) for dj in (-1, 0, 1)
                    if di or dj], axis=0)  # fmt: skip
    cand = np.isfinite(m) & (m >= neigh) & (m >= best + math.log(cfg.rival_ratio))
    out = []
    for i, j in zip(*np.nonzero(cand), strict=True):
        d = h[r_best[i, j], i, j] - z
        if float(np.hypot(d[0], d[1])) >= cfg.rival_distance_m:
            out.append((float(m[i, j]) - best, d))
    out.sort(key=lambda r: -r[0])
    return out


def _measured_information(
    cov_l: np.ndarray,
    R: np.ndarray,
    ceiling: np.ndarray,
    spread: float,
    rival_dirs: list[np.ndarray],
    separate_heading: bool = False,
) -> tuple[np.ndarray, int, np.ndarray]:
    """The information matrix of ``R`` with the unmeasured directions removed, how many there are, and the
    projection (3, 3) onto the measured directions.

    Coordinates are scaled by the search's uniform sigmas (``sqrt(ceiling)``), where metres and radians compare:
    an eigen-direction of ``cov_l`` with a variance above ``spread`` there, and the direction to each rival mode
    ((x, y, yaw) offsets), are projected out of the information and given ``UNMEASURED_INFORMATION`` instead."""
    s = np.sqrt(ceiling)
    scaled = cov_l / np.outer(s, s)
    # separate_heading: translation and heading are judged apart (marginal spreads). An eigen-direction of the
    # joint spread along a road carries a trace of yaw; removing it leaves a "measured" mix of heading and
    # along-road position, through which an estimator that knows its heading reads the registration's heading
    # error as a position along the road (1-2 m pulls on rural_8006's open field)
    if separate_heading:
        w, V = np.linalg.eigh(scaled[:2, :2])
        dirs = [np.array([V[0, k], V[1, k], 0.0]) for k in range(2) if w[k] > spread]
        if scaled[2, 2] > spread:
            dirs.append(np.array([0.0, 0.0, 1.0]))
    else:
        w, V = np.linalg.eigh(scaled)
        dirs = [V[:, k] for k in range(3) if w[k] > spread]
    kept: list[np.ndarray] = []  # rival directions more than 45 deg apart (a ridge's rivals are one direction)
    for d in rival_dirs:
        u = d / s
        if separate_heading and np.hypot(u[0], u[1]) >= abs(u[2]):  # a stretch of road further on: a translation
            u = np.array([u[0], u[1], 0.0])
        u = u / np.linalg.norm(u)
        if all(abs(float(u @ e)) < math.cos(math.radians(45.0)) for e in kept):
            kept.append(u)
    dirs += kept
    info = np.linalg.inv(R) * np.outer(s, s)  # scaled coordinates
    if not dirs:
        return info / np.outer(s, s), 0, np.eye(3)
    U, sv, _ = np.linalg.svd(np.array([d / np.linalg.norm(d) for d in dirs]).T)
    k = int(np.sum(sv > 0.25 * sv[0]))  # directions that are not (nearly) the same
    Q = U[:, :k]
    P = np.eye(3) - Q @ Q.T
    info = P @ info @ P + UNMEASURED_INFORMATION * (Q @ Q.T)
    return info / np.outer(s, s), k, (P * s[:, None]) / s[None, :]


def calibrate_volume(
    scores: np.ndarray,
    valid: np.ndarray,
    rotations_deg: np.ndarray,
    mpp: float,
    prior_xy_yaw: np.ndarray,
    prior_cov: np.ndarray,
    cfg: CalibrationConfig | None = None,
    extra_cov: np.ndarray | None = None,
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
        extra_cov: shape (3, 3), world frame: an error the volume does not show, added to R before the gate (the
            relative motion of accumulated frames).

    Returns:
        The calibrated measurement (world frame) and the heuristic's verdict.

    Raises:
        ValueError: no valid hypothesis, or a prior covariance that is not positive definite.
    """
    # local import: the configs of this module load without torch (geoloc.model imports it)
    from geoloc.model.matching import crop_to_world, hypothesis_poses
    from geoloc.model.registration import crop_cov_to_world, peak_pose_crop

    cfg = cfg or CalibrationConfig()
    scores = np.asarray(scores, np.float64)
    valid = np.asarray(valid, bool) & np.isfinite(scores)
    if not valid.any():
        raise ValueError("calibrate_volume: no valid hypothesis")
    prior = np.asarray(prior_xy_yaw, np.float64)
    J = rot_z(float(prior[2]))  # crop (forward, left, yaw) -> world (x, y, yaw)
    prior_cov_crop = J.T @ np.asarray(prior_cov, np.float64) @ J
    prior_cov_crop = 0.5 * (prior_cov_crop + prior_cov_crop.T)
    try:
        np.linalg.cholesky(prior_cov_crop)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"calibrate_volume: prior covariance is not positive definite: {prior_cov.tolist()}") from e
    D = (scores.shape[1] - 1) // 2
    h = hypothesis_poses(rotations_deg, D, mpp)  # (R, 2D+1, 2D+1, 3), crop frame; the prior is at 0
    widths = rotation_cell_widths_rad(rotations_deg)

    # log L = gamma * log(S + 1) + log w (+ const), -inf where invalid
    log_l = np.full(scores.shape, -np.inf)
    log_l[valid] = cfg.sharpness * np.log(np.clip(scores[valid] + 1.0, 1e-12, None))
    z_l, _, flat = peak_pose_crop(log_l, valid, rotations_deg, mpp)  # the density's mode
    hv = h[valid]
    log_mass = (log_l + np.log(widths)[:, None, None])[valid]  # each hypothesis's cell
    p = np.exp(log_mass - log_mass.max())
    p /= p.sum()
    d = hv - z_l
    cov_l = np.einsum("ki,kj->ij", d * p[:, None], d)  # no BLAS (idle threads would spin)
    cov_l = 0.5 * (cov_l + cov_l.T)
    if cfg.z_from == "map":
        info_prior = np.linalg.inv(prior_cov_crop)
        log_post = np.full(scores.shape, -np.inf)
        log_post[valid] = log_l[valid] - 0.5 * np.einsum("ki,ij,kj->k", hv, info_prior, hv)
        z_crop, _, _ = peak_pose_crop(log_post, valid, rotations_deg, mpp)
    else:
        z_crop = z_l

    # R: the scaled likelihood spread, then the grid's resolution at the peak's rotation step, then the
    # directions the frame does not measure
    r_best = int(np.unravel_index(flat, scores.shape)[0])
    floor = cfg.floor_scale * np.array([mpp**2 / 12.0, mpp**2 / 12.0, widths[r_best] ** 2 / 12.0])
    ceiling = _search_ceiling(rotations_deg, D, mpp)
    rivals = _rivals(log_l, h, z_l, cfg)
    info, n_unmeasured, measured = _measured_information(
        cov_l,
        cfg.cov_scale * cov_l + np.diag(floor),
        ceiling,
        cfg.unmeasured_spread,
        [r[1] for r in rivals],
        cfg.separate_heading,
    )
    # z says nothing where nothing is measured: there it is the prior's (the crop's origin), so no estimator takes
    # a lever arm from a mode tens of metres down the road (a Pose3 factor's logarithm would couple it into yaw)
    z_crop = measured @ z_crop
    R_crop = np.linalg.inv(0.5 * (info + info.T))
    if extra_cov is not None:
        R_crop = R_crop + J.T @ np.asarray(extra_cov, np.float64) @ J
    R_crop = 0.5 * (R_crop + R_crop.T)

    z = crop_to_world(prior, z_crop)
    R = crop_cov_to_world(R_crop, float(prior[2]))
    info_xy = info[:2, :2] - np.outer(info[:2, 2], info[2, :2]) / info[2, 2]  # translation, yaw marginalised
    w_xy = np.linalg.eigvalsh(0.5 * (info_xy + info_xy.T))
    trans_sigma_m = float(1.0 / math.sqrt(max(float(w_xy.max()), 1e-300)))
    worst_sigma_m = float(1.0 / math.sqrt(max(float(w_xy.min()), 1e-300)))
    m2 = float(z_crop @ np.linalg.solve(prior_cov_crop + R_crop, z_crop))
    best_score = float(scores.reshape(-1)[flat])
    prominence = best_score - float(np.median(scores[valid]))
    reasons = []
    translation_unmeasured = trans_sigma_m**2 > cfg.unmeasured_spread * ceiling[0]
    if translation_unmeasured:
        reasons.append("ambiguous: no direction of translation measured")
    elif trans_sigma_m > cfg.max_translation_sigma_m:
        reasons.append(f"ambiguous: translational sigma {trans_sigma_m:.2f} m > {cfg.max_translation_sigma_m}")
    if prominence < cfg.min_prominence:
        reasons.append(f"low prominence: the best score {best_score:.3f} is {prominence:.3f} above the median")
    if m2 > cfg.max_mahalanobis_sq:
        reasons.append(f"far from the prior: Mahalanobis^2 {m2:.1f} > {cfg.max_mahalanobis_sq}")
    return CalibratedRegistration(
        xy_yaw=z,
        cov=R,
        likelihood_cov=crop_cov_to_world(cov_l, float(prior[2])),
        score=best_score,
        prominence=prominence,
        translation_sigma_m=trans_sigma_m,
        unmeasured=n_unmeasured,
        position_measured=bool(worst_sigma_m**2 <= cfg.unmeasured_spread * ceiling[0]),
        rival_ratio=float(math.exp(rivals[0][0])) if rivals else 0.0,
        mahalanobis_sq=m2,
        accepted=not reasons,
        reason="; ".join(reasons),
    )


def calibration_quality(
    errors_xy_yaw: np.ndarray, covs: np.ndarray, dof_xy: np.ndarray | None = None, dof: np.ndarray | None = None
) -> dict:
    """How well covariances describe the errors they claim to.

    Directions a covariance leaves unmeasured (a variance far beyond the errors') add nothing to the squared
    Mahalanobis distances, so each is compared with the chi-square quantile of its own measured degrees of freedom:
    the ideal shares stay those of a full measurement.

    Args:
        errors_xy_yaw: shape (N, 3), estimate minus truth (x_m, y_m, yaw_rad; yaw wrapped).
        covs: shape (N, 3, 3), the claimed covariances.
        dof_xy: shape (N,), measured directions of the position (1 or 2; default 2).
        dof: shape (N,), measured directions of (x, y, yaw) (1 to 3; default 3).

    Returns:
        ``inside_1sigma`` / ``inside_2sigma`` / ``inside_3sigma``: share of the position errors inside the 1, 2, 3
        sigma ellipses of the xy block, i.e. below the chi-square quantile of 39.3 %, 86.5 %, 98.9 % (their ideal
        values); ``nees_mean`` / ``nees_median``: the normalised estimation error squared of (x, y, yaw) per
        measured degree of freedom, times 3 (ideal mean 3, median 2.37 for full measurements); ``nees_xy_mean``
        (ideal 2); ``frames``.
    """
    from geoloc.estimation.gating import chi2_quantile

    e = np.asarray(errors_xy_yaw, np.float64).reshape(-1, 3)
    C = np.asarray(covs, np.float64).reshape(-1, 3, 3)
    if len(e) == 0:
        return {"frames": 0}
    k_xy = np.full(len(e), 2) if dof_xy is None else np.clip(np.asarray(dof_xy, int), 1, 2)
    k = np.full(len(e), 3) if dof is None else np.clip(np.asarray(dof, int), 1, 3)
    m2_xy = np.einsum("ni,nij,nj->n", e[:, :2], np.linalg.inv(C[:, :2, :2]), e[:, :2])
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(C), e)
    q = {p: np.array([chi2_quantile(p, int(d)) for d in k_xy]) for p in (0.393, 0.865, 0.989)}
    return {
        "frames": int(len(e)),
        "inside_1sigma": float(np.mean(m2_xy <= q[0.393])),
        "inside_2sigma": float(np.mean(m2_xy <= q[0.865])),
        "inside_3sigma": float(np.mean(m2_xy <= q[0.989])),
        "nees_mean": float(np.mean(3.0 * nees / k)),
        "nees_median": float(np.median(3.0 * nees / k)),
        "nees_xy_mean": float(np.mean(2.0 * m2_xy / k_xy)),
        "position_measured": float(np.mean(k_xy == 2)),
    }
