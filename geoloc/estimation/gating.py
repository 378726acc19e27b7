"""Measurement gating shared by every estimator: the planar innovation and chi-square quantiles.

The innovation of a planar measurement ``z = (x_m, y_m[, yaw_rad])`` against a state's ``(x_m, y_m, yaw_rad)``
is ``z - state`` with the yaw difference wrapped to [-pi, pi); a gate compares its squared Mahalanobis distance
with :func:`chi2_quantile` of the measurement's degrees of freedom (3 with yaw, 2 without).
"""

from __future__ import annotations

import math

import numpy as np

from geoloc.geometry import wrap_angle_rad
from geoloc.types import PoseMeasurement

__all__ = ["chi2_quantile", "innovation", "innovations", "mahalanobis2", "mahalanobis2_many", "position_sigma_m"]


def innovation(m: PoseMeasurement, xy_yaw: np.ndarray) -> np.ndarray:
    """``m.z - xy_yaw[:d]`` with the yaw component wrapped, shape (d,), d = 3 with yaw, 2 without.

    Args:
        m: the measurement (world frame).
        xy_yaw: the state's (x_m, y_m, yaw_rad) in the world frame, shape (3,).
    """
    return innovations(np.asarray(m.z, np.float64), xy_yaw)


def innovations(z: np.ndarray, xy_yaw: np.ndarray) -> np.ndarray:
    """``z - xy_yaw[..., :d]`` with the yaw component wrapped, shape (..., d).

    Args:
        z: measurements (x_m, y_m[, yaw_rad]) in the world frame, shape (..., d), d = 3 with yaw, 2 without.
        xy_yaw: the states' (x_m, y_m, yaw_rad) in the world frame, shape (..., 3).
    """
    d = z.shape[-1]
    y = np.asarray(z, np.float64) - np.asarray(xy_yaw, np.float64)[..., :d]
    if d == 3:
        y[..., 2] = wrap_angle_rad(y[..., 2])
    return y


def mahalanobis2(m: PoseMeasurement, xy_yaw: np.ndarray, cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of :func:`innovation` under ``cov`` (shape (d, d), e.g. the state's
    covariance plus the measurement's)."""
    y = innovation(m, xy_yaw)
    return float(y @ np.linalg.solve(cov, y))


def mahalanobis2_many(z: np.ndarray, xy_yaw: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances of :func:`innovations`, shape (K,).

    Args:
        z: measurements of one kind (all with yaw, or all without), shape (K, d).
        xy_yaw: the states', shape (K, 3).
        cov: the covariances, shape (K, d, d).
    """
    y = innovations(z, xy_yaw)
    return np.einsum("ki,ki->k", y, np.linalg.solve(cov, y[:, :, None])[:, :, 0])


def position_sigma_m(cov_xy_yaw: np.ndarray) -> float:
    """The largest position sigma of an (x_m, y_m[, yaw_rad]) covariance, shape (d, d): the square root of its
    position block's largest eigenvalue (huge in a direction a registration does not measure)."""
    c = np.asarray(cov_xy_yaw, np.float64)[:2, :2]
    w = np.linalg.eigvalsh(0.5 * (c + c.T))
    return float(math.sqrt(max(float(w[-1]), 0.0)))


def _chi2_cdf(x: float, dof: int) -> float:
    """Regularised lower incomplete gamma P(dof/2, x/2) by its power series."""
    if x <= 0:
        return 0.0
    s, z = dof / 2.0, x / 2.0
    term = 1.0 / s
    total = term
    n = 0
    while term > 1e-16 * total and n < 10000:
        n += 1
        term *= z / (s + n)
        total += term
    return math.exp(s * math.log(z) - z - math.lgamma(s)) * total


def chi2_quantile(probability: float, dof: int) -> float:
    """The chi-square quantile (inverse CDF) by bisection, for gates."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"chi2_quantile: probability {probability} not in (0, 1)")
    lo, hi = 0.0, 1.0
    while _chi2_cdf(hi, dof) < probability:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _chi2_cdf(mid, dof) < probability:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-10 * hi:
            break
    return 0.5 * (lo + hi)
