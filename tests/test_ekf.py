import math

import numpy as np
import pytest
from imu_drift import drift_is_consistent, drift_ratio, planar_drift_cov, scaled_noise

from geoloc.config import load_config
from geoloc.estimation.ekf import EkfConfig, EkfEstimator, ImuOnlyEkf, chi2_quantile, ctra_step
from geoloc.estimation.interface import InitialState, run_estimator
from geoloc.geometry import wrap_angle_rad
from geoloc.metrics import evaluate_trajectory
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import SpeedProfileConfig, VehicleMotion, random_drive_motion
from geoloc.types import ImuSamples, PoseMeasurement

FLAT = SpeedProfileConfig(pitch_per_accel_rad_per_mps2=0.0, roll_per_accel_rad_per_mps2=0.0)


def _initial(motion, velocity_known=True):
    T0 = motion.T_world_body[0]
    return InitialState(
        T0,
        np.diag([0.25, 0.25, math.radians(1.0) ** 2]),
        motion.velocity_world_mps[0] if velocity_known else None,
        0.1 if velocity_known else 10.0,
    )


@pytest.fixture(scope="module")
def noisy_drive():
    motion = random_drive_motion(31, 180.0)
    rng = np.random.default_rng(5)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), rng)
    return motion, imu, rng


@pytest.mark.parametrize("dt", [0.01, 0.7])
def test_ctra_jacobians_match_finite_differences(dt):
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.array([*rng.normal(0, 50, 2), rng.uniform(-3, 3), rng.uniform(0, 15), *rng.normal(0, 0.01, 2)])
        w, a = rng.normal(0, 0.4, 1), rng.normal(0, 1.5, 1)
        _, F, G = ctra_step(x, w, a, np.array([dt]))
        eps = 1e-6
        F_num = np.zeros((6, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = eps
            F_num[:, j] = (ctra_step(x + d, w, a, [dt])[0][0] - ctra_step(x - d, w, a, [dt])[0][0]) / (2 * eps)
        np.testing.assert_allclose(F[0], F_num, atol=1e-6)
        G_num = np.zeros((6, 2))
        G_num[:, 0] = (ctra_step(x, w + eps, a, [dt])[0][0] - ctra_step(x, w - eps, a, [dt])[0][0]) / (2 * eps)
        G_num[:, 1] = (ctra_step(x, w, a + eps, [dt])[0][0] - ctra_step(x, w, a - eps, [dt])[0][0]) / (2 * eps)
        np.testing.assert_allclose(G[0], G_num, atol=1e-6)


def test_ctra_is_exact_for_constant_inputs():
    x0 = np.array([1.0, 2.0, 0.3, 5.0, 0.0, 0.0])
    w, a, T = 0.4, 0.8, 3.0
    one = ctra_step(x0, [w], [a], [T])[0][0]
    many = ctra_step(x0, np.full(3000, w), np.full(3000, a), np.full(3000, T / 3000))[0][-1]
    np.testing.assert_allclose(one, many, atol=1e-9)
    # fine Euler integration of the same ODE
    n = 200000
    s = np.linspace(0, T, n + 1)[:-1] + T / n / 2
    th, v = 0.3 + w * s, 5.0 + a * s
    xy = x0[:2] + np.array([np.sum(v * np.cos(th)), np.sum(v * np.sin(th))]) * T / n
    np.testing.assert_allclose(one[:2], xy, atol=1e-6)
    # straight line (w = 0 exactly: the series branch)
    st = ctra_step(np.array([0, 0, 0.0, 2.0, 0, 0]), [0.0], [1.0], [2.0])[0][0]
    np.testing.assert_allclose(st[:4], [2 * 2 + 0.5 * 4, 0, 0, 4.0], atol=1e-12)


def test_chi2_quantile_known_values():
    assert chi2_quantile(0.95, 1) == pytest.approx(3.841459, rel=1e-6)
    assert chi2_quantile(0.99, 2) == pytest.approx(-2 * math.log(0.01), rel=1e-6)
    assert chi2_quantile(0.95, 3) == pytest.approx(7.814728, rel=1e-6)
    assert chi2_quantile(0.9999, 3) == pytest.approx(21.10751, rel=1e-5)


def test_noise_free_dead_reckoning_on_flat_drive_is_exact():
    motion = random_drive_motion(8, 60.0, FLAT)
    gt = motion.poses()
    imu = simulate_imu(motion)
    causal, _ = run_estimator(ImuOnlyEkf(), imu, [], _initial(motion), 0.0, extra_epochs_t_s=gt.t_s[::10])
    assert evaluate_trajectory(causal, gt).ape_max_m < 0.5


def test_tracks_with_noisy_imu_and_measurements_consistently(noisy_drive):
    motion, imu, rng = noisy_drive
    meas = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(1))
    ekf = EkfEstimator()
    causal, final = run_estimator(ekf, imu, meas, _initial(motion), 0.0)
    r = evaluate_trajectory(causal, motion.poses())
    assert final is not None and len(causal) == len(meas)
    assert r.tracked and r.ape_mean_m < 0.4 and r.yaw_mean_deg < 0.3
    assert 2.0 < np.mean(ekf.nis) < 4.5  # normalised innovations: consistent (3 dof)
    assert ekf.stats["updates"] > 0.99 * len(meas)
    # the measurements alone are worse: the filter fuses
    z_err = [np.linalg.norm(m.xy_m - motion.at([m.t_s]).position_world_m[0, :2]) for m in meas]
    assert r.ape_mean_m < 0.8 * np.mean(z_err)


def test_gate_rejects_outliers(noisy_drive):
    motion, imu, _ = noisy_drive
    meas = simulate_pose_measurements(
        motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(2), outlier_fraction=0.2
    )
    n_out = sum(m.source == "sim_outlier" for m in meas)
    gated = EkfEstimator()
    causal, _ = run_estimator(gated, imu, meas, _initial(motion), 0.0)
    r_gated = evaluate_trajectory(causal, motion.poses())
    ungated = EkfEstimator(EkfConfig(gate=False))
    causal, _ = run_estimator(ungated, imu, meas, _initial(motion), 0.0)
    r_ungated = evaluate_trajectory(causal, motion.poses())
    assert abs(gated.stats["rejected"] - n_out) < 0.05 * n_out
    assert r_gated.ape_mean_m < 0.4
    assert r_ungated.ape_mean_m > 3 * r_gated.ape_mean_m


def test_position_only_and_unknown_initial_velocity(noisy_drive):
    motion, imu, _ = noisy_drive
    meas = simulate_pose_measurements(motion, 5.0, 0.5, 0.0, np.random.default_rng(3), position_only=True)
    init = _initial(motion, velocity_known=False)
    init = InitialState(init.T_world_body, np.diag([1.0, 1.0, 0.3**2]), None, 10.0)
    causal, _ = run_estimator(EkfEstimator(), imu, meas, init, 0.0)
    r = evaluate_trajectory(causal, motion.poses())
    late = r.t_s > 30.0
    assert np.mean(r.ape_m[late]) < 0.6
    assert np.mean(np.abs(r.yaw_error_deg[late])) < 1.0


def test_imu_gap_is_bridged(noisy_drive):
    motion, imu, _ = noisy_drive
    keep = (imu.t_s < 60.0) | (imu.t_s > 62.0)
    gappy = ImuSamples(imu.t_s[keep], imu.accel_mps2[keep], imu.gyro_radps[keep])
    meas = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(4))
    ekf = EkfEstimator()
    causal, _ = run_estimator(ekf, gappy, meas, _initial(motion), 0.0)
    assert ekf.stats["gaps"] == 1
    r = evaluate_trajectory(causal, motion.poses())
    assert r.tracked and r.ape_max_m < 3.0
    # without measurements, bridging the gap costs uncertainty (heading and speed unknown for 2 s)
    sig = []
    for samples in (imu, gappy):
        dr = ImuOnlyEkf()
        causal, _ = run_estimator(dr, samples, [], _initial(motion), 0.0, extra_epochs_t_s=[59.0, 63.0])
        sig.append(np.sqrt(causal.cov_xy_yaw[:, 2, 2]))
    assert sig[1][1] > 2 * sig[0][1] and sig[1][0] == pytest.approx(sig[0][0])


