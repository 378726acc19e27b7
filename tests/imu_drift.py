"""Expected IMU dead-reckoning drift from the noise figures alone, for tests that bound a drift.

Written independently of geoloc's simulator and integrators: to first order, the error of a dead reckoning that
ignores the IMU noise is a linear function of the noise processes (white noise, turn-on bias and bias random walk,
with the continuous-time meaning of :class:`geoloc.sim.imu.ImuNoiseConfig`), so its covariance follows from the
error dynamics ``e' = A(t) e + G n`` along the ground-truth motion: ``P_{k+1} = F P_k F^T + Q h``, with
``F = exp(A h)`` (A is nilpotent here: the series stops at the cube) and ``Q`` the white-noise intensities.

A drift check then compares the drifts of a few seeds with that covariance: :func:`drift_ratio` is the RMS
Mahalanobis distance per dimension, about 1 when the simulated noise is the configured one, about ``s`` when the
noise is ``s`` times off. :data:`RATIO_BOUNDS` allow a factor of 3 either way (for 3 seeds of a 2-D drift, a
consistent simulation falls outside with probability 0.5%: chi-square(6) below 6/9); a 10x noise slip gives a ratio
near 10 or 0.1.
"""

from __future__ import annotations

import numpy as np

from geoloc.sim.imu import ImuNoiseConfig
from geoloc.sim.motion import VehicleMotion

GRAVITY_MPS2 = 9.81
RATIO_BOUNDS = (1.0 / 3.0, 3.0)


def _propagate(A_steps: np.ndarray, q: np.ndarray, P0: np.ndarray, h: float) -> np.ndarray:
    P = P0.copy()
    eye = np.eye(len(P0))
    Qd = np.diag(q) * h
    for A in A_steps:
        Ah = A * h
        Ah2 = Ah @ Ah
        F = eye + Ah + Ah2 / 2 + Ah2 @ Ah / 6
        P = F @ P @ F.T + Qd
    return P


def _grid(motion: VehicleMotion, step_s: float) -> tuple[VehicleMotion, float]:
    n = max(int(round(motion.duration_s / step_s)), 1)
    h = motion.duration_s / n
    return motion.at(motion.t_s[0] + h * np.arange(n)), h


def strapdown_drift_cov(motion: VehicleMotion, noise: ImuNoiseConfig, step_s: float = 0.1) -> np.ndarray:
    """Covariance (3, 3) of the final position error of full 3-D strapdown integration of an IMU on the body.

    Error state (world frame): attitude ``th`` (R_est = Exp(th) R), velocity, position, gyro and accelerometer
    bias (IMU frame): ``th' = R b_g + R n_g``, ``v' = -[R f]x th + R b_a + R n_a``, ``p' = v``, ``b' = n_b``, with
    ``R f = a_world + (0, 0, g)`` the specific force in the world frame.
    """
    m, h = _grid(motion, step_s)
    R = m.R_world_body
    f = m.accel_world_mps2 + [0.0, 0.0, GRAVITY_MPS2]
    A = np.zeros((len(m), 15, 15))  # th 0:3, v 3:6, p 6:9, b_g 9:12, b_a 12:15
    A[:, 0:3, 9:12] = R
    A[:, 3, 1], A[:, 3, 2] = f[:, 2], -f[:, 1]  # -[f]x
    A[:, 4, 0], A[:, 4, 2] = -f[:, 2], f[:, 0]
    A[:, 5, 0], A[:, 5, 1] = f[:, 1], -f[:, 0]
    A[:, 3:6, 12:15] = R
    A[:, 6:9, 3:6] = np.eye(3)
    q = np.zeros(15)
    q[0:3] = noise.gyro_noise_density_radps_rthz**2
    q[3:6] = noise.accel_noise_density_mps2_rthz**2
    q[9:12] = noise.gyro_bias_rw_radps_rts**2
    q[12:15] = noise.accel_bias_rw_mps2_rts**2
    P0 = np.zeros((15, 15))
    P0[9:12, 9:12] = np.eye(3) * noise.gyro_bias_sigma_radps**2
    P0[12:15, 12:15] = np.eye(3) * noise.accel_bias_sigma_mps2**2
    return _propagate(A, q, P0, h)[6:9, 6:9]


def planar_drift_cov(motion: VehicleMotion, noise: ImuNoiseConfig, step_s: float = 0.1) -> np.ndarray:
    """Covariance (2, 2) of the final (x, y) error of planar dead reckoning from the yaw rate and forward accel.

    Error state: yaw, speed, x, y, yaw-rate bias, forward-accel bias: ``yaw' = b_w + n_w``, ``v' = b_a + n_a``,
    ``(x, y)' = u v' + n v yaw'`` with ``u`` the heading and ``n`` its left normal (the noise of one gyro axis and
    one accelerometer axis).
    """
    m, h = _grid(motion, step_s)
    yaw = m.rpy_rad[:, 2]
    speed = m.speed_mps
    A = np.zeros((len(m), 6, 6))  # yaw 0, v 1, x 2, y 3, b_w 4, b_a 5
    A[:, 0, 4] = 1.0
    A[:, 1, 5] = 1.0
    A[:, 2, 1], A[:, 2, 0] = np.cos(yaw), -speed * np.sin(yaw)
    A[:, 3, 1], A[:, 3, 0] = np.sin(yaw), speed * np.cos(yaw)
    q = np.array(
        [noise.gyro_noise_density_radps_rthz**2, noise.accel_noise_density_mps2_rthz**2, 0.0, 0.0]
        + [noise.gyro_bias_rw_radps_rts**2, noise.accel_bias_rw_mps2_rts**2]
    )
    P0 = np.diag([0.0, 0.0, 0.0, 0.0, noise.gyro_bias_sigma_radps**2, noise.accel_bias_sigma_mps2**2])
    return _propagate(A, q, P0, h)[2:4, 2:4]


def drift_ratio(errors: np.ndarray, cov: np.ndarray) -> float:
    """RMS Mahalanobis distance per dimension of drifts (K, d) under ``cov`` (d, d): about 1 when consistent."""
    e = np.atleast_2d(errors)
    d2 = np.einsum("ni,ij,nj->n", e, np.linalg.inv(cov), e)
    return float(np.sqrt(np.mean(d2) / e.shape[1]))


def drift_is_consistent(errors: np.ndarray, cov: np.ndarray) -> bool:
    """Whether the drifts are those of the configured noise, within :data:`RATIO_BOUNDS`."""
    return RATIO_BOUNDS[0] < drift_ratio(errors, cov) < RATIO_BOUNDS[1]


def scaled_noise(noise: ImuNoiseConfig, scale: float) -> ImuNoiseConfig:
    """Every noise figure of ``noise`` times ``scale`` (a unit slip), same rate."""
    return ImuNoiseConfig(
        noise.rate_hz,
        scale * noise.accel_noise_density_mps2_rthz,
        scale * noise.gyro_noise_density_radps_rthz,
        scale * noise.accel_bias_rw_mps2_rts,
        scale * noise.gyro_bias_rw_radps_rts,
        scale * noise.accel_bias_sigma_mps2,
        scale * noise.gyro_bias_sigma_radps,
    )
