import numpy as np
import pytest

from geoloc.geometry import make_T, rpy_to_R
from geoloc.sim.imu import ImuNoiseConfig, integrate_imu, simulate_imu, simulate_imu_with_bias, so3_exp
from geoloc.sim.motion import random_drive_motion


@pytest.fixture(scope="module")
def drive():
    return random_drive_motion(11, 60.0)


def test_at_rest_reads_gravity_up(drive):
    imu = simulate_imu(drive)
    assert drive.speed_mps[0] < 1e-3
    np.testing.assert_allclose(imu.accel_mps2[0], [0.0, 0.0, 9.81], atol=0.01)
    np.testing.assert_allclose(imu.gyro_radps[0], 0.0, atol=1e-4)
    # an IMU mounted upside down reads -9.81 on its z axis
    flipped = simulate_imu(drive, make_T(rpy_to_R(np.pi, 0.0, 0.0), np.zeros(3)))
    assert flipped.accel_mps2[0, 2] == pytest.approx(-9.81, abs=0.01)


def test_noise_free_integration_reproduces_ground_truth(drive):
    imu = simulate_imu(drive)
    r = integrate_imu(imu, drive.T_world_body[0], drive.velocity_world_mps[0])
    err = np.linalg.norm(r.position_world_m - drive.position_world_m, axis=1)
    assert drive.duration_s == pytest.approx(60.0)
    assert err[-1] < 0.5 and err.max() < 0.5
    assert np.sum(np.linalg.norm(np.diff(drive.position_world_m, axis=0), axis=1)) > 200.0


def test_lever_arm_and_mounting_rotation(drive):
    T_body_imu = make_T(rpy_to_R(0.1, -0.05, 0.3), np.array([0.8, -0.4, 1.2]))
    imu = simulate_imu(drive, T_body_imu)
    R = drive.R_world_body
    r_b = T_body_imu[:3, 3]
    v0 = drive.velocity_world_mps[0] + R[0] @ np.cross(drive.angular_velocity_body_radps[0], r_b)
    r = integrate_imu(imu, drive.T_world_body[0] @ T_body_imu, v0)
    p_true = drive.position_world_m + np.einsum("nij,j->ni", R, r_b)
    assert np.linalg.norm(r.position_world_m - p_true, axis=1).max() < 0.5
    R_true = R @ T_body_imu[:3, :3]
    assert np.max(np.abs(r.R_world_imu - R_true)) < 1e-4


def test_noise_statistics_follow_the_gtsam_units():
    motion = random_drive_motion(2, 200.0)
    noise = ImuNoiseConfig(accel_bias_sigma_mps2=0.0, gyro_bias_sigma_radps=0.0)
    clean = simulate_imu(motion)
    sim = simulate_imu_with_bias(motion, None, noise, np.random.default_rng(4))
    dt = 0.01
    white_acc = sim.samples.accel_mps2 - clean.accel_mps2 - sim.accel_bias_mps2
    white_gyr = sim.samples.gyro_radps - clean.gyro_radps - sim.gyro_bias_radps
    assert np.std(white_acc) == pytest.approx(noise.accel_noise_density_mps2_rthz / np.sqrt(dt), rel=0.03)
    assert np.std(white_gyr) == pytest.approx(noise.gyro_noise_density_radps_rthz / np.sqrt(dt), rel=0.03)
    steps = np.diff(sim.accel_bias_mps2, axis=0)
    assert np.std(steps) == pytest.approx(noise.accel_bias_rw_mps2_rts * np.sqrt(dt), rel=0.03)
    steps = np.diff(sim.gyro_bias_radps, axis=0)
    assert np.std(steps) == pytest.approx(noise.gyro_bias_rw_radps_rts * np.sqrt(dt), rel=0.03)


def test_turn_on_bias_and_rate():
    motion = random_drive_motion(2, 20.0)
    noise = ImuNoiseConfig(accel_bias_sigma_mps2=0.05, gyro_bias_sigma_radps=1e-3)
    b0 = np.array(
        [simulate_imu_with_bias(motion, None, noise, np.random.default_rng(s)).accel_bias_mps2[0] for s in range(200)]
    )
    assert np.std(b0) == pytest.approx(0.05, rel=0.15)
    imu = simulate_imu(motion, rate_hz=50.0)
    np.testing.assert_allclose(np.diff(imu.t_s), 0.02, atol=1e-9)
    with pytest.raises(ValueError, match="rate_hz"):
        simulate_imu(motion, rate_hz=0.0)


def test_dead_reckoning_drifts_with_default_noise():
    motion = random_drive_motion(21, 300.0)
    drift = []
    for seed in range(3):
        imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(seed))
        r = integrate_imu(imu, motion.T_world_body[0], motion.velocity_world_mps[0])
        drift.append(np.linalg.norm(r.position_world_m[-1, :2] - motion.position_world_m[-1, :2]))
    # full 3-D strapdown: the attitude random walk of the gyro noise leaks gravity, hundreds of metres to km
    # (the paper's planar IMU-only filter drifts less: tests/test_ekf.py)
    assert 100.0 < np.median(drift) < 5000.0


def test_so3_exp_small_and_large_angles():
    for phi in (np.array([1e-9, 0, 0]), np.array([0.3, -0.2, 1.0])):
        R = so3_exp(phi)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R @ phi, phi, atol=1e-12)