PAPER = EkfConfig(tilt_from_gyro=False)  # the paper's planar inputs: gravity's leak left in the forward acceleration


@pytest.fixture(scope="module")
def five_minutes():
    """A 5-minute drive, its noise-free IMU and the error of its IMU-only dead reckoning by the paper's inputs (the
    model's own, deterministic)."""
    motion = random_drive_motion(12, 300.0)
    imu = simulate_imu(motion)
    return motion, imu, _dead_reckoning_error(motion, imu)


def _dead_reckoning_error(motion, imu, cfg: EkfConfig = PAPER) -> np.ndarray:
    causal, _ = run_estimator(ImuOnlyEkf(cfg), imu, [], _initial(motion), 0.0, extra_epochs_t_s=[300.0])
    assert causal.t_s[-1] == motion.t_s[-1] == 300.0
    return causal.xy_yaw[-1, :2] - motion.position_world_m[-1, :2]


def test_tilt_from_gyro_removes_gravitys_leak(five_minutes):
    """Noise-free, the gyro-carried tilt leaves the planar model's 5-minute dead reckoning within metres (measured
    0.46 m without the decay to the level, against 69.5 m with the leak left in the forward acceleration)."""
    motion, imu, leaky = five_minutes
    carried = EkfConfig(tilt_from_gyro=True, tilt_level_time_s=None)
    exact = np.linalg.norm(_dead_reckoning_error(motion, imu, carried))
    assert np.linalg.norm(leaky) > 30.0
    assert exact < 3.0


