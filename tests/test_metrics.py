import math

import numpy as np
import pytest

from geoloc.estimation.interface import Trajectory
from geoloc.geometry import T_from_xy_yaw
from geoloc.metrics import SUMMARY_KEYS, MetricsConfig, evaluate_trajectory, interpolate_poses
from geoloc.types import PoseSeries


def _circle_gt(n=1001, dt=0.1):
    t = np.arange(n) * dt
    ang = 0.05 * t
    x, y = 100 * np.cos(ang), 100 * np.sin(ang)
    yaw = ang + np.pi / 2
    return PoseSeries(t, T_from_xy_yaw(x, y, yaw))


def _traj(t, xy_yaw, label="est"):
    return Trajectory(t, T_from_xy_yaw(xy_yaw[:, 0], xy_yaw[:, 1], xy_yaw[:, 2]), np.zeros((len(t), 3, 3)), label)


def test_perfect_estimate_has_zero_error():
    gt = _circle_gt()
    r = evaluate_trajectory(_traj(gt.t_s, gt.xy_yaw), gt)
    assert r.ape_max_m == pytest.approx(0.0, abs=1e-9) and r.yaw_mean_deg == pytest.approx(0.0, abs=1e-9)
    assert r.recall_1m == 1.0 and r.tracked and r.lost_at_s is None
    assert set(SUMMARY_KEYS) <= set(r.to_dict())


def test_lateral_longitudinal_and_yaw_errors():
    gt = _circle_gt()
    xy_yaw = gt.xy_yaw.copy()
    yaw = xy_yaw[:, 2]
    # 2 m forward and 1 m to the left of the true pose, yaw off by +3 degrees
    xy_yaw[:, 0] += 2 * np.cos(yaw) - 1 * np.sin(yaw)
    xy_yaw[:, 1] += 2 * np.sin(yaw) + 1 * np.cos(yaw)
    xy_yaw[:, 2] += math.radians(3.0)
    r = evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt)
    np.testing.assert_allclose(r.longitudinal_error_m, 2.0, atol=1e-9)
    np.testing.assert_allclose(r.lateral_error_m, 1.0, atol=1e-9)
    assert r.ape_mean_m == pytest.approx(math.sqrt(5.0))
    assert r.ape_rmse_m == pytest.approx(math.sqrt(5.0))
    assert r.yaw_mean_deg == pytest.approx(3.0)
    assert r.longitudinal_rmse_m == pytest.approx(2.0) and r.lateral_rmse_m == pytest.approx(1.0)
    assert r.recall_1m == 0.0 and r.recall_3m == 1.0


def test_statistics_and_recall_on_known_errors():
    gt = _circle_gt(n=101)
    err = np.linspace(0.0, 10.0, 101)  # offsets along x
    xy_yaw = gt.xy_yaw.copy()
    xy_yaw[:, 0] += err
    r = evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt)
    assert r.ape_mean_m == pytest.approx(5.0)
    assert r.ape_median_m == pytest.approx(5.0)
    assert r.ape_max_m == pytest.approx(10.0)
    assert r.ape_rmse_m == pytest.approx(np.sqrt(np.mean(err**2)))
    assert r.recall_1m == pytest.approx(11 / 101)
    assert r.recall_3m == pytest.approx(31 / 101)
    assert r.recall_5m == pytest.approx(51 / 101)


def test_tracked_flag_uses_threshold_and_duration():
    gt = _circle_gt(n=401)  # 40 s at 10 Hz
    xy_yaw = gt.xy_yaw.copy()
    off = (gt.t_s >= 10.0) & (gt.t_s <= 14.0)  # 4 s off by 8 m: shorter than 5 s
    xy_yaw[off, 1] += 8.0
    r = evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt)
    assert r.tracked and r.recovered_at_s is None
    xy_yaw[(gt.t_s >= 20.0) & (gt.t_s <= 26.0), 1] += 8.0  # 6 s off
    r = evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt)
    assert not r.tracked and r.lost_at_s == pytest.approx(20.0)
    assert r.recovered_at_s == pytest.approx(26.1)  # back within the threshold from the next epoch to the end
    assert r.to_dict()["recovered_at_s"] == pytest.approx(26.1)
    xy_yaw[gt.t_s >= 39.5, 1] += 8.0  # off again at the very end: not recovered
    assert evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt).recovered_at_s is None
    r = evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt, MetricsConfig(lost_threshold_m=10.0))
    assert r.tracked


def test_association_interpolates_and_drops_outside_epochs():
    gt = _circle_gt()
    t = np.array([-1.0, 0.05, 12.34, 99.95, 100.5])
    truth = interpolate_poses(gt, t[1:4]).xy_yaw
    est = np.vstack([truth[:1], truth, truth[-1:]])
    r = evaluate_trajectory(_traj(t, est), gt)
    assert r.n_epochs == 3 and r.n_unmatched == 2
    assert r.ape_max_m < 1e-9
    # linear interpolation of a 100 m circle at 10 Hz: the chord error is tiny
    ang = 0.05 * 12.34
    np.testing.assert_allclose(truth[1, :2], [100 * np.cos(ang), 100 * np.sin(ang)], atol=1e-3)
    with pytest.raises(ValueError, match="no epoch"):
        evaluate_trajectory(_traj(np.array([200.0]), est[:1]), gt)


def test_gt_gaps_are_not_interpolated_and_eval_times_select():
    gt = _circle_gt()
    keep = (gt.t_s < 30) | (gt.t_s > 40)
    gappy = PoseSeries(gt.t_s[keep], gt.T_world_body[keep])
    est = _traj(gt.t_s, gt.xy_yaw)
    r = evaluate_trajectory(est, gappy)
    assert r.n_epochs == int(keep.sum())
    r = evaluate_trajectory(est, gt, t_eval_s=gt.t_s[::10])
    assert r.n_epochs == len(gt.t_s[::10])
    with pytest.raises(ValueError, match="outside"):
        interpolate_poses(gappy, [35.0], max_gap_s=0.5)


def test_yaw_error_wraps():
    gt = _circle_gt(n=11)
    xy_yaw = gt.xy_yaw.copy()
    xy_yaw[:, 2] += 2 * np.pi - math.radians(1.0)
    r = evaluate_trajectory(_traj(gt.t_s, xy_yaw), gt)
    np.testing.assert_allclose(r.yaw_error_deg, -1.0, atol=1e-9)
    d = r.to_dict(include_series=True)
    assert isinstance(d["tracked"], bool) and len(d["ape_m"]) == 11
