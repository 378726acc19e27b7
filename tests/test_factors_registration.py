"""The registration factor against the exact planar Mahalanobis error, and the noise-model mappings."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.config import MeasurementFactorConfig

# the Gaussian factor itself (the shipped default wraps it in a Cauchy kernel: tested below and in test_robustness.py)
from factors.noise import pose_information_xy_yaw, robustify, xy_yaw_cov_of_pose_cov
from factors.registration import pose_measurement_factor
from geoloc.geometry import make_T, rpy_to_R, wrap_angle_rad, xy_yaw_of_T
from geoloc.types import PoseMeasurement

KEY = gtsam.symbol("x", 0)


def random_cov(rng: np.random.Generator, sigma_xy_m: float = 0.5, sigma_yaw_rad: float = np.deg2rad(0.5)):
    """A random full (x, y, yaw) covariance with correlations."""
    s = np.array([sigma_xy_m * rng.uniform(0.5, 2), sigma_xy_m * rng.uniform(0.5, 2), sigma_yaw_rad])
    C = rng.uniform(-0.7, 0.7, (3, 3))
    corr = np.eye(3) + 0.5 * (C + C.T) * (1 - np.eye(3))
    corr = corr @ corr.T
    d = np.sqrt(np.diag(corr))
    corr = corr / np.outer(d, d)
    return corr * np.outer(s, s)


def exact_mahalanobis_sq(T_world_body: np.ndarray, m: PoseMeasurement) -> float:
    x, y, yaw = xy_yaw_of_T(T_world_body)
    e = np.array([x - m.xy_m[0], y - m.xy_m[1]])
    if m.has_yaw:
        e = np.append(e, wrap_angle_rad(yaw - m.yaw_rad))
    return float(e @ np.linalg.solve(m.cov, e))


def custom_reference_factor(m: PoseMeasurement) -> gtsam.CustomFactor:
    """Slow reference: the exact 3-DoF error as a Python CustomFactor (tests only)."""
    model = gtsam.noiseModel.Gaussian.Covariance(np.asarray(m.cov))

    def error(this, values, jacobians):
        x, y, yaw = xy_yaw_of_T(values.atPose3(this.keys()[0]).matrix())
        return np.array([x - m.xy_m[0], y - m.xy_m[1], float(wrap_angle_rad(yaw - m.yaw_rad))])

    return gtsam.CustomFactor(model, [KEY], error)


def pose_near(rng, m: PoseMeasurement, n_sigma: float, tilt_rad: float, dyaw_rad: float | None = None):
    dxy = rng.uniform(-1, 1, 2) * n_sigma * np.sqrt(np.diag(m.cov)[:2])
    dyaw = rng.uniform(-1, 1) * n_sigma * np.sqrt(m.cov[2, 2]) if dyaw_rad is None else dyaw_rad
    roll, pitch = rng.uniform(-tilt_rad, tilt_rad, 2)
    R = rpy_to_R(roll, pitch, m.yaw_rad + dyaw)
    return make_T(R, [m.xy_m[0] + dxy[0], m.xy_m[1] + dxy[1], rng.uniform(-3, 3)])


def chi2_of(factor, T: np.ndarray) -> float:
    values = gtsam.Values()
    values.insert(KEY, gtsam.Pose3(T))
    return 2.0 * factor.error(values)


@pytest.mark.parametrize("seed", range(5))
def test_factor_equals_exact_error_when_yaw_matches(seed):
    # with the yaw on the measurement and no tilt the Pose3 log has no rotation-translation coupling: exact
    rng = np.random.default_rng(seed)
    cfg = MeasurementFactorConfig(robust="none")
    for _ in range(20):
        m = PoseMeasurement(0.0, rng.uniform(-500, 500, 2), rng.uniform(-np.pi, np.pi), random_cov(rng))
        T = pose_near(rng, m, 3.0, 0.0, dyaw_rad=0.0)
        f = pose_measurement_factor(KEY, m, z_ref_m=float(T[2, 3]), cfg=cfg)
        assert chi2_of(f, T) == pytest.approx(exact_mahalanobis_sq(T, m), rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_factor_matches_custom_reference_near_measurement(seed):
    rng = np.random.default_rng(100 + seed)
    cfg = MeasurementFactorConfig(robust="none")
    for _ in range(20):
        m = PoseMeasurement(0.0, rng.uniform(-500, 500, 2), rng.uniform(-np.pi, np.pi), random_cov(rng))
        T = pose_near(rng, m, 3.0, np.deg2rad(1.0))
        # the factor is anchored at the predicted height; z moves a little after that
        f = pose_measurement_factor(KEY, m, z_ref_m=float(T[2, 3]) + rng.uniform(-0.5, 0.5), cfg=cfg)
        ref = custom_reference_factor(m)
        exact = exact_mahalanobis_sq(T, m)
        assert chi2_of(ref, T) == pytest.approx(exact, rel=1e-9)
        # equal to first order; second order: the Pose3 log rotates the translation error by half the yaw error
        # (at 3 sigma of 0.5 deg: 0.013 rad, a few % of the whitened norm when x, y and yaw are strongly
        # correlated), and a 1 deg tilt adds about roll * pitch / 2 to the yaw
        assert np.sqrt(chi2_of(f, T)) == pytest.approx(np.sqrt(exact), rel=5e-2, abs=2e-2)


def test_factor_handles_yaw_wrap():
    m = PoseMeasurement(0.0, [1.0, 2.0], np.pi - 0.005, np.diag([0.25, 0.25, np.deg2rad(1.0) ** 2]))
    T = make_T(rpy_to_R(0.0, 0.0, -np.pi + 0.005), [1.0, 2.0, 0.0])
    f = pose_measurement_factor(KEY, m, 0.0, MeasurementFactorConfig(robust="none"))
    assert chi2_of(f, T) == pytest.approx(exact_mahalanobis_sq(T, m), rel=1e-4)
    assert exact_mahalanobis_sq(T, m) == pytest.approx(0.01**2 / np.deg2rad(1.0) ** 2, rel=1e-9)


def test_factor_gradient_matches_exact_at_measurement():
    # Gauss-Newton information of the factor, mapped to world (x, y, yaw) perturbations, is the inverse covariance
    rng = np.random.default_rng(7)
    m = PoseMeasurement(0.0, [10.0, -4.0], 2.0, random_cov(rng))
    T = make_T(rpy_to_R(0.0, 0.0, 2.0), [10.0, -4.0, 0.0])
    f = pose_measurement_factor(KEY, m, 0.0, MeasurementFactorConfig(robust="none"))
    values = gtsam.Values()
    values.insert(KEY, gtsam.Pose3(T))
    A = f.linearize(values).jacobian()[0]  # whitened, w.r.t. the body tangent [omega, v]
    R = T[:3, :3]
    # body tangent of world perturbations (dx, dy, dyaw): v = R^T (dx, dy, 0), omega = R^T (0, 0, dyaw)
    J = np.zeros((6, 3))
    J[3:, :2] = R.T[:, :2]
    J[:3, 2] = R.T[:, 2]
    H = (A @ J).T @ (A @ J)
    np.testing.assert_allclose(H, np.linalg.inv(m.cov), rtol=1e-6)


def test_position_only_factor_is_exact():
    rng = np.random.default_rng(3)
    cfg = MeasurementFactorConfig(robust="none")
    for _ in range(20):
        cov = random_cov(rng)[:2, :2]
        m = PoseMeasurement(0.0, rng.uniform(-100, 100, 2), None, cov)
        T = make_T(
            rpy_to_R(*rng.uniform(-0.3, 0.3, 2), rng.uniform(-np.pi, np.pi)), [*(m.xy_m + rng.normal(0, 2, 2)), 0.5]
        )
        f = pose_measurement_factor(KEY, m, z_ref_m=0.5, cfg=cfg)
        assert isinstance(f, gtsam.GPSFactor)
        assert chi2_of(f, T) == pytest.approx(exact_mahalanobis_sq(T, m), rel=1e-9)


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_robust_kernels_downweight_outliers(kernel):
    m = PoseMeasurement(0.0, [0.0, 0.0], 0.0, np.diag([0.25, 0.25, np.deg2rad(0.5) ** 2]))
    plain = pose_measurement_factor(KEY, m, 0.0, MeasurementFactorConfig(robust="none"))
    robust = pose_measurement_factor(KEY, m, 0.0, MeasurementFactorConfig(robust=kernel, robust_k=1.345))
    near = make_T(np.eye(3), [0.1, 0.0, 0.0])
    far = make_T(np.eye(3), [30.0, 0.0, 0.0])
    # well inside the kernel both are (nearly) Gaussian; Huber exactly
    assert chi2_of(robust, near) == pytest.approx(chi2_of(plain, near), rel=1e-6 if kernel == "huber" else 2e-2)
    assert chi2_of(robust, far) < 0.2 * chi2_of(plain, far)


def test_unknown_kernel_is_an_error():
    with pytest.raises(ValueError, match="measurement.robust"):
        robustify(gtsam.noiseModel.Unit.Create(3), "tukeyy", 1.0)


def test_covariance_round_trip_through_tangent_space():
    rng = np.random.default_rng(11)
    for _ in range(10):
        cov = random_cov(rng)
        R = rpy_to_R(0.0, 0.0, rng.uniform(-np.pi, np.pi))
        info = pose_information_xy_yaw(cov, R, roll_pitch_sigma_rad=0.1, z_sigma_m=2.0)
        np.testing.assert_allclose(xy_yaw_cov_of_pose_cov(np.linalg.inv(info), R), cov, rtol=1e-9, atol=1e-15)