def test_track_up_is_the_integrated_rotation():
    """ctra_kernel.track_up carries R^T e_z as R_{k+1} = R_k Exp(omega dt) does (gtsam's Rot3.Expmap), and its decay
    to the level takes a held tilt down by exp(-t / tau)."""
    import gtsam

    from geoloc.estimation import ctra_kernel
    from geoloc.geometry import rpy_to_R

    rng = np.random.default_rng(0)
    w, dt = rng.normal(0.0, 0.3, (500, 3)), np.full(500, 0.01)
    R = rpy_to_R(0.02, -0.03, 1.0)
    expected = [R.T @ [0.0, 0.0, 1.0]]
    for k in range(500):
        R = R @ gtsam.Rot3.Expmap(w[k] * dt[k]).matrix()
        expected.append(R.T @ [0.0, 0.0, 1.0])
    up = ctra_kernel.track_up(expected[0], w, dt, 0.0)
    np.testing.assert_allclose(up, np.array(expected), atol=1e-12)
    tilt0_rad, level_rate_hz = 0.01, 0.1
    held = ctra_kernel.track_up(
        np.array([math.sin(tilt0_rad), 0.0, math.cos(tilt0_rad)]),
        np.zeros((1000, 3)),
        np.full(1000, 0.01),
        level_rate_hz,
    )
    assert math.asin(held[-1, 0]) == pytest.approx(tilt0_rad * math.exp(-10.0 * level_rate_hz), rel=1e-2)


@pytest.mark.parametrize("scale", [1.0, 10.0])  # 0.1x (ratio 0.10) is caught too; left out for time
def test_dead_reckoning_drift_in_five_minutes(five_minutes, scale):
    """The paper's planar IMU-only EKF for 5 min: tens to hundreds of metres, the noise's share as its figures
    predict (10x is caught).

    The planar model's own error (gravity leaking through the suspension pitch into the forward acceleration,
    ~70 m here) is that of the noise-free run; the rest is linear in the noise, with the covariance that
    tests/imu_drift.py propagates from the configured yaw-rate and forward-acceleration noise along the drive
    (sigma ~115 m east, ~40 m north). Measured ratio 1.02 at the configured noise, 11.3 at 10x, 0.10 at 0.1x;
    the old window (median 10 to 1000 m) let both slips through (raw medians 316 m and 72 m).
    """
    motion, _, model_error = five_minutes
    noise = ImuNoiseConfig()
    cov = planar_drift_cov(motion, noise)
    imus = [simulate_imu(motion, None, scaled_noise(noise, scale), np.random.default_rng(s)) for s in range(3)]
    drift = np.array([_dead_reckoning_error(motion, imu) for imu in imus])
    if scale == 1.0:
        assert 10.0 < np.median(np.linalg.norm(drift, axis=1)) < 1000.0  # "tens to hundreds of metres" (issue 4)
    noise_share = drift - model_error
    assert drift_is_consistent(noise_share, cov) == (scale == 1.0), (scale, drift_ratio(noise_share, cov))


