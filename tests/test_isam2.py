"""Online fixed-lag iSAM2 on simulated drives and the real KITTI logs: accuracy, bounded window, fallback, predict."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pytest

from factors.config import GraphConfig, ImuPreintegrationConfig, Isam2Config, Isam2EstimatorConfig
from factors.isam2 import Isam2Estimator
from geoloc.estimation.interface import InitialState, run_estimator
from geoloc.metrics import evaluate_trajectory
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import ImuSamples, PoseMeasurement, PoseSeries


@dataclass(frozen=True, eq=False)
class SimCase:
    imu: ImuSamples
    measurements: tuple[PoseMeasurement, ...]
    ground_truth: PoseSeries
    velocity0_world_mps: np.ndarray
    noise: ImuNoiseConfig


@lru_cache(maxsize=4)
def sim_case(duration_s: float = 30.0, outlier_fraction: float = 0.0, seed: int = 1) -> SimCase:
    """A random drive, its noisy IMU and 10 Hz (x, y, yaw) measurements (sigma 0.5 m, 0.5 deg)."""
    motion = random_drive_motion(seed=seed, duration_s=duration_s)
    noise = ImuNoiseConfig()
    imu = simulate_imu(motion, None, noise, np.random.default_rng(seed + 1))
    meas = simulate_pose_measurements(
        motion, 10.0, 0.5, np.deg2rad(0.5), np.random.default_rng(seed + 2), outlier_fraction=outlier_fraction
    )
    return SimCase(imu, meas, motion.poses(), motion.velocity_world_mps[0].copy(), noise)


def graph_config_for(noise: ImuNoiseConfig, **constraints) -> GraphConfig:
    """The graph config whose IMU noise is the simulator's."""
    cfg = GraphConfig(
        imu=ImuPreintegrationConfig(
            accel_noise_density_mps2_rthz=noise.accel_noise_density_mps2_rthz,
            gyro_noise_density_radps_rthz=noise.gyro_noise_density_radps_rthz,
            accel_bias_rw_mps2_rts=noise.accel_bias_rw_mps2_rts,
            gyro_bias_rw_radps_rts=noise.gyro_bias_rw_radps_rts,
        )
    )
    for k, v in constraints.items():
        setattr(cfg.constraints, k, v)
    return cfg


def initial_from_truth(case: SimCase, velocity_known: bool = True) -> InitialState:
    return InitialState(
        case.ground_truth.T_world_body[0],
        np.diag([0.25, 0.25, np.deg2rad(0.5) ** 2]),
        case.velocity0_world_mps if velocity_known else None,
        0.1 if velocity_known else 10.0,
    )


def run_isam2(case: SimCase, cfg: Isam2EstimatorConfig, initial: InitialState | None = None):
    est = Isam2Estimator(cfg)
    causal, final = run_estimator(
        est, case.imu, case.measurements, initial or initial_from_truth(case), float(case.ground_truth.t_s[0])
    )
    return est, causal, final


def test_isam2_tracks_a_simulated_drive_and_smoothing_helps():
    case = sim_case()
    cfg = Isam2EstimatorConfig(graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=3.0))
    est, causal, final = run_isam2(case, cfg)
    assert len(causal) == len(final) == len(case.measurements) + 1
    m_causal = evaluate_trajectory(causal, case.ground_truth)
    m_final = evaluate_trajectory(final, case.ground_truth)
    assert m_causal.ape_mean_m < 0.3  # 10 Hz measurements of sigma 0.5 m, fused with the IMU
    assert m_final.ape_mean_m < 0.8 * m_causal.ape_mean_m
    assert m_final.yaw_mean_deg < 0.3
    assert not est.fallbacks
    # covariances: symmetric positive definite, neither too small nor too large (two-sided, as tests/test_batch.py):
    # normalised estimation error squared near 1 per dimension (measured 0.99 for x, y and 0.63 for yaw; a
    # covariance 4x too large gives 0.17, 4x too small 2.7), and the errors mostly inside 3 sigma
    assert np.all(np.linalg.eigvalsh(causal.cov_xy_yaw) > 0)
    truth = case.ground_truth.xy_yaw[np.searchsorted(case.ground_truth.t_s, causal.t_s)]
    err = causal.xy_yaw[:, :2] - truth[:, :2]
    d2 = np.einsum("ni,nij,nj->n", err, np.linalg.inv(causal.cov_xy_yaw[:, :2, :2]), err)
    assert 0.5 < np.mean(d2) / 2.0 < 2.0
    assert np.mean(d2 < 11.8) > 0.9  # chi-square(2) 99.7%
    yaw_err = np.angle(np.exp(1j * (causal.xy_yaw[:, 2] - truth[:, 2])))
    assert 0.5 < np.mean(yaw_err**2 / causal.cov_xy_yaw[:, 2, 2]) < 2.0


