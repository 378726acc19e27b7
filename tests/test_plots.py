import math

import numpy as np
import pytest

from geoloc.estimation.ekf import EkfEstimator, ImuOnlyEkf
from geoloc.estimation.interface import InitialState, run_estimator
from geoloc.metrics import evaluate_trajectory
from geoloc.plots import plot_comparison, plot_errors, plot_trajectories
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion


@pytest.fixture(scope="module")
def runs():
    motion = random_drive_motion(3, 60.0)
    gt = motion.poses()
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(0))
    meas = simulate_pose_measurements(motion, 5.0, 0.5, math.radians(0.5), np.random.default_rng(1))
    init = InitialState(gt.T_world_body[0], np.eye(3) * 0.01, motion.velocity_world_mps[0], 0.1)
    trajs = [run_estimator(e, imu, meas, init, 0.0)[0] for e in (ImuOnlyEkf(), EkfEstimator())]
    return gt, meas, trajs, [evaluate_trajectory(t, gt) for t in trajs]


def _is_png(path):
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def test_plots_write_images(tmp_path, runs):
    gt, meas, trajs, metrics = runs
    p = plot_trajectories(gt, trajs, tmp_path / "a" / "traj.png", title="t", measurements=meas)
    assert p == tmp_path / "a" / "traj.png" and _is_png(p)
    assert _is_png(plot_errors(metrics, tmp_path / "err.png", log_scale=True))
    assert _is_png(plot_comparison(gt, trajs, metrics, tmp_path / "cmp.png", title="compare"))
    svg = plot_trajectories(None, trajs[1:], tmp_path / "t.svg")
    assert svg.read_text().lstrip().startswith("<?xml")
    assert sorted(f.name for f in tmp_path.iterdir()) == ["a", "cmp.png", "err.png", "t.svg"]


def test_plot_on_aerial_and_registration(tmp_path, runs):
    from geoloc.plots import _pca_rgb, plot_on_aerial, plot_registration

    gt, _, trajs, _ = runs
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (200, 200, 3), dtype=np.uint8)
    p = plot_on_aerial(img, (-100.0, 100.0, -100.0, 100.0), gt, trajs, tmp_path / "aerial.png", "t")
    assert _is_png(p)
    fa = rng.normal(size=(8, 40, 40))
    grid = rng.normal(size=(8, 20, 20))
    valid = np.ones((40, 40), bool)
    gvalid = rng.random((20, 20)) > 0.5
    scores = rng.uniform(-1, 1, (5, 11, 11))
    p = plot_registration(img[:40, :40], fa, valid, grid, gvalid, scores, scores > -0.9, 0.5, tmp_path / "r.png",
                          truth_offset_m=(1.0, -0.5))  # fmt: skip
    assert _is_png(p)
    # one colouring for both maps: the same feature vector gets the same colour; invalid pixels are black
    rgb_a, basis = _pca_rgb(fa, valid)
    same = np.repeat(fa[:, :1, :1], 20, axis=1).repeat(20, axis=2)
    rgb_g, _ = _pca_rgb(same, np.ones((20, 20), bool), basis)
    np.testing.assert_allclose(rgb_g[5, 5], rgb_a[0, 0])
    rgb_g, _ = _pca_rgb(grid, gvalid, basis)
    assert (rgb_g[~gvalid] == 0).all()


def test_a_row_far_off_gets_its_own_panel(tmp_path, runs):
    from dataclasses import replace

    from geoloc.plots import split_far_off

    _, _, _, metrics = runs
    far_row = replace(metrics[0], ape_m=metrics[0].ape_m * 0 + 3000.0, label="imu_only")
    near = [replace(metrics[1], label=f"ekf{i}") for i in range(3)]
    n, f = split_far_off([far_row, *near])
    assert [m.label for m in f] == ["imu_only"] and [m.label for m in n] == ["ekf0", "ekf1", "ekf2"]
    assert split_far_off(near) == (near, [])
    assert split_far_off([far_row]) == ([far_row], [])
    assert _is_png(plot_errors([far_row, *near], tmp_path / "err.png"))
