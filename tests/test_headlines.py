"""Regression tests of the README's headline results, on short slices, with the shipped configs and profile.

Each runs what a user runs (`load_run_configs`, the shipped YAML files, `--profile gtsam_kitti`) on a part of the
benchmark's data, with a tolerance a real regression breaks (the figures measured when the test was written are
in each docstring). The benchmarks (benchmarks/) measure the full drives.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np
import pytest

from geoloc.experiment import load_run_configs, prepare_inputs, run_configs
from geoloc.io.gtsam_kitti import gtsam_kitti_drive
from geoloc.metrics import evaluate_trajectory
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import Drive, PoseMeasurement, PoseSeries


@lru_cache(maxsize=2)
def _kitti_runs(overrides: tuple[str, ...] = ()):
    full = gtsam_kitti_drive(every_n=10)
    drive = full.slice_time(float(full.imu.t_s[0]), float(full.imu.t_s[0]) + 150.0)
    cfg = load_run_configs(("ekf", "isam2", "batch"), list(overrides), "gtsam_kitti")
    inputs, runs = run_configs(drive, cfg, progress=False)
    after = inputs.held_out_t_s[inputs.held_out_t_s > inputs.measurements[0].t_s]
    after_first_fix = {
        r.label: evaluate_trajectory(r.trajectory, inputs.ground_truth, cfg.metrics, t_eval_s=after).ape_rmse_m
        for r in runs
    }
    return {r.label: r for r in runs}, after_first_fix


@pytest.mark.parametrize(("row", "bound_m"), [("batch", 0.6), ("isam2_smoothed", 0.5)])
def test_kitti_first_150_s_every_10th_fix_with_the_shipped_profile(row, bound_m):
    """Benchmark 1 (bench_kitti_gps.py) on its first 150 s: held-out RMSE (measured: batch 0.376 m, smoothed
    iSAM2 0.352 m; before the chord form of the non-holonomic constraint 0.799 and 0.537 m)."""
    m = _kitti_runs()[0][row].metrics_held_out
    assert m is not None and m.n_epochs > 100
    assert m.ape_rmse_m < bound_m


def test_kitti_online_isam2_on_sparse_fixes_is_not_worse_than_the_ekf():
    """A fix every 10 s: between fixes online iSAM2 dead-reckons. Held-out RMSE after the first fix, first 150 s
    (measured: online iSAM2 1.774 m, EKF 2.012 m); with the non-holonomic constraint frozen at the predicted
    heading (``nonholonomic_form=velocity``, the default sigmas) online iSAM2 is 7.83 m (33.9 m when it relinearized
    at every update, before ``relinearize_skip`` 10)."""
    _, after = _kitti_runs()
    assert after["isam2_online"] <= after["ekf"]
    frozen = ("isam2.graph.constraints.nonholonomic_form=velocity",)
    assert _kitti_runs(frozen)[1]["isam2_online"] > 3 * after["ekf"]


@lru_cache(maxsize=2)
def _sim_registration_drive(outlier_fraction: float) -> Drive:
    motion = random_drive_motion(seed=41, duration_s=60.0)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(42))
    meas = simulate_pose_measurements(
        motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(43), outlier_fraction=outlier_fraction
    )
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in meas]])
    gt = motion.at(t_gt).poses()
    return Drive(name="sim", imu=imu, ground_truth=PoseSeries(gt.t_s, gt.T_world_body), measurements=meas)


@pytest.mark.parametrize(("robust", "low", "high"), [("cauchy", 0.0, 0.1), ("none", 0.3, math.inf)])
def test_simulated_registrations_with_outliers(robust, low, high):
    """bench_sim_registration.py on a 60 s drive with 20 % outliers: the shipped kernel keeps batch at the clean
    drive's error, without it the outliers pull it off (measured: mean APE 0.080 m with the kernel, 0.93 m without;
    over seeds 11-81: 0.045-0.079 and 0.84-1.67 m)."""
    cfg = load_run_configs(("batch",), [f"batch.graph.measurement.robust={robust}"])
    _, runs = run_configs(_sim_registration_drive(0.2), cfg, progress=False)
    assert low <= runs[0].metrics.ape_mean_m < high


def test_start_from_the_measurements():
    """start.source=measurements starts at the first measurement, with its pose and covariance (not an update)."""
    drive = _sim_registration_drive(0.0)
    cfg = load_run_configs(("ekf",), ["start.source=measurements", "start.velocity=unknown"])
    inputs = prepare_inputs(drive, cfg.start, cfg.measurements, cfg.validation)
    m0 = drive.measurements[0]
    assert inputs.t0_s == m0.t_s and inputs.measurements[0].t_s > m0.t_s
    np.testing.assert_allclose(inputs.initial.T_world_body[:2, 3], m0.xy_m)
    assert math.isclose(math.atan2(inputs.initial.T_world_body[1, 0], inputs.initial.T_world_body[0, 0]), m0.yaw_rad)
    np.testing.assert_allclose(inputs.initial.cov_xy_yaw, m0.cov)


def test_start_from_position_only_measurements_takes_the_chord():
    """Without yaw, the start yaw is the chord's to the first measurement min_chord_m away."""
    drive = _sim_registration_drive(0.0)
    pos_only = tuple(PoseMeasurement(m.t_s, m.xy_m, None, m.cov[:2, :2], m.source) for m in drive.measurements)
    drive = Drive(name="p", imu=drive.imu, ground_truth=drive.ground_truth, measurements=pos_only)
    cfg = load_run_configs(("ekf",), ["start.source=measurements", "start.velocity=unknown", "start.min_chord_m=8"])
    inputs = prepare_inputs(drive, cfg.start, cfg.measurements, cfg.validation)
    far = next(m for m in pos_only if np.linalg.norm(m.xy_m - pos_only[0].xy_m) >= 8.0)
    d = far.xy_m - pos_only[0].xy_m
    T = inputs.initial.T_world_body
    assert math.isclose(math.atan2(T[1, 0], T[0, 0]), math.atan2(d[1], d[0]))
    assert math.isclose(inputs.initial.cov_xy_yaw[2, 2], math.radians(cfg.start.sigma_yaw_deg) ** 2)


def test_start_from_measurements_needs_them_and_an_unknown_velocity(caplog):
    from geoloc.config import ConfigError

    with pytest.raises(ConfigError, match="velocity='truth' needs source='ground_truth'"):
        load_run_configs(("ekf",), ["start.source=measurements"])
    drive = _sim_registration_drive(0.0)
    still = tuple(m for m in drive.measurements[:3])
    cfg = load_run_configs(("ekf",), ["start.source=measurements", "start.velocity=unknown", "start.min_chord_m=1e4"])
    with caplog.at_level(logging.ERROR), pytest.raises(ValueError, match="min_chord_m"):
        prepare_inputs(
            Drive(name="d", imu=drive.imu, ground_truth=drive.ground_truth,
                  measurements=tuple(PoseMeasurement(m.t_s, m.xy_m, None, m.cov[:2, :2]) for m in still)),
            cfg.start, cfg.measurements, cfg.validation.__class__(min_measurement_share=0.0),
        )  # fmt: skip
