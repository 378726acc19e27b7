"""Weak constraints for what planar measurements do not observe, and the optional non-holonomic constraint.

Documented choice (docs/estimators.md):

- Height: a ``GPSFactor`` at every epoch whose noise is loose in x and y and ``z_sigma_m`` in z, anchored at the
  initial height. It bounds the vertical channel, which the IMU alone lets drift quadratically, while leaving
  metres of real slope to the IMU.
- Roll and pitch: an ``AttitudeFactorPose3`` at every epoch (body z axis near world up, 2-D error in rad). Gravity
  already makes them observable; the prior only bounds them when the vehicle is at rest or the IMU is poor.
- Non-holonomic (optional): a ``PriorFactorVector`` of zero on the world velocity with information only along the
  body's lateral and vertical axes of the predicted pose (their directions are frozen when the factor is made,
  since no built-in factor couples a Pose3 and a velocity this way; the heading error of the prediction, about a
  degree, turns into a small lateral bias). Batch smoothing refreezes the directions around its solution.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.config import ConstraintConfig
from factors.noise import diagonal_sigmas

__all__ = ["height_prior", "attitude_prior", "nonholonomic_prior", "LOOSE_SIGMA"]

#: sigma of the unconstrained directions (m for positions, m/s for velocities)
LOOSE_SIGMA = 1e3


def height_prior(key: int, z_ref_m: float, cfg: ConstraintConfig) -> gtsam.GPSFactor | None:
    """Height near ``z_ref_m`` (sigma ``cfg.z_sigma_m``), or None when disabled."""
    if cfg.z_sigma_m <= 0:
        return None
    model = diagonal_sigmas([LOOSE_SIGMA, LOOSE_SIGMA, cfg.z_sigma_m])
    return gtsam.GPSFactor(key, np.array([0.0, 0.0, z_ref_m]), model)


def attitude_prior(key: int, cfg: ConstraintConfig) -> gtsam.AttitudeFactorPose3 | None:
    """Body z axis near world up (sigma ``cfg.roll_pitch_sigma_rad``), or None when disabled."""
    if cfg.roll_pitch_sigma_rad <= 0:
        return None
    up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    return gtsam.AttitudeFactorPose3(key, up, diagonal_sigmas([cfg.roll_pitch_sigma_rad] * 2), up)


def nonholonomic_prior(velocity_key: int, R_world_body: np.ndarray, cfg: ConstraintConfig) -> gtsam.PriorFactorVector:
    """No sideways or vertical body velocity, along the axes of ``R_world_body`` (shape (3, 3))."""
    lateral, vertical = R_world_body[:, 1], R_world_body[:, 2]
    info = (
        np.outer(lateral, lateral) / cfg.lateral_sigma_mps**2
        + np.outer(vertical, vertical) / cfg.vertical_sigma_mps**2
        + np.eye(3) / LOOSE_SIGMA**2
    )
    return gtsam.PriorFactorVector(velocity_key, np.zeros(3), gtsam.noiseModel.Gaussian.Information(info))
