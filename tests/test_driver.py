"""The epoch driver (geoloc.estimation.driver): the one way any estimator is fed, by a drive's measurements
(run_estimator) or by the closed loop (StreamingTracker); its order checks and failure messages."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.estimation.driver import EpochDriver
from geoloc.estimation.ekf import EkfEstimator
from geoloc.estimation.interface import EstimationError, InitialState, run_estimator
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion


@pytest.fixture(scope="module")
def drive():
    motion = random_drive_motion(seed=3, duration_s=12.0)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(1))
    meas = simulate_pose_measurements(motion, 2.0, 0.5, np.deg2rad(0.5), np.random.default_rng(2),
                                      t_start_s=float(motion.t_s[0]) + 0.5)  # fmt: skip
    T0 = motion.at(np.array([motion.t_s[0]])).poses().T_world_body[0]
    initial = InitialState(T0, np.diag([0.25, 0.25, 1e-4]), np.zeros(3), 1.0)
    return imu, meas, initial, float(motion.t_s[0])


def test_driven_by_hand_it_gives_what_run_estimator_gives(drive):
    """IMU pushed in chunks, epochs stepped one by one: the same trajectory as run_estimator over the drive."""
    imu, meas, initial, t0 = drive
    ref, _ = run_estimator(EkfEstimator(), imu, meas, initial, t0)
    driver = EpochDriver(EkfEstimator(), initial, t0)
    for i in range(0, len(imu.t_s), 37):
        driver.push_imu(imu.rows(i, min(i + 37, len(imu.t_s))))
    for m in meas:
        driver.predict(m.t_s)  # a prediction between epochs changes nothing
        driver.step(m.t_s, m)
    causal, _ = driver.trajectories()
    np.testing.assert_array_equal(causal.T_world_body, ref.T_world_body)
    np.testing.assert_array_equal(causal.cov_xy_yaw, ref.cov_xy_yaw)


def test_order_is_checked(drive):
    imu, meas, initial, t0 = drive
    driver = EpochDriver(EkfEstimator(), initial, t0)
    driver.push_imu(imu.rows(0, 50))
    with pytest.raises(ValueError, match="not after the last pushed one"):
        driver.push_imu(imu.rows(10, 60))
    driver.step(t0 + 0.3)
    with pytest.raises(ValueError, match=r"epoch t=.* not after the last epoch"):
        driver.step(t0 + 0.2)


class _FailsAt(EkfEstimator):
    name = "fails_at"

    def __init__(self, t_fail_s: float):
        super().__init__()
        self.t_fail_s = t_fail_s

    def step(self, t_s, measurement=None):
        if t_s >= self.t_fail_s:
            raise RuntimeError("Indeterminate linear system near variable 7\nsecond line")
        return super().step(t_s, measurement)


def test_a_failure_names_the_estimator_the_epoch_and_the_last_inputs(drive):
    imu, meas, initial, t0 = drive
    t_fail = float(meas[4].t_s)
    with pytest.raises(EstimationError) as err:
        run_estimator(_FailsAt(t_fail), imu, meas, initial, t0)
    text = str(err.value)
    assert text.startswith(f"fails_at: RuntimeError: Indeterminate linear system near variable 7 at the epoch "
                           f"t={t_fail:.3f} s")  # fmt: skip
    k = int(np.searchsorted(imu.t_s, t_fail, side="right")) - 1  # the last sample handed over, as in the drive
    assert f"last IMU sample {k} at t={imu.t_s[k]:.3f} s" in text
    assert f"last measurement at t={meas[3].t_s:.3f} s" in text  # the one before the failing epoch
    assert "second line" not in text