def test_window_stays_bounded():
    case = sim_case()
    cfg = Isam2EstimatorConfig(graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=2.0))
    est, _, final = run_isam2(case, cfg)
    n_vars = est._smoother.calculateEstimate().size()
    assert n_vars <= 3 * (2.0 * 10 + 2)  # X, V, B per epoch inside 2 s at 10 Hz
    assert len(final) == len(case.measurements) + 1  # marginalised states are kept in the final trajectory


def test_unknown_initial_velocity_converges():
    case = sim_case()
    # start 8 s into the drive, at speed, with the velocity unknown (sigma 10 m/s around 0)
    t0 = float(case.ground_truth.t_s[800])
    sub = SimCase(
        case.imu,
        tuple(m for m in case.measurements if m.t_s > t0),
        PoseSeries(case.ground_truth.t_s[800:], case.ground_truth.T_world_body[800:]),
        np.zeros(3),
        case.noise,
    )
    speed = np.linalg.norm(np.diff(sub.ground_truth.T_world_body[:2, :3, 3], axis=0)) * 100
    assert speed > 3.0
    cfg = Isam2EstimatorConfig(graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=3.0))
    _, causal, _ = run_isam2(sub, cfg, initial_from_truth(sub, velocity_known=False))
    late = causal.t_s > t0 + 5.0
    err = causal.xy_yaw[late, :2] - sub.ground_truth.xy_yaw[np.searchsorted(sub.ground_truth.t_s, causal.t_s[late]), :2]
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.5


def test_indeterminant_update_falls_back_and_keeps_the_drive(caplog, monkeypatch):
    case = sim_case()
    cfg = Isam2EstimatorConfig(graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=3.0))
    est = Isam2Estimator(cfg)
    t0 = float(case.ground_truth.t_s[0])
    est.initialize(t0, initial_from_truth(case))
    est.add_imu(case.imu)
    original = Isam2Estimator._update
    calls = {"n": 0}

    def failing_update(self, graph, values, stamps):
        calls["n"] += 1
        if calls["n"] == 50:  # one update of the old smoother fails as gtsam's conditioning check would
            raise RuntimeError("\nIndeterminate linear system detected while working near variable x49")
        return original(self, graph, values, stamps)

    monkeypatch.setattr(Isam2Estimator, "_update", failing_update)
    with caplog.at_level(logging.WARNING, logger="factors.isam2"):
        for m in case.measurements:
            est.step(m.t_s, m)
    assert len(est.fallbacks) == 1 and "Indeterminate" in est.fallbacks[0][1]
    assert "re-seeding from the last good state" in caplog.text
    causal = est.causal_trajectory()
    assert len(causal) == len(case.measurements) + 1
    assert evaluate_trajectory(causal, case.ground_truth).ape_max_m < 1.5
    assert len(est.final_trajectory()) == len(causal)


def test_predict_changes_nothing_and_matches_the_next_prior():
    case = sim_case()
    cfg = Isam2EstimatorConfig(graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=3.0))
    est = Isam2Estimator(cfg)
    est.initialize(float(case.ground_truth.t_s[0]), initial_from_truth(case))
    est.add_imu(case.imu)
    for m in case.measurements[:50]:
        est.step(m.t_s, m)
    t_next = case.measurements[50].t_s
    p1, p2 = est.predict(t_next - 0.05), est.predict(t_next)
    assert np.allclose(est.predict(t_next).T_world_body, p2.T_world_body)
    assert p2.cov_xy_yaw[0, 0] > p1.cov_xy_yaw[0, 0] > est.causal_trajectory().cov_xy_yaw[-1, 0, 0]
    s = est.step(t_next, None)  # no measurement: the estimate is the prediction (up to the weak priors)
    assert np.linalg.norm(s.T_world_body[:3, 3] - p2.T_world_body[:3, 3]) < 0.01
    with pytest.raises(ValueError, match="not after the previous"):
        est.step(t_next, None)


