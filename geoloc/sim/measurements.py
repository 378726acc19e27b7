"""Simulated pose measurements (stand-ins for registrations): ground truth plus honest Gaussian noise and outliers."""

from __future__ import annotations

import math

import numpy as np

from geoloc.geometry import wrap_angle_rad
from geoloc.metrics import interpolate_poses
from geoloc.sim.motion import VehicleMotion
from geoloc.types import PoseMeasurement, PoseSeries

__all__ = ["simulate_pose_measurements", "measurement_cov"]


def _along_across_factor(sigma_xy_m: float, yaw_rad: float, along_factor: float) -> np.ndarray:
    """``A`` with ``A @ A.T`` the position covariance of :func:`measurement_cov`: ``R(yaw) diag(along, across)``.

    Written out element by element with the platform's libm (no BLAS, no SIMD transcendental), so that the same
    seed gives the same bits on every x86-64 CPU (docs/CONVENTIONS.md, "Reproducible across machines").
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    a, b = along_factor * sigma_xy_m, sigma_xy_m
    return np.array([[c * a, -s * b], [s * a, c * b]])


def _cov_from_factor(A: np.ndarray, sigma_yaw_rad: float | None) -> np.ndarray:
    """``A A^T`` (written out, no BLAS), with ``sigma_yaw_rad**2`` appended as a third, uncorrelated variance."""
    off = A[0, 0] * A[1, 0] + A[0, 1] * A[1, 1]
    cov_xy = np.array([[A[0, 0] ** 2 + A[0, 1] ** 2, off], [off, A[1, 0] ** 2 + A[1, 1] ** 2]])
    if sigma_yaw_rad is None:
        return cov_xy
    cov = np.zeros((3, 3))
    cov[:2, :2] = cov_xy
    cov[2, 2] = sigma_yaw_rad**2
    return cov


def measurement_cov(sigma_xy_m: float, sigma_yaw_rad: float | None, yaw_rad: float, along_factor: float) -> np.ndarray:
    """Covariance of (x, y[, yaw]) with the position error ``along_factor`` times larger along the heading.

    Returns:
        shape (3, 3), or (2, 2) when ``sigma_yaw_rad`` is None.
    """
    return _cov_from_factor(_along_across_factor(sigma_xy_m, yaw_rad, along_factor), sigma_yaw_rad)


def simulate_pose_measurements(
    motion_or_poses: VehicleMotion | PoseSeries,
    rate_hz: float,
    sigma_xy_m: float,
    sigma_yaw_rad: float,
    rng: np.random.Generator,
    outlier_fraction: float = 0.0,
    outlier_range_m: tuple[float, float] = (5.0, 50.0),
    position_only: bool = False,
    along_track_factor: float = 1.0,
    outlier_yaw_max_rad: float = 0.0,
    t_start_s: float | None = None,
) -> tuple[PoseMeasurement, ...]:
    """Pose measurements of the ground truth at a fixed rate.

    Each measurement is ``z = truth + e`` with ``e ~ N(0, cov)`` and reports that same ``cov`` (honest). A
    fraction ``outlier_fraction`` (chosen at random) is instead moved ``U(outlier_range_m)`` metres in a uniform
    random direction (and yaw by ``U(-outlier_yaw_max_rad, outlier_yaw_max_rad)``) on top of the noise, yet keeps
    the nominal covariance, as a wrong registration would claim. Outliers carry ``source="sim_outlier"``
    (for analysis only; estimators must not look at it), the others ``source="sim"``.

    Args:
        motion_or_poses: ground truth; a :class:`PoseSeries` is interpolated (see
            :func:`geoloc.metrics.interpolate_poses`).
        rate_hz: measurement rate; times are ``t_start_s + k / rate_hz`` inside the ground truth's span.
        sigma_xy_m: position sigma across the heading (and along it, times ``along_track_factor``).
        sigma_yaw_rad: yaw sigma (unused when ``position_only``).
        rng: random generator.
        outlier_fraction: fraction of gross outliers in [0, 1].
        outlier_range_m: (min, max) outlier offset.
        position_only: measure (x, y) only, with a 2x2 covariance.
        along_track_factor: ratio of the along-heading to the across-heading position sigma.
        outlier_yaw_max_rad: largest extra yaw error of an outlier.
        t_start_s: first measurement time; default one period after the ground truth starts.

    Returns:
        Measurements in time order.
    """
    if rate_hz <= 0 or sigma_xy_m <= 0 or (not position_only and sigma_yaw_rad <= 0):
        raise ValueError("simulate_pose_measurements: rate_hz and the sigmas must be positive")
    if not 0.0 <= outlier_fraction <= 1.0:
        raise ValueError(f"simulate_pose_measurements: outlier_fraction {outlier_fraction} not in [0, 1]")
    t_all = motion_or_poses.t_s
    t0 = t_all[0] + 1.0 / rate_hz if t_start_s is None else t_start_s
    n = int(math.floor((t_all[-1] - t0) * rate_hz + 1e-9)) + 1
    t = t0 + np.arange(max(n, 0)) / rate_hz
    t = t[(t >= t_all[0]) & (t <= t_all[-1])]
    # snap to ground-truth sample times within 1 us, so that epochs at both coincide exactly
    j = np.clip(np.searchsorted(t_all, t), 1, max(len(t_all) - 1, 1))
    j = np.where(np.abs(t_all[j - 1] - t) < np.abs(t_all[j] - t), j - 1, j)
    t = np.where(np.abs(t_all[j] - t) < 1e-6, t_all[j], t)
    if isinstance(motion_or_poses, VehicleMotion):
        xy_yaw = motion_or_poses.at(t).poses().xy_yaw
    else:
        xy_yaw = interpolate_poses(motion_or_poses, t).xy_yaw
    is_outlier = rng.random(len(t)) < outlier_fraction
    out: list[PoseMeasurement] = []
    for k in range(len(t)):
        x, y, yaw = xy_yaw[k]
        A = _along_across_factor(sigma_xy_m, float(yaw), along_track_factor)
        cov = _cov_from_factor(A, None if position_only else sigma_yaw_rad)
        # e = A n with A A^T = cov, written out: rng.multivariate_normal factors cov by an SVD whose basis, for
        # the near-isotropic covariances here, depends on the LAPACK/BLAS kernel, i.e. on the CPU.
        n_k = rng.standard_normal(len(cov))
        e = np.array([A[0, 0] * n_k[0] + A[0, 1] * n_k[1], A[1, 0] * n_k[0] + A[1, 1] * n_k[1]])
        if not position_only:
            e = np.append(e, sigma_yaw_rad * n_k[2])
        z = np.array([x, y, yaw])[: len(cov)] + e
        if is_outlier[k]:
            r = rng.uniform(*outlier_range_m)
            a = rng.uniform(-math.pi, math.pi)
            z[:2] += r * np.array([math.cos(a), math.sin(a)])
            if not position_only:
                z[2] += rng.uniform(-outlier_yaw_max_rad, outlier_yaw_max_rad)
        yaw_m = None if position_only else float(wrap_angle_rad(z[2]))
        out.append(PoseMeasurement(float(t[k]), z[:2], yaw_m, cov, "sim_outlier" if is_outlier[k] else "sim"))
    return tuple(out)
