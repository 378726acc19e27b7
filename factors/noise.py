"""Noise models: planar (x, y, yaw) covariances in the world frame <-> GTSAM Pose3 tangent space; robust kernels.

GTSAM perturbs a ``Pose3`` on the right, ``T' = T * Exp(xi)``, with ``xi = [omega (3), v (3)]`` expressed in the
BODY frame (rotation first). To first order a body-frame perturbation moves the pose in the world frame by
``e_world = [R omega, R v] = A xi`` with ``A = blockdiag(R, R)``; the world yaw changes by ``e_world[2]`` (exact
for zero roll and pitch). So an information matrix ``L_world`` over ``e_world`` becomes ``A^T L_world A`` in the
tangent space, and a tangent covariance ``P`` becomes ``S A P A^T S^T`` over (x, y, yaw) with ``S`` picking the
rows (3, 4, 2) of ``e_world``. See docs/estimators.md.
"""

from __future__ import annotations

from functools import lru_cache

import gtsam
import numpy as np

__all__ = [
    "XY_YAW_ROWS",
    "diagonal_sigmas",
    "robustify",
    "world_to_tangent",
    "pose_information_xy_yaw",
    "xy_yaw_cov_of_pose_cov",
]

#: rows of the world-aligned tangent error [rot_x, rot_y, rot_z, x, y, z] that hold (x, y, yaw)
XY_YAW_ROWS = (3, 4, 2)
_XY_YAW_BLOCK = np.ix_(XY_YAW_ROWS, XY_YAW_ROWS)

ROBUST_KERNELS = ("none", "huber", "cauchy")


def diagonal_sigmas(sigmas) -> gtsam.noiseModel.Diagonal:
    """A diagonal Gaussian noise model from sigmas (any shape that flattens to the factor's dimension)."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, np.float64).reshape(-1))


def robustify(model: gtsam.noiseModel.Base, robust: str, k: float) -> gtsam.noiseModel.Base:
    """Wraps ``model`` in an M-estimator: ``none`` (unchanged), ``huber`` or ``cauchy`` with threshold ``k``.

    Raises:
        ValueError: an unknown kernel name.
    """
    if robust == "none":
        return model
    if robust not in ("huber", "cauchy"):
        raise ValueError(f"measurement.robust: unknown kernel {robust!r}; expected one of {ROBUST_KERNELS}")
    return gtsam.noiseModel.Robust.Create(_m_estimator(robust, float(k)), model)


@lru_cache(maxsize=16)
def _m_estimator(robust: str, k: float) -> gtsam.noiseModel.mEstimator.Base:
    """One M-estimator per kernel and threshold, shared by the factors that use it (they are immutable)."""
    kernel = gtsam.noiseModel.mEstimator.Huber if robust == "huber" else gtsam.noiseModel.mEstimator.Cauchy
    return kernel.Create(k)


def world_to_tangent(R_world_body: np.ndarray) -> np.ndarray:
    """``A = blockdiag(R, R)``, shape (..., 6, 6): maps a body tangent vector [omega, v] to world-aligned axes."""
    R = np.asarray(R_world_body, np.float64)
    A = np.zeros(R.shape[:-2] + (6, 6))
    A[..., :3, :3] = R
    A[..., 3:, 3:] = R
    return A


def pose_information_xy_yaw(
    cov_xy_yaw: np.ndarray,
    R_world_body: np.ndarray,
    roll_pitch_sigma_rad: float,
    z_sigma_m: float,
) -> np.ndarray:
    """Information matrix in a Pose3's tangent space for a planar (x, y, yaw) covariance in the world frame.

    Args:
        cov_xy_yaw: covariance of (x_m, y_m, yaw_rad) in the world frame, shape (3, 3), positive definite.
        R_world_body: rotation of the pose the factor is anchored at, shape (3, 3).
        roll_pitch_sigma_rad: sigma of the world-aligned rotations about x and y.
        z_sigma_m: sigma of the world z.

    Returns:
        ``A^T L_world A``, shape (6, 6), symmetric positive definite.
    """
    L_world = np.zeros((6, 6))
    L_world[_XY_YAW_BLOCK] = np.linalg.inv(np.asarray(cov_xy_yaw, np.float64))
    L_world[0, 0] = L_world[1, 1] = 1.0 / roll_pitch_sigma_rad**2
    L_world[5, 5] = 1.0 / z_sigma_m**2
    A = world_to_tangent(R_world_body)
    L = A.T @ L_world @ A
    return 0.5 * (L + L.T)


def xy_yaw_cov_of_pose_cov(cov_pose: np.ndarray, R_world_body: np.ndarray) -> np.ndarray:
    """The (x_m, y_m, yaw_rad) world covariance of a Pose3 tangent covariance, shape (..., 3, 3).

    Args:
        cov_pose: marginal covariance of a Pose3 in its tangent space [omega, v] (GTSAM order), shape (..., 6, 6).
        R_world_body: the pose's rotation, shape (..., 3, 3).
    """
    J = world_to_tangent(R_world_body)[..., list(XY_YAW_ROWS), :]
    C = J @ np.asarray(cov_pose) @ np.swapaxes(J, -1, -2)
    return 0.5 * (C + np.swapaxes(C, -1, -2))