def test_isam2_on_real_kitti_gps_logs():
    from geoloc.io.gtsam_kitti import gtsam_kitti_drive

    drive = gtsam_kitti_drive(every_n=10)
    gt = drive.ground_truth
    i0 = int(np.searchsorted(gt.t_s, drive.imu.t_s[0]))  # first GPS epoch inside the IMU log
    n = 120
    from geoloc.experiment import load_run_configs

    cfg = load_run_configs(("isam2",), [], "gtsam_kitti").estimators["isam2"]  # the shipped profile
    initial = InitialState(gt.T_world_body[i0], np.diag([0.07, 0.07, np.deg2rad(5.0) ** 2]), None, 10.0)
    meas = [m for m in drive.measurements if gt.t_s[i0] < m.t_s <= gt.t_s[i0 + n]]
    est = Isam2Estimator(cfg)
    _, final = run_estimator(est, drive.imu, meas, initial, float(gt.t_s[i0]), gt.t_s[i0 + 1 : i0 + n + 1])
    held_out = np.setdiff1d(gt.t_s[i0 + 1 : i0 + n - 9], [m.t_s for m in meas])  # not after the last fix
    m = evaluate_trajectory(final, gt, t_eval_s=held_out)
    assert m.n_epochs == len(held_out)
    assert m.ape_rmse_m < 1.5


def test_genuine_indeterminant_system_is_survived(caplog):
    # Cholesky trips gtsam 4.3's conditioning check on the first update of this drive (the bias random walk of a
    # KITTI-grade gyroscope over 0.1 s against loose directions): a real IndeterminantLinearSystem
    case = sim_case()
    cfg = Isam2EstimatorConfig(
        graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=3.0, factorization="CHOLESKY")
    )
    with caplog.at_level(logging.WARNING, logger="factors.isam2"):
        est, causal, _ = run_isam2(case, cfg)
    assert est.fallbacks and "Indetermin" in est.fallbacks[0][1]
    assert "switching to QR" in caplog.text
    assert len(causal) == len(case.measurements) + 1
    assert evaluate_trajectory(causal, case.ground_truth).ape_mean_m < 0.3


def test_relocalize_reseeds_at_a_measurement_only_the_widened_gate_passes():
    """15 m off while claiming 0.5 m, iSAM2 gates out the measurements at the truth (no reset: reset_after_s 0);
    told to relocalize with the wide search's prior, it re-seeds at the next one and tracks from there."""
    case = sim_case()
    cfg = Isam2EstimatorConfig(graph=graph_config_for(case.noise), isam2=Isam2Config(lag_s=3.0, reset_after_s=0.0))
    T0 = case.ground_truth.T_world_body[0].copy()
    T0[0, 3] += 15.0
    t0 = float(case.ground_truth.t_s[0])
    errors = {}
    for relocalize in (False, True):
        est = Isam2Estimator(cfg)
        est.initialize(t0, InitialState(T0, np.diag([0.25, 0.25, np.deg2rad(0.5) ** 2]), case.velocity0_world_mps, 0.1))
        est.add_imu(case.imu)
        for j, m in enumerate(case.measurements[:40]):
            if relocalize and j == 10:
                est.relocalize(np.diag([8.0**2, 8.0**2, np.deg2rad(6.7) ** 2]))
            est.step(m.t_s, m)
        errors[relocalize] = evaluate_trajectory(est.causal_trajectory(), case.ground_truth).ape_m[-1]
        assert len(est.relocalized_t_s) == int(relocalize)
        if relocalize:
            assert est.relocalized_t_s == [case.measurements[10].t_s]
    assert errors[False] > 10.0 and errors[True] < 1.0, errors
