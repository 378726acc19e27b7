import math

import numpy as np
import pytest

from geoloc.geometry import wrap_angle_rad
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion


@pytest.fixture(scope="module")
def motion():
    return random_drive_motion(4, 200.0)


def test_noise_matches_the_reported_covariance(motion):
    meas = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(0))
    assert len(meas) == 2000 and meas[0].t_s == pytest.approx(0.1)
    assert set(np.round(np.diff([m.t_s for m in meas]), 9)) == {0.1}
    truth = motion.at(np.array([m.t_s for m in meas])).poses().xy_yaw
    e = np.array([[*(m.xy_m - t[:2]), wrap_angle_rad(m.yaw_rad - t[2])] for m, t in zip(meas, truth, strict=True)])
    # normalised errors: chi-square with 3 dof on average
    d2 = [e_k @ np.linalg.solve(m.cov, e_k) for e_k, m in zip(e, meas, strict=True)]
    assert np.mean(d2) == pytest.approx(3.0, rel=0.1)
    assert np.std(e[:, 0]) == pytest.approx(0.5, rel=0.1)
    assert all(m.source == "sim" for m in meas)


def test_outliers_keep_the_nominal_covariance(motion):
    meas = simulate_pose_measurements(
        motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(1), outlier_fraction=0.2
    )
    out = np.array([m.source == "sim_outlier" for m in meas])
    assert out.mean() == pytest.approx(0.2, abs=0.03)
    truth = motion.at(np.array([m.t_s for m in meas])).position_world_m[:, :2]
    err = np.linalg.norm(np.array([m.xy_m for m in meas]) - truth, axis=1)
    assert err[out].min() > 3.0 and err[out].max() < 52.0
    assert err[~out].max() < 3.0
    np.testing.assert_allclose(meas[int(np.argmax(out))].cov, meas[0].cov)


def test_position_only_and_along_track(motion):
    meas = simulate_pose_measurements(
        motion, 5.0, 0.3, 0.0, np.random.default_rng(2), position_only=True, along_track_factor=3.0
    )
    assert all(m.yaw_rad is None and m.cov.shape == (2, 2) for m in meas)
    yaw = motion.at(np.array([meas[100].t_s])).rpy_rad[0, 2]
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    assert fwd @ meas[100].cov @ fwd == pytest.approx(0.9**2)
    poses = motion.poses()  # a PoseSeries works too (interpolated)
    assert len(simulate_pose_measurements(poses, 1.0, 0.3, 0.01, np.random.default_rng(3))) == 200
    with pytest.raises(ValueError, match="positive"):
        simulate_pose_measurements(motion, 0.0, 0.3, 0.01, np.random.default_rng(3))