def test_planar_drift_model_matches_the_closed_form_on_a_straight_road():
    """The planar drift covariance of tests/imu_drift.py on a straight road is the textbook integrated-noise sum."""
    T, v = 200.0, 10.0
    t = np.linspace(0.0, T, 2001)
    z = np.zeros((len(t), 3))
    pos = np.column_stack([v * t, z[:, :2]])
    straight = VehicleMotion(t, pos, np.tile([v, 0.0, 0.0], (len(t), 1)), z, z, z)
    n = ImuNoiseConfig()

    def integrated(white, turn_on, rw):  # twice-integrated white noise, turn-on bias and bias random walk
        return white**2 * T**3 / 3 + (turn_on * T**2 / 2) ** 2 + rw**2 * T**5 / 20

    along = integrated(n.accel_noise_density_mps2_rthz, n.accel_bias_sigma_mps2, n.accel_bias_rw_mps2_rts)
    across = v**2 * integrated(n.gyro_noise_density_radps_rthz, n.gyro_bias_sigma_radps, n.gyro_bias_rw_radps_rts)
    np.testing.assert_allclose(planar_drift_cov(straight, n), np.diag([along, across]), rtol=0.01)


def test_predict_changes_nothing_and_order_is_enforced(noisy_drive):
    motion, imu, _ = noisy_drive
    ekf = EkfEstimator()
    with pytest.raises(RuntimeError, match="initialize"):
        ekf.predict(1.0)
    ekf.initialize(0.0, _initial(motion))
    ekf.add_imu(imu.slice_time(0.0, 20.0))
    p1 = ekf.predict(15.0)
    p2 = ekf.predict(15.0)
    np.testing.assert_array_equal(p1.T_world_body, p2.T_world_body)
    s = ekf.step(15.0)
    np.testing.assert_allclose(s.T_world_body, p1.T_world_body, atol=1e-12)
    np.testing.assert_allclose(s.cov_xy_yaw, p1.cov_xy_yaw, atol=1e-12)
    with pytest.raises(ValueError, match="before"):
        ekf.step(10.0)
    z = ekf.predict(16.0)
    m = PoseMeasurement(16.0, z.xy_yaw[:2], float(z.xy_yaw[2]) + 2 * math.pi, np.eye(3) * 0.01)
    after = ekf.step(16.0, m)
    np.testing.assert_allclose(after.xy_yaw, z.xy_yaw, atol=1e-9)  # the yaw innovation is wrapped


def test_config_file_loads():
    cfg = load_config(EkfConfig, "estimators/ekf.yaml", ["gate_probability=0.999"])
    assert cfg.gate_probability == 0.999 and cfg.max_gap_s == EkfConfig().max_gap_s


def test_lost_filter_recovers_by_reset(noisy_drive):
    motion, imu, _ = noisy_drive
    meas = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(6))
    T0 = motion.T_world_body[0].copy()
    T0[0, 3] += 40.0  # 40 m off, yet claiming 0.5 m
    init = InitialState(T0, np.diag([0.25, 0.25, 1e-4]), motion.velocity_world_mps[0], 0.1)
    ekf = EkfEstimator(EkfConfig(reset_after_s=3.0))
    causal, _ = run_estimator(ekf, imu, meas, init, 0.0)
    r = evaluate_trajectory(causal, motion.poses())
    # rejected from 0.1 s to 3.1 s; the one at 3.1 s (over 3 s since the start) also resets the filter
    assert ekf.stats["resets"] == 1 and ekf.stats["rejected"] == 31
    assert np.all(r.ape_m[r.t_s > 4.0] < 2.0)
    never = EkfEstimator(EkfConfig(reset_after_s=0.0))
    causal, _ = run_estimator(never, imu, meas, init, 0.0)
    assert never.stats["rejected"] > 100  # without the reset it stays lost until its covariance has grown


