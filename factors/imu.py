"""IMU preintegration: GTSAM parameters from config, and a buffer that integrates time-ordered samples to epochs.

Samples are instantaneous readings at their times. Between two samples the reading is interpolated linearly,
and each piece of an interval is integrated with the interpolated value at its midpoint (midpoint rule; a
zero-order hold would lag by half a sample: 1.3 mrad of yaw per 5 s at 0.25 rad/s and 100 Hz). After the last
sample received, the reading is held up to the epoch; before the first sample, the first is held backwards.
Gaps longer than ``max_gap_s`` are bridged the same way and logged.
"""

from __future__ import annotations

import logging

import gtsam
import numba
import numpy as np

from factors.config import ImuPreintegrationConfig
from geoloc.types import ImuSamples

__all__ = ["preintegration_params", "ImuBuffer"]

log = logging.getLogger(__name__)


def preintegration_params(cfg: ImuPreintegrationConfig, T_body_imu: np.ndarray | None = None):
    """``PreintegrationCombinedParams`` for a z-up world (gravity ``(0, 0, -g)``) from the config's noise figures.

    Args:
        cfg: the IMU noise the estimator assumes.
        T_body_imu: the IMU's pose in the body frame, shape (4, 4); None means identity. GTSAM corrects the
            measurements to the body frame (``body_P_sensor``), so the states are body poses.
    """
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(cfg.gravity_mps2)
    eye = np.eye(3)
    p.setAccelerometerCovariance(eye * cfg.accel_noise_density_mps2_rthz**2)
    p.setGyroscopeCovariance(eye * cfg.gyro_noise_density_radps_rthz**2)
    p.setIntegrationCovariance(eye * cfg.integration_noise_density_mps_rthz**2)
    p.setBiasAccCovariance(eye * cfg.accel_bias_rw_mps2_rts**2)
    p.setBiasOmegaCovariance(eye * cfg.gyro_bias_rw_radps_rts**2)
    p.setOmegaCoriolis(np.zeros(3))
    if T_body_imu is not None and not np.allclose(T_body_imu, np.eye(4), atol=1e-12):
        p.setBodyPSensor(gtsam.Pose3(np.asarray(T_body_imu, np.float64)))
    return p


class ImuBuffer:
    """Time-ordered IMU samples not yet integrated, and the sample that is being held.

    Args:
        params: preintegration parameters.
        t0_s: the time integration starts from (the first epoch).
        max_gap_s: gaps longer than this are logged.
    """

    def __init__(self, params, t0_s: float, max_gap_s: float = 0.5):
        self.params = params
        self.max_gap_s = max_gap_s
        self._cursor_s = float(t0_s)
        self._held: tuple[float, np.ndarray, np.ndarray] | None = None
        self._t = np.zeros(0)
        self._acc = np.zeros((0, 3))
        self._gyr = np.zeros((0, 3))
        self._last_t_s = -np.inf

    @property
    def cursor_s(self) -> float:
        """Time up to which samples have been integrated."""
        return self._cursor_s

    def add(self, samples: ImuSamples) -> None:
        """Appends samples (later than every sample added before; samples before the cursor are dropped).

        Raises:
            ValueError: samples that go back in time.
        """
        if len(samples) == 0:
            return
        if samples.t_s[0] <= self._last_t_s:
            raise ValueError(
                f"IMU samples out of order: sample at t={samples.t_s[0]:.6f} s after one at {self._last_t_s:.6f} s"
            )
        self._last_t_s = float(samples.t_s[-1])
        self._t = np.concatenate([self._t, samples.t_s])
        self._acc = np.concatenate([self._acc, samples.accel_mps2])
        self._gyr = np.concatenate([self._gyr, samples.gyro_radps])

    def integrate_to(self, pim, t_s: float, consume: bool = True) -> None:
        """Integrates the buffered samples from the cursor up to ``t_s`` into ``pim``.

        Args:
            pim: a GTSAM preintegration object (``PreintegratedCombinedMeasurements``).
            t_s: the epoch to integrate to (>= cursor).
            consume: advance the cursor and drop the used samples; False leaves the buffer as it was.
        """
        cursor = self._cursor_s
        held = self._held
        k = int(np.searchsorted(self._t, t_s, side="right"))
        if held is None:
            if len(self._t) == 0:
                raise ValueError(f"no IMU sample to integrate from t={cursor:.6f} s to t={t_s:.6f} s")
            held = (cursor, self._acc[0], self._gyr[0])
        f = int(np.searchsorted(self._t[:k], cursor, side="right"))  # samples up to the cursor are only held
        if f > 0:
            held = (self._t[f - 1], self._acc[f - 1], self._gyr[f - 1])
        if k > f:  # one piece per sample, from the cursor or the previous sample
            t = self._t[f:k]
            acc, gyr, dt = _midpoint_readings(t, self._acc[f:k], self._gyr[f:k], cursor, *held)
            if consume:
                for g in np.flatnonzero(dt > self.max_gap_s):
                    log.warning("IMU gap of %.3f s before t=%.6f s: bridged by interpolation", dt[g], t[g])
            for acc_i, gyr_i, dt_i in zip(acc, gyr, dt, strict=True):
                pim.integrateMeasurement(acc_i, gyr_i, dt_i)
            cursor = float(t[-1])
            held = (t[-1], self._acc[k - 1], self._gyr[k - 1])
        dt = t_s - cursor
        if dt > 0.0:
            if dt > self.max_gap_s and consume:
                log.warning("IMU gap of %.3f s before epoch t=%.6f s: bridged by holding the last sample", dt, t_s)
            pim.integrateMeasurement(held[1], held[2], dt)
            cursor = t_s
        if consume:
            self._cursor_s = max(cursor, float(t_s))
            self._held = held
            self._t, self._acc, self._gyr = self._t[k:], self._acc[k:], self._gyr[k:]


@numba.njit(cache=True)
def _midpoint_readings(
    t_s: np.ndarray,
    accel_mps2: np.ndarray,
    gyro_radps: np.ndarray,
    cursor_s: float,
    held_t_s: float,
    held_accel_mps2: np.ndarray,
    held_gyro_radps: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pieces up to each sample: from the cursor (the first) or the previous sample, the reading at the piece's
    midpoint interpolated between the reading before (the held sample for the first) and the sample's.

    Args:
        t_s: the samples' times, after the cursor, shape (m,); accel_mps2, gyro_radps: their readings, (m, 3).
        cursor_s: the time integrated up to; held_*: the sample held there (at or before it).

    Returns:
        (accelerations (m, 3), angular rates (m, 3), lengths (m,)) of the pieces.
    """
    m = len(t_s)
    accel_out, gyro_out, dt_s = np.empty((m, 3)), np.empty((m, 3)), np.empty(m)
    for i in range(m):
        t_from = cursor_s if i == 0 else t_s[i - 1]
        t_held = held_t_s if i == 0 else t_s[i - 1]
        dt_s[i] = t_s[i] - t_from
        span = t_s[i] - t_held
        a = (0.5 * (t_from + t_s[i]) - t_held) / span if span > 0 else 1.0
        b = 1 - a
        for j in range(3):
            accel_before = held_accel_mps2[j] if i == 0 else accel_mps2[i - 1, j]
            gyro_before = held_gyro_radps[j] if i == 0 else gyro_radps[i - 1, j]
            accel_out[i, j] = b * accel_before + a * accel_mps2[i, j]
            gyro_out[i, j] = b * gyro_before + a * gyro_radps[i, j]
    return accel_out, gyro_out, dt_s
