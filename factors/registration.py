"""The registration factor: a planar (x, y, yaw) pose measurement with a full 3x3 covariance, from built-ins.

- With yaw: ``PriorFactorPose3`` at ``T_m = (Rz(yaw_m), (x_m, y_m, z_ref))`` with a 6x6 Gaussian in the pose's
  tangent space: the world (x, y, yaw) information rotated into the body frame of ``T_m``
  (:func:`factors.noise.pose_information_xy_yaw`), ``loose_sigma`` on roll, pitch and z. Its whitened error
  equals the exact planar Mahalanobis error when the yaw matches, and to first order otherwise (same zero, same
  Hessian); at second order the Pose3 logarithm rotates the translation error by half the yaw error
  (``v = R_m^T dt - omega x v / 2 + ...``). tests/test_factors_registration.py checks all three.
- Position only: ``GPSFactor`` (error = world translation minus measured point, exactly linear) with the 2x2
  covariance and ``loose_sigma`` on z.
- Both wrap into Huber or Cauchy by config (:func:`factors.noise.robustify`).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.config import MeasurementFactorConfig
from factors.noise import pose_information_xy_yaw, robustify
from geoloc.geometry import rot_z
from geoloc.types import PoseMeasurement

__all__ = ["pose_measurement_factor"]


def pose_measurement_factor(
    key: int, measurement: PoseMeasurement, z_ref_m: float, cfg: MeasurementFactorConfig
) -> gtsam.NoiseModelFactor:
    """The factor of one measurement on the pose variable ``key``.

    Args:
        key: the Pose3 variable (``T_world_body``).
        measurement: planar pose or position in the world frame.
        z_ref_m: height at which the measurement is anchored (the current estimate's: z is not measured).
        cfg: robust kernel, loose sigma, covariance scale.

    Returns:
        ``PriorFactorPose3`` (with yaw) or ``GPSFactor`` (position only).
    """
    cov = np.asarray(measurement.cov) * cfg.cov_scale
    x_m, y_m = measurement.xy_m
    if measurement.has_yaw:
        R = rot_z(float(measurement.yaw_rad))
        info = pose_information_xy_yaw(cov, R, cfg.loose_sigma, cfg.loose_sigma)
        model = robustify(gtsam.noiseModel.Gaussian.Information(info), cfg.robust, cfg.robust_k)
        return gtsam.PriorFactorPose3(key, gtsam.Pose3(gtsam.Rot3(R), np.array([x_m, y_m, z_ref_m])), model)
    cov3 = np.zeros((3, 3))
    cov3[:2, :2] = cov
    cov3[2, 2] = cfg.loose_sigma**2
    model = robustify(gtsam.noiseModel.Gaussian.Covariance(cov3), cfg.robust, cfg.robust_k)
    return gtsam.GPSFactor(key, np.array([x_m, y_m, z_ref_m]), model)