def test_real_kitti_logs_with_sparse_gps():
    from geoloc.estimation.validate import validate_inputs
    from geoloc.io.gtsam_kitti import gtsam_kitti_drive

    drive = gtsam_kitti_drive(every_n=10)
    v = validate_inputs(drive.imu, drive.measurements)
    gt = drive.ground_truth
    t0 = v.measurements[0].t_s
    init = InitialState(gt.T_world_body[np.searchsorted(gt.t_s, t0)], np.diag([0.07, 0.07, 0.01]), None, 10.0)
    held_out = np.setdiff1d(gt.t_s, [m.t_s for m in drive.measurements])
    results = {}
    for est in (EkfEstimator(), ImuOnlyEkf()):
        causal, _ = run_estimator(est, v.imu, v.measurements, init, t0, extra_epochs_t_s=gt.t_s)
        results[est.name] = evaluate_trajectory(causal, gt, t_eval_s=held_out[held_out > t0])
    # GPS every 10 s: the planar model drifts metres between fixes, but stays with the road; IMU only drifts far
    assert results["ekf"].ape_rmse_m < 8.0
    assert results["imu_only"].ape_rmse_m > 20 * results["ekf"].ape_rmse_m


def test_start_between_imu_samples_uses_the_next_sample():
    motion = random_drive_motion(8, 20.0, FLAT)
    imu = simulate_imu(motion)
    t0 = 5.004  # between two 100 Hz samples, while driving
    i0 = int(np.searchsorted(motion.t_s, t0))
    start = motion.at([t0])
    init = InitialState(start.T_world_body[0], np.eye(3) * 1e-6, start.velocity_world_mps[0], 1e-3)
    ekf = ImuOnlyEkf()
    ekf.initialize(t0, init)
    ekf.add_imu(ImuSamples(imu.t_s[i0:], imu.accel_mps2[i0:], imu.gyro_radps[i0:]))
    s = ekf.step(6.0)
    assert ekf.stats["gaps"] == 0
    # no bridging noise at the start: the yaw sigma is that of a start on the sample itself
    ref = ImuOnlyEkf()
    ref.initialize(motion.t_s[i0], init)
    ref.add_imu(ImuSamples(imu.t_s[i0:], imu.accel_mps2[i0:], imu.gyro_radps[i0:]))
    assert s.cov_xy_yaw[2, 2] == pytest.approx(ref.step(6.0).cov_xy_yaw[2, 2], rel=0.01)
    np.testing.assert_allclose(s.xy_yaw[:2], motion.at([6.0]).position_world_m[0, :2], atol=0.01)


