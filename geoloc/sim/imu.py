"""The IMU simulation of geoloc (the only one): specific force and angular rate from a :class:`VehicleMotion`.

Model, per sample ``k`` at time ``t_k`` (frames as in docs/CONVENTIONS.md; ``g_world = (0, 0, -9.81)``)::

    p_imu   = p_body + R_world_body r            (r = translation of T_body_imu: the lever arm)
    a_imu   = a_body + R_world_body (alpha x r + omega x (omega x r))     (omega, alpha in the body frame)
    f_imu   = R_imu_world (a_imu - g_world)      (at rest, an up axis reads +9.81)
    w_imu   = R_imu_body omega
    accel_k = f_imu + b_a(t_k) + n_a,k           gyro_k = w_imu + b_g(t_k) + n_g,k

Noise units follow GTSAM's ``PreintegrationParams`` / ``PreintegrationCombinedParams`` exactly, so the same
:class:`ImuNoiseConfig` numbers go into the factor graph unchanged:

- ``accel_noise_density_mps2_rthz`` ((m/s^2)/sqrt(Hz)) and ``gyro_noise_density_radps_rthz`` ((rad/s)/sqrt(Hz)) are
  *continuous-time* white-noise densities sigma_c: GTSAM takes ``accelerometerCovariance = sigma_c^2 I`` and divides it
  by ``dt`` per integrated sample. The simulation draws each sample's noise with the discrete sigma
  ``sigma_c / sqrt(dt)`` (0.1 m/s^2 and 1.75e-3 rad/s at 100 Hz for the KITTI figures).
- ``accel_bias_rw_mps2_rts`` ((m/s^2)/sqrt(s)) and ``gyro_bias_rw_radps_rts`` ((rad/s)/sqrt(s)) are
  continuous-time random walks: GTSAM's ``biasAccCovariance = sigma^2 I`` (CombinedImuFactor) grows the
  bias covariance by ``sigma^2 dt``; a ``BetweenFactor<imuBias::ConstantBias>`` over an interval ``T`` takes sigma
  ``sigma sqrt(T)``. The simulation adds ``sigma sqrt(dt) n`` to the bias at each sample.
- ``accel_bias_sigma_mps2`` / ``gyro_bias_sigma_radps``: the turn-on bias, drawn once per drive; use them as the
  prior sigmas of the first bias.

The defaults are the KITTI figures of gtsam's ``KittiEquivBiasedImu_metadata.txt`` (AccelerometerSigma 0.01,
GyroscopeSigma 1.75e-4, AccelerometerBiasSigma 1.67e-4, GyroscopeBiasSigma 2.91e-6, AverageDeltaT 0.01), read
with the continuous-time meaning above; the turn-on sigmas are ours (that file has none).

:func:`integrate_imu` is the strapdown reference integrator (rotation by the midpoint rate, velocity and position
exact for piecewise-linear world acceleration) used by the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from geoloc.sim.motion import VehicleMotion
from geoloc.types import ImuSamples

__all__ = [
    "GRAVITY_WORLD_MPS2",
    "ImuNoiseConfig",
    "SimulatedImu",
    "StrapdownResult",
    "simulate_imu",
    "simulate_imu_with_bias",
    "integrate_imu",
    "so3_exp",
]

GRAVITY_WORLD_MPS2 = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class ImuNoiseConfig:
    """IMU noise (units and meaning: see the module docstring; they are GTSAM's).

    Attributes:
        rate_hz: nominal sampling rate of the simulated IMU.
        accel_noise_density_mps2_rthz: accelerometer white-noise density, (m/s^2)/sqrt(Hz) (continuous time).
        gyro_noise_density_radps_rthz: gyroscope white-noise density, (rad/s)/sqrt(Hz) (continuous time).
        accel_bias_rw_mps2_rts: accelerometer bias random walk, (m/s^2)/sqrt(s).
        gyro_bias_rw_radps_rts: gyroscope bias random walk, (rad/s)/sqrt(s).
        accel_bias_sigma_mps2: turn-on accelerometer bias sigma per axis, m/s^2.
        gyro_bias_sigma_radps: turn-on gyroscope bias sigma per axis, rad/s.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "rate_hz": ">0",
        "accel_noise_density_mps2_rthz": ">=0",
        "gyro_noise_density_radps_rthz": ">=0",
        "accel_bias_rw_mps2_rts": ">=0",
        "gyro_bias_rw_radps_rts": ">=0",
        "accel_bias_sigma_mps2": ">=0",
        "gyro_bias_sigma_radps": ">=0",
    }

    rate_hz: float = 100.0
    accel_noise_density_mps2_rthz: float = 0.01
    gyro_noise_density_radps_rthz: float = 1.75e-4
    accel_bias_rw_mps2_rts: float = 1.67e-4
    gyro_bias_rw_radps_rts: float = 2.91e-6
    accel_bias_sigma_mps2: float = 0.005
    gyro_bias_sigma_radps: float = 2.0e-5

    @staticmethod
    def noise_free() -> ImuNoiseConfig:
        """All noise terms zero."""
        return ImuNoiseConfig(100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def scaled(self, white_noise: float, bias_rw: float) -> ImuNoiseConfig:
        """This IMU with its white-noise densities times ``white_noise`` and its bias random walks times
        ``bias_rw`` (turn-on biases and rate kept): an IMU noisier than its datasheet."""
        return replace(
            self,
            accel_noise_density_mps2_rthz=white_noise * self.accel_noise_density_mps2_rthz,
            gyro_noise_density_radps_rthz=white_noise * self.gyro_noise_density_radps_rthz,
            accel_bias_rw_mps2_rts=bias_rw * self.accel_bias_rw_mps2_rts,
            gyro_bias_rw_radps_rts=bias_rw * self.gyro_bias_rw_radps_rts,
        )


@dataclass(frozen=True, eq=False)
class SimulatedImu:
    """Simulated samples and the true biases that went into them.

    Attributes:
        samples: the IMU samples (what a real IMU would give).
        accel_bias_mps2: true accelerometer bias per sample, shape (N, 3).
        gyro_bias_radps: true gyroscope bias per sample, shape (N, 3).
    """

    samples: ImuSamples
    accel_bias_mps2: np.ndarray
    gyro_bias_radps: np.ndarray


def _skew(v: np.ndarray) -> np.ndarray:
    o = np.zeros(v.shape[:-1])
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(v.shape[:-1] + (3, 3))


def _rows_times(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``v @ R`` for (N, 3) rows and a (3, 3) matrix, summed in a fixed order: BLAS's ``dgemm`` would sum by the
    CPU's kernel, and the same seed would give other bits on another CPU (docs/CONVENTIONS.md)."""
    return v[:, :1] * R[0] + v[:, 1:2] * R[1] + v[:, 2:3] * R[2]


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vectors, shape (..., 3), to rotations, shape (..., 3, 3)."""
    phi = np.asarray(phi, np.float64)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = _skew(phi)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    return np.eye(3) + a * K + b * (K @ K)


def simulate_imu_with_bias(
    motion: VehicleMotion,
    T_body_imu: np.ndarray | None = None,
    noise: ImuNoiseConfig | None = None,
    rng: np.random.Generator | None = None,
    rate_hz: float | None = None,
) -> SimulatedImu:
    """Simulates an IMU rigidly mounted on the body (see the module docstring for the model).

    Args:
        motion: ground-truth body motion.
        T_body_imu: IMU mounting, shape (4, 4); identity when None.
        noise: noise figures, or None for a perfect IMU.
        rng: random generator for the noise (required when ``noise`` has non-zero terms; default seed 0).
        rate_hz: sample at this rate (through ``motion.at``); None samples at the motion's own times.

    Returns:
        Samples and true biases.
    """
    if rate_hz is not None:
        if rate_hz <= 0:
            raise ValueError(f"simulate_imu: rate_hz must be positive, got {rate_hz}")
        n = int(math.floor(motion.duration_s * rate_hz + 1e-9)) + 1
        motion = motion.at(motion.t_s[0] + np.arange(n) / rate_hz)
    T = np.eye(4) if T_body_imu is None else np.asarray(T_body_imu, np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"simulate_imu: T_body_imu must have shape (4, 4), got {T.shape}")
    R_body_imu, r_body = T[:3, :3], T[:3, 3]
    R_wb = motion.R_world_body
    omega = motion.angular_velocity_body_radps
    acc = motion.accel_world_mps2
    if np.any(r_body != 0):
        alpha = motion.angular_accel_body_radps2()
        lever = np.cross(alpha, r_body) + np.cross(omega, np.cross(omega, r_body))
        acc = acc + np.einsum("nij,nj->ni", R_wb, lever)
    f_body = np.einsum("nji,nj->ni", R_wb, acc - GRAVITY_WORLD_MPS2)
    f_imu = _rows_times(f_body, R_body_imu)  # R_imu_body f = (R_body_imu^T f)
    w_imu = _rows_times(omega, R_body_imu)
    n = len(motion)
    ba = np.zeros((n, 3))
    bg = np.zeros((n, 3))
    if noise is not None:
        rng = rng if rng is not None else np.random.default_rng(0)
        dt = np.diff(motion.t_s, prepend=motion.t_s[0] - (motion.t_s[1] - motion.t_s[0] if n > 1 else 0.01))
        sq = np.sqrt(dt)[:, None]
        ba = noise.accel_bias_sigma_mps2 * rng.standard_normal(3) + np.cumsum(
            noise.accel_bias_rw_mps2_rts * sq * rng.standard_normal((n, 3)), axis=0
        )
        bg = noise.gyro_bias_sigma_radps * rng.standard_normal(3) + np.cumsum(
            noise.gyro_bias_rw_radps_rts * sq * rng.standard_normal((n, 3)), axis=0
        )
        f_imu = f_imu + ba + noise.accel_noise_density_mps2_rthz / sq * rng.standard_normal((n, 3))
        w_imu = w_imu + bg + noise.gyro_noise_density_radps_rthz / sq * rng.standard_normal((n, 3))
    return SimulatedImu(ImuSamples(motion.t_s, f_imu, w_imu), ba, bg)


def simulate_imu(
    motion: VehicleMotion,
    T_body_imu: np.ndarray | None = None,
    noise: ImuNoiseConfig | None = None,
    rng: np.random.Generator | None = None,
    rate_hz: float | None = None,
) -> ImuSamples:
    """Simulated IMU samples; see :func:`simulate_imu_with_bias` (same arguments) for the true biases too."""
    return simulate_imu_with_bias(motion, T_body_imu, noise, rng, rate_hz).samples


@dataclass(frozen=True, eq=False)
class StrapdownResult:
    """IMU-frame trajectory from strapdown integration.

    Attributes:
        t_s: shape (N,).
        R_world_imu: shape (N, 3, 3).
        position_world_m: IMU origin, shape (N, 3).
        velocity_world_mps: shape (N, 3).
    """

    t_s: np.ndarray
    R_world_imu: np.ndarray
    position_world_m: np.ndarray
    velocity_world_mps: np.ndarray


def integrate_imu(
    imu: ImuSamples,
    T_world_imu0: np.ndarray,
    v_world0_mps: np.ndarray,
    g_world_mps2: np.ndarray = GRAVITY_WORLD_MPS2,
    accel_bias_mps2: np.ndarray | None = None,
    gyro_bias_radps: np.ndarray | None = None,
) -> StrapdownResult:
    """Strapdown integration of IMU samples (the reference dead reckoning of the tests).

    Between samples k and k+1: ``R_{k+1} = R_k Exp(dt (w_k + w_{k+1}) / 2 + dt^2 (w_k x w_{k+1}) / 12)``
    (midpoint rate and coning correction); the world acceleration
    ``a_k = R_k f_k + g`` is taken as linear in time, so velocity is trapezoidal and position gets
    ``v_k dt + (2 a_k + a_{k+1}) dt^2 / 6``.

    Args:
        imu: samples in the IMU frame.
        T_world_imu0: IMU pose at ``imu.t_s[0]``, shape (4, 4).
        v_world0_mps: IMU velocity at ``imu.t_s[0]``, shape (3,).
        g_world_mps2: gravity, shape (3,).
        accel_bias_mps2: subtracted from the accelerometer, shape (3,) or (N, 3); None for zero.
        gyro_bias_radps: subtracted from the gyroscope, shape (3,) or (N, 3); None for zero.

    Returns:
        The integrated trajectory at the sample times.
    """
    n = len(imu)
    if n < 1:
        raise ValueError("integrate_imu: no samples")
    f = imu.accel_mps2 - (0.0 if accel_bias_mps2 is None else np.asarray(accel_bias_mps2))
    w = imu.gyro_radps - (0.0 if gyro_bias_radps is None else np.asarray(gyro_bias_radps))
    dt = np.diff(imu.t_s)
    # midpoint rate plus the two-sample coning term (exact to third order for a linearly varying rate)
    phi = 0.5 * (w[:-1] + w[1:]) * dt[:, None] + np.cross(w[:-1], w[1:]) * (dt**2)[:, None] / 12.0
    dR = so3_exp(phi)
    R = np.empty((n, 3, 3))
    R[0] = np.asarray(T_world_imu0, np.float64)[:3, :3]
    for k in range(n - 1):
        R[k + 1] = R[k] @ dR[k]
    a = np.einsum("nij,nj->ni", R, f) + np.asarray(g_world_mps2, np.float64)
    dv = 0.5 * (a[:-1] + a[1:]) * dt[:, None]
    v = np.vstack([np.zeros((1, 3)), np.cumsum(dv, axis=0)]) + np.asarray(v_world0_mps, np.float64)
    dp = v[:-1] * dt[:, None] + (2 * a[:-1] + a[1:]) * (dt**2)[:, None] / 6
    p = np.vstack([np.zeros((1, 3)), np.cumsum(dp, axis=0)]) + np.asarray(T_world_imu0, np.float64)[:3, 3]
    return StrapdownResult(imu.t_s.copy(), R, p, v)
