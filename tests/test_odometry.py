"""Lidar odometry (geoloc.odometry) and relative motions in every estimator that takes them."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from test_isam2 import graph_config_for

from factors.batch import BatchSmoother
from factors.config import BatchEstimatorConfig, Isam2EstimatorConfig
from factors.isam2 import Isam2Estimator
from geoloc.estimation.ekf import EkfEstimator
from geoloc.estimation.interface import run_estimator
from geoloc.geometry import T_from_xy_yaw, inv_T
from geoloc.metrics import evaluate_trajectory
from geoloc.odometry import LidarOdometryConfig, _adjoint, deskew, scan_odometry
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import RelativeMotion

T_BODY_LIDAR = T_from_xy_yaw(0.8, 0.0, 0.0, 1.73)


def _pose(x, y, yaw_deg):
    return T_from_xy_yaw(x, y, math.radians(yaw_deg), 0.0)


def test_relative_motion_planar():
    cov = np.diag([1e-6, 1e-6, 4e-6, 0.01, 0.04, 0.09])
    m = RelativeMotion(1.0, 2.0, _pose(3.0, 4.0, 90.0), cov)
    z, R = m.planar()
    np.testing.assert_allclose(z, [3.0, 4.0, math.pi / 2], atol=1e-12)
    # the translation's perturbation is in frame b: rotated by 90 deg into frame a, x and y swap
    np.testing.assert_allclose(np.diag(R), [0.04, 0.01, 4e-6], atol=1e-12)
    with pytest.raises(ValueError, match="positive definite"):
        RelativeMotion(1.0, 2.0, np.eye(4), np.zeros((6, 6)))
    with pytest.raises(ValueError, match="not after"):
        RelativeMotion(2.0, 2.0, np.eye(4), np.eye(6))


def test_adjoint_is_gtsams():
    T = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3), np.array([1.0, -2.0, 0.5]))
    np.testing.assert_allclose(_adjoint(T.matrix()), T.AdjointMap(), atol=1e-12)


def _scene(rng: np.random.Generator) -> np.ndarray:
    """Points on a ground plane, walls at varied angles, boxes and poles: a scene that fixes every direction,
    world frame, (N, 3)."""
    parts = [np.c_[rng.uniform(-60, 60, (20000, 2)), np.zeros(20000)]]
    for cx, cy, ang in [(15, 12, 10), (-10, -14, 80), (30, -8, 35), (-25, 10, -50), (5, 25, 0)]:
        u = rng.uniform(-6, 6, 1500)
        h = rng.uniform(0, 3, 1500)
        a = math.radians(ang)
        parts.append(np.c_[cx + u * math.cos(a), cy + u * math.sin(a), h])
    for px, py in rng.uniform(-40, 40, (25, 2)):
        t = rng.uniform(0, 2 * math.pi, 150)
        parts.append(np.c_[px + 0.3 * np.cos(t), py + 0.3 * np.sin(t), rng.uniform(0, 4, 150)])
    return np.concatenate(parts)


def _corridor(rng: np.random.Generator) -> np.ndarray:
    """Ground and two long parallel walls along x: nothing fixes the motion along the corridor."""
    ground = np.c_[rng.uniform(-60, 60, (20000, 2)), np.zeros(20000)]
    walls = [np.c_[rng.uniform(-60, 60, 4000), np.full(4000, y), rng.uniform(0, 3, 4000)] for y in (-6.0, 6.0)]
    return np.concatenate([ground, *walls])


def _scan(world: np.ndarray, T_world_body: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    T_lidar_world = inv_T(T_world_body @ T_BODY_LIDAR)
    p = world @ T_lidar_world[:3, :3].T + T_lidar_world[:3, 3]
    return p + rng.normal(0, 0.01, p.shape)


def test_scan_odometry_recovers_a_known_motion_and_flags_a_corridor():
    rng = np.random.default_rng(0)
    cfg = LidarOdometryConfig(sweep_period_s=0.0)
    Ta, Tb = _pose(0.0, 0.0, 5.0), _pose(6.0, 1.0, 12.0)
    T_ab = inv_T(Ta) @ Tb
    init = T_ab @ _pose(0.6, -0.2, 1.0)  # the prediction, off by 0.6 m and 1 deg
    world = _scene(rng)
    m = scan_odometry(_scan(world, Ta, rng), _scan(world, Tb, rng), 0.0, 1.0, T_BODY_LIDAR, init, cfg)
    assert isinstance(m, RelativeMotion), m
    err = np.linalg.norm(m.T_a_b[:3, 3] - T_ab[:3, 3])
    assert err < 0.03
    z, R = m.planar()
    assert abs(z[2] - math.radians(7.0)) < math.radians(0.1)
    assert np.all(np.sqrt(np.diag(R))[:2] < 0.1)
    corridor = _corridor(rng)
    why = scan_odometry(_scan(corridor, Ta, rng), _scan(corridor, Tb, rng), 0.0, 1.0, T_BODY_LIDAR, init, cfg)
    assert isinstance(why, str) and ("inconsistent" in why or "converge" in why), why


def test_deskew_undoes_the_motion_within_a_sweep():
    rng = np.random.default_rng(1)
    period, v, w = 0.1, np.array([15.0, 0.5, 0.0]), np.array([0.0, 0.0, 0.3])
    static = np.c_[rng.uniform(-30, 30, (5000, 2)), rng.uniform(-1, 2, 5000)]  # lidar frame at the scan's time
    static = static[np.linalg.norm(static[:, :2], axis=1) > 3.0]  # (odometry drops the nearest points)
    az = np.arctan2(static[:, 1], static[:, 0])
    t = -az / (2 * math.pi) * period
    # where the sensor was at each firing time: the point as seen from there (first order)
    fired = static - np.cross(t[:, None] * w, static) - t[:, None] * v
    # (its azimuth moved slightly: the times are taken from the fired points, as a reader of a real scan must)
    back = deskew(fired, np.r_[w, v], period)
    err = np.linalg.norm(back - static, axis=1)
    # behind the sensor the sweep's start and end meet: a point there may be taken for the other end's
    seam = np.abs(az) > math.radians(170.0)
    assert np.linalg.norm(fired - static, axis=1).max() > 0.5
    assert err[~seam].max() < 0.05 and np.mean(err > 0.05) < 0.02


def _case(seed=3, duration_s=60.0):
    motion = random_drive_motion(seed=seed, duration_s=duration_s)
    noise = ImuNoiseConfig().scaled(3.0, 10.0)  # a consumer-grade IMU: between measurements it drifts
    imu = simulate_imu(motion, None, noise, np.random.default_rng(seed + 1))
    return motion, imu, noise


def _motions(gt, every_s: float, sigma_m: float, sigma_rad: float, rng) -> list[RelativeMotion]:
    """Relative motions from the truth every ``every_s``, noisy with the covariance they state."""
    cov = np.diag([sigma_rad**2] * 3 + [sigma_m**2] * 3)
    L = np.linalg.cholesky(cov)
    out = []
    idx = np.flatnonzero(np.isclose(np.mod(gt.t_s - gt.t_s[0] + 1e-9, every_s), 0.0, atol=1e-6))
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        T_ab = gtsam.Pose3(inv_T(gt.T_world_body[a]) @ gt.T_world_body[b])
        noisy = T_ab.compose(gtsam.Pose3.Expmap(L @ rng.standard_normal(6)))
        out.append(RelativeMotion(float(gt.t_s[a]), float(gt.t_s[b]), noisy.matrix(), cov))
    return out


def _sparse_case():
    """Measurements every 10 s, relative motions every second: between two measurements the position rests on
    the motions (and the IMU)."""
    motion, imu, noise = _case()
    gt = motion.poses()
    meas = simulate_pose_measurements(motion, 0.1, 0.3, math.radians(0.5), np.random.default_rng(7))
    motions = _motions(gt, 1.0, 0.03, math.radians(0.15), np.random.default_rng(8))
    return motion, imu, noise, gt, meas, motions


def _run(est, imu, meas, initial, t0, gt, motions=()):
    causal, final = run_estimator(est, imu, meas, initial, t0, extra_epochs_t_s=gt.t_s[::10], motions=motions)
    return evaluate_trajectory(causal, gt), evaluate_trajectory(final, gt)


def _initial(gt, motion):
    from geoloc.estimation.interface import InitialState

    return InitialState(gt.T_world_body[0], np.diag([0.09, 0.09, math.radians(0.5) ** 2]),
                        motion.velocity_world_mps[0], 0.1)  # fmt: skip


def test_ekf_takes_relative_motions():
    motion, imu, _, gt, meas, motions = _sparse_case()
    t0 = float(gt.t_s[0])
    ekf = EkfEstimator()
    with_m, _ = _run(ekf, imu, meas, _initial(gt, motion), t0, gt, motions)
    without, _ = _run(EkfEstimator(), imu, meas, _initial(gt, motion), t0, gt)
    assert ekf.stats["motions"] >= 0.95 * len(motions)
    assert with_m.tracked and with_m.ape_mean_m < 0.6 * without.ape_mean_m
    assert with_m.ape_mean_m < 1.0


@pytest.mark.parametrize("kind", ["isam2", "batch"])
def test_graph_estimators_take_relative_motions(kind):
    motion, imu, noise, gt, meas, motions = _sparse_case()
    t0 = float(gt.t_s[0])

    def make():
        if kind == "isam2":
            return Isam2Estimator(Isam2EstimatorConfig(graph=graph_config_for(noise)))
        return BatchSmoother(BatchEstimatorConfig(graph=graph_config_for(noise)))

    est = make()
    c_with, f_with = _run(est, imu, meas, _initial(gt, motion), t0, gt, motions)
    c_without, f_without = _run(make(), imu, meas, _initial(gt, motion), t0, gt)
    if kind == "isam2":
        assert est.motions_added >= 0.95 * len(motions)
        assert c_with.ape_mean_m < 0.6 * c_without.ape_mean_m
    else:
        assert len(est._motions) >= 0.95 * len(motions)
    # smoothed, the measurements bound the absolute error; the motions still fix the shape between them
    assert f_with.tracked and f_with.ape_mean_m < 0.85 * f_without.ape_mean_m
    assert f_with.ape_mean_m < 0.4


def test_a_motion_without_its_anchor_is_dropped():
    motion, imu, _, gt, meas, motions = _sparse_case()
    ekf = EkfEstimator()
    shifted = [RelativeMotion(m.t_from_s + 0.05, m.t_to_s, m.T_a_b, m.cov) for m in motions]
    ekf.initialize(float(gt.t_s[0]), _initial(gt, motion))
    ekf.add_motion(shifted[0])  # no anchor yet
    ekf.add_imu(imu.rows(0, len(imu.t_s)))
    ekf.mark_motion_anchor()
    ekf.add_motion(shifted[0])  # the anchor is at t0, not at the motion's start
    ekf.step(shifted[0].t_to_s)
    assert ekf.stats["motions"] == 0


def test_motions_csv_round_trip_and_bad_rows(tmp_path):
    from geoloc.io.odometry_csv import read_motions_csv, write_motions_csv

    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6))
    motions = [RelativeMotion(1.0, 2.0, _pose(3.0, 0.2, 4.0), A @ A.T + np.eye(6)),
               RelativeMotion(2.0, 3.0, _pose(2.5, -0.1, -2.0), np.diag([1e-6] * 3 + [1e-3] * 3))]  # fmt: skip
    path = tmp_path / "odometry_isam2.csv"
    write_motions_csv(path, motions)
    back = read_motions_csv(path)
    assert len(back) == 2
    for a, b in zip(motions, back, strict=True):
        np.testing.assert_allclose(b.T_a_b, a.T_a_b, atol=1e-12)
        np.testing.assert_array_equal(b.cov, a.cov)
        assert (b.t_from_s, b.t_to_s) == (a.t_from_s, a.t_to_s)
    lines = path.read_text().splitlines()
    bad = lines[2].split(",")
    bad[8] = "2.0"  # qw: not a unit quaternion
    path.write_text("\n".join([lines[0], lines[1], ",".join(bad)]) + "\n")
    with pytest.raises(ValueError, match=r"odometry_isam2.csv: line 3: quaternion"):
        read_motions_csv(path)
    path.write_text("t_s,x_m\n1,2\n")
    with pytest.raises(ValueError, match="line 1: expected the header"):
        read_motions_csv(path)