def test_the_compiled_propagation_equals_ctra_step_and_the_covariance_products():
    """geoloc/estimation/ctra_kernel.py against the numpy form it replaced: ctra_step's states and Jacobians,
    P <- F P F^T + G diag(q / dt) G^T + diag(q_diag) dt per piece, the transition; held pieces and a bridged gap."""
    from geoloc.estimation import ctra_kernel

    rng = np.random.default_rng(3)
    for transition in (False, True):
        x0 = np.array([3.0, -2.0, 0.7, 8.0, 0.01, -0.05])
        A = rng.normal(size=(6, 6))
        P0 = A @ A.T * 0.01
        t_samples = np.cumsum(rng.uniform(0.005, 0.02, 12)) + 0.01
        t_samples[7:] += 0.8  # a gap after the 7th sample: bridged beyond max_gap_s
        u = rng.normal(size=(12, 2)) * [0.3, 1.0]
        u0, t_u0, max_gap = np.array([0.1, 0.4]), 0.0, 0.5
        q_input, q_gap, q_diag = (
            np.array([1e-4, 1e-2]),
            np.array([0.04, 1.0]),
            np.array([1e-4, 1e-4, 1e-8, 1e-2, 1e-10, 1e-6]),
        )
        t_end = t_samples[-1] + 0.013
        x, P, Phi, pieces, gaps = ctra_kernel.propagate(x0, P0, 0.0, t_end, t_samples, u, u0, t_u0, max_gap,
                                                         q_input, q_gap, q_diag, transition)  # fmt: skip
        # the numpy form: the intervals' held and bridged pieces, ctra_step, the products
        a = np.concatenate([[0.0], t_samples])
        b = np.concatenate([t_samples, [t_end]])
        uu = np.vstack([u0, u])
        cut = np.concatenate([[t_u0], t_samples]) + max_gap
        hold, gap = np.clip(np.minimum(b, cut) - a, 0, None), np.clip(b - np.maximum(a, cut), 0, None)
        dt = np.stack([hold, gap], 1).reshape(-1)
        inputs = np.stack([uu, np.broadcast_to(x0[4:6], uu.shape)], 1).reshape(-1, 2)
        is_gap = np.tile([False, True], len(a))
        keep = dt > 0
        dt, inputs, is_gap = dt[keep], inputs[keep], is_gap[keep]
        states, F, G = ctra_step(x0, inputs[:, 0], inputs[:, 1], dt)
        q = np.where(is_gap[:, None], q_gap, q_input) / dt[:, None]
        P_ref, Phi_ref = P0.copy(), np.eye(6)
        for k in range(len(dt)):
            P_ref = F[k] @ P_ref @ F[k].T + G[k] @ np.diag(q[k]) @ G[k].T + np.diag(q_diag * dt[k])
            Phi_ref = F[k] @ Phi_ref
        assert pieces == len(dt) == 14 and gaps == 1
        np.testing.assert_allclose(x, states[-1], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(P, P_ref, rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(Phi, Phi_ref if transition else np.eye(6), rtol=1e-12, atol=1e-14)


def test_the_compiled_update_equals_the_joseph_form_and_gates():
    """ctra_kernel.measurement_update against numpy: innovation (yaw wrapped), S = P[:d, :d] + R, the squared
    Mahalanobis distance, K = P H^T S^-1, x + K y (yaw wrapped), (I - K H) P (I - K H)^T + K R K^T; a pose and a
    position; over the gate nothing changes."""
    from geoloc.estimation import ctra_kernel

    rng = np.random.default_rng(5)
    for d in (3, 2):
        for _ in range(20):
            x = np.array([*rng.normal(size=2) * 5, rng.uniform(-np.pi, np.pi), 8.0, 0.01, -0.05])
            A = rng.normal(size=(6, 6))
            P = A @ A.T * rng.uniform(0.01, 1.0)
            B = rng.normal(size=(d, d))
            R = B @ B.T * 0.1 + np.eye(d) * 0.01
            z = x[:d] + rng.normal(size=d)
            if d == 3:
                z[2] = wrap_angle_rad(z[2] + 6.0)  # across the +-pi seam
            y = z - x[:d]
            if d == 3:
                y[2] = wrap_angle_rad(y[2])
            S_inv = np.linalg.inv(P[:d, :d] + R)
            K = P[:, :d] @ S_inv
            IKH = np.eye(6)
            IKH[:, :d] -= K
            x_ref = x + K @ y
            x_ref[2] = wrap_angle_rad(x_ref[2])
            P_ref = IKH @ P @ IKH.T + K @ R @ K.T
            d2, ok, x1, P1 = ctra_kernel.measurement_update(x, P, z, R, np.inf)
            assert ok and d2 == pytest.approx(float(y @ S_inv @ y), rel=1e-10)
            np.testing.assert_allclose(x1, x_ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(P1, P_ref, rtol=1e-9, atol=1e-12 * np.abs(P).max())
            d2, ok, x2, P2 = ctra_kernel.measurement_update(x, P, z, R, 0.5 * d2)
            assert not ok and x2 is x and P2 is P


def test_ekf_gravity_is_the_graphs():
    """The EKF's gravity (its tilt compensation) and the factor graph's IMU preintegration take the same figure."""
    from factors.config import GraphConfig

    graph = load_config(GraphConfig, "estimators/graph.yaml")
    assert load_config(EkfConfig, "estimators/ekf.yaml").gravity_mps2 == graph.imu.gravity_mps2


def test_tilt_from_gyro_in_the_filter_follows_a_pitched_body():
    """The tilt is carried across add_imu calls (each sample's from the one before): on a drive whose body pitches
    with its accelerations, noise-free, IMU-only over 60 s given in half-second pieces, the carried tilt ends within
    centimetres (measured 0.03-0.08 m on three drives) where the paper's inputs end 16-24 m off."""
    motion = random_drive_motion(5, 60.0)
    imu = simulate_imu(motion)
    errs = {}
    for tilt in (False, True):
        ekf = ImuOnlyEkf(EkfConfig(tilt_from_gyro=tilt, tilt_level_time_s=None))
        ekf.initialize(0.0, _initial(motion))
        for t0 in np.arange(0.0, 60.0, 0.5):  # the IMU given in half-second pieces, as a loop gives it
            keep = (imu.t_s >= t0) & (imu.t_s < t0 + 0.5)
            ekf.add_imu(ImuSamples(imu.t_s[keep], imu.accel_mps2[keep], imu.gyro_radps[keep]))
        est = ekf.step(60.0)
        errs[tilt] = float(np.linalg.norm(est.T_world_body[:2, 3] - motion.position_world_m[-1, :2]))
    assert errs[True] < 0.5 < errs[False], errs


def test_relocalize_widens_the_gate_for_one_measurement(noisy_drive):
    """A filter 15 m off that claims 0.5 m gates out the measurement at the truth; told to relocalize with the
    wide search's prior (sigma 8 m), it takes it, and only that one: the next far measurement is gated again."""
    motion, imu, _ = noisy_drive
    T0 = motion.T_world_body[0].copy()
    T0[0, 3] += 15.0
    init = InitialState(T0, np.diag([0.25, 0.25, 1e-4]), motion.velocity_world_mps[0], 0.1)
    R = np.diag([0.3**2, 0.3**2, math.radians(0.5) ** 2])

    def at(t_s, dx_m=0.0):
        i = int(np.argmin(np.abs(motion.t_s - t_s)))
        x, y, yaw = motion.poses().xy_yaw[i]
        return PoseMeasurement(t_s, np.array([x + dx_m, y]), float(yaw), R), np.array([x, y])

    errors = {}
    for relocalize in (False, True):
        ekf = EkfEstimator(EkfConfig(reset_after_s=0.0))
        ekf.initialize(0.0, init)
        ekf.add_imu(imu)
        m, xy = at(1.0)
        if relocalize:
            ekf.relocalize(np.diag([8.0**2, 8.0**2, math.radians(6.7) ** 2]))
        errors[relocalize] = float(np.linalg.norm(ekf.step(1.0, m).xy_yaw[:2] - xy))
        far, _ = at(1.1, -15.0)
        ekf.step(1.1, far)
        assert ekf.stats["relocalized"] == int(relocalize)
        assert ekf.stats["rejected"] == (1 if relocalize else 2)  # the far one always, the true one unless told
    assert errors[False] > 14.0 and errors[True] < 0.5, errors


def test_registrations_across_the_road_alone_do_not_hold_off_the_reset(noisy_drive):
    """15 m off along x while claiming 0.5 m, fed registrations that measure only y (a uniform road along x)
    and accepted, then one at the truth that measures both: with reset_max_sigma_m the across-only ones do not
    restart the reset clock, and the full one re-initialises the filter; without, the filter stays 15 m off."""
    motion, imu, _ = noisy_drive
    T0 = motion.T_world_body[0].copy()
    T0[0, 3] += 15.0
    init = InitialState(T0, np.diag([0.25, 0.25, 1e-4]), motion.velocity_world_mps[0], 0.1)
    truth = motion.poses()
    errors = {}
    for s_max in (None, 10.0):
        ekf = EkfEstimator(EkfConfig(reset_after_s=3.0, reset_max_sigma_m=s_max))
        ekf.initialize(0.0, init)
        ekf.add_imu(imu)
        for k in range(1, 61):
            t = 0.1 * k
            i = int(np.argmin(np.abs(truth.t_s - t)))
            x, y, yaw = truth.xy_yaw[i]
            c, s = math.cos(yaw), math.sin(yaw)
            Rot = np.array([[c, -s], [s, c]])
            cov = np.eye(3) * math.radians(0.5) ** 2
            if k < 60:  # across the road only (the road along the body's x axis), at the filter's along-road place
                cov[:2, :2] = Rot @ np.diag([700.0**2, 0.3**2]) @ Rot.T
                xy = ekf.predict(t).xy_yaw[:2]
                along = np.array([c, s])
                z = np.array([x, y]) + along * (along @ (xy - np.array([x, y])))
            else:
                cov[:2, :2] = np.diag([0.3**2, 0.3**2])
                z = np.array([x, y])
            out = ekf.step(t, PoseMeasurement(t, z, float(yaw), cov))
        errors[s_max] = float(np.linalg.norm(out.xy_yaw[:2] - truth.xy_yaw[i, :2]))
        assert ekf.stats["resets"] == (0 if s_max is None else 1)
    assert errors[None] > 10.0 and errors[10.0] < 1.0, errors
