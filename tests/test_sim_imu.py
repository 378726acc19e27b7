import numpy as np
import pytest
from imu_drift import GRAVITY_MPS2, drift_is_consistent, drift_ratio, scaled_noise, strapdown_drift_cov

from geoloc.geometry import make_T, rpy_to_R
from geoloc.sim.imu import ImuNoiseConfig, integrate_imu, simulate_imu, simulate_imu_with_bias, so3_exp
from geoloc.sim.motion import VehicleMotion, random_drive_motion
from geoloc.types import ImuSamples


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


@pytest.fixture(scope="module")
def five_minutes():
    return random_drive_motion(21, 300.0)


def _strapdown_drifts(motion: VehicleMotion, noise: ImuNoiseConfig) -> np.ndarray:
    """Final horizontal position error of IMU-only strapdown dead reckoning, for seeds 0, 1, 2: shape (3, 2)."""
    drift = []
    for seed in range(3):
        imu = simulate_imu(motion, None, noise, np.random.default_rng(seed))
        r = integrate_imu(imu, motion.T_world_body[0], motion.velocity_world_mps[0])
        drift.append(r.position_world_m[-1, :2] - motion.position_world_m[-1, :2])
    return np.array(drift)


@pytest.mark.parametrize("scale", [1.0, 10.0, 0.1])
def test_dead_reckoning_drift_is_the_one_the_noise_figures_predict(five_minutes, scale):
    """5 min of strapdown drifts as the noise densities predict (sigma ~1 km); 10x more or less noise is caught."""
    noise = ImuNoiseConfig()
    cov = strapdown_drift_cov(five_minutes, noise)[:2, :2]
    # full 3-D strapdown: the attitude random walk and the gyro bias tilt the integrated gravity; about 1 km per
    # horizontal axis after 5 minutes (the paper's planar IMU-only filter drifts less: tests/test_ekf.py)
    assert 500.0 < np.sqrt(cov[0, 0]) < 2000.0
    drifts = _strapdown_drifts(five_minutes, scaled_noise(noise, scale))
    # the configured noise: ratio ~1.35; 10x: ~13.5; 0.1x: ~0.135 (bounds 1/3 and 3)
    assert drift_is_consistent(drifts, cov) == (scale == 1.0), (scale, drift_ratio(drifts, cov))


def test_drift_model_matches_the_closed_form_at_rest():
    """The drift covariance of tests/imu_drift.py at rest is the sum of the textbook integrated-noise terms."""
    T = 200.0
    t = np.linspace(0.0, T, 2001)
    z = np.zeros((len(t), 3))
    rest = VehicleMotion(t, z, z, z, np.tile([0.02, -0.03, 0.8], (len(t), 1)), z)
    n = ImuNoiseConfig()
    g = GRAVITY_MPS2
    # k-fold integral of white noise: variance T^(2k-1) / ((k-1)!^2 (2k-1)); tilt errors enter through g
    var = (
        n.accel_noise_density_mps2_rthz**2 * T**3 / 3
        + (n.accel_bias_sigma_mps2 * T**2 / 2) ** 2
        + n.accel_bias_rw_mps2_rts**2 * T**5 / 20
        + g**2 * n.gyro_noise_density_radps_rthz**2 * T**5 / 20
        + (g * n.gyro_bias_sigma_radps * T**3 / 6) ** 2
        + g**2 * n.gyro_bias_rw_radps_rts**2 * T**7 / 252
    )
    cov = strapdown_drift_cov(rest, n)
    np.testing.assert_allclose(np.diag(cov)[:2], var, rtol=0.005)  # 0.1 s steps: 0.08% low
    assert abs(cov[0, 1]) < 0.01 * var


def _expm_series(phi: np.ndarray) -> np.ndarray:
    """exp([phi]x) by its Taylor series (independent of Rodrigues' formula)."""
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    out, term = np.eye(3), np.eye(3)
    for k in range(1, 60):
        term = term @ K / k
        out = out + term
    return out


def test_so3_exp_is_the_matrix_exponential():
    """so3_exp is exp([phi]x) from tiny to near-pi angles, Rz(theta) about z, and batched (not the identity)."""
    for phi in ([1e-9, 0.0, 0.0], [0.3, -0.2, 1.0], [2.0, 1.0, -2.2], [0.0, 0.0, -0.7], [1e-7, -2e-7, 3e-7]):
        phi = np.array(phi)
        R = so3_exp(phi)
        np.testing.assert_allclose(R, _expm_series(phi), atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R @ phi, phi, atol=1e-12)  # the axis is fixed
    c, s = np.cos(0.7), np.sin(0.7)
    np.testing.assert_allclose(so3_exp(np.array([0.0, 0.0, 0.7])), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    phis = np.random.default_rng(0).normal(0.0, 1.0, (4, 2, 3))
    batch = so3_exp(phis)
    assert batch.shape == (4, 2, 3, 3)
    for idx in np.ndindex(4, 2):
        np.testing.assert_allclose(batch[idx], _expm_series(phis[idx]), atol=1e-12)


def test_constant_rate_integrates_to_the_exact_rotation():
    """A constant rate w for 10 s turns the IMU by exp([w]x t) at every sample: 3.3 rad in all, about a tilted axis."""
    w = np.array([0.05, -0.1, 0.3])
    t = np.arange(1001) * 0.01
    imu = ImuSamples(t, np.tile([0.0, 0.0, 9.81], (len(t), 1)), np.tile(w, (len(t), 1)))
    R0 = rpy_to_R(0.1, -0.2, 0.5)
    r = integrate_imu(imu, make_T(R0, np.zeros(3)), np.zeros(3))
    for k in (1, 250, 1000):
        np.testing.assert_allclose(r.R_world_imu[k], R0 @ _expm_series(w * t[k]), atol=1e-9)
    assert np.linalg.norm(r.R_world_imu[-1] - R0) > 1.0  # far from where it started
