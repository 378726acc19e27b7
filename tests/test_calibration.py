"""Calibration of score volumes (geoloc.calibration, paper III-F): the transform is homomorphic for Gaussian
scores and turns with the prior's heading; directions a frame cannot see (a ridge along the road, a rival mode,
lane markings) are not measured; R is floored per rotation step after its scale; each rejection rule fires on its
own; and the quality figures read true on errors drawn from the covariances they are checked against."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from geoloc.calibration import CalibrationConfig, calibrate_volume, calibration_quality
from geoloc.geometry import rot_z
from geoloc.model.matching import hypothesis_poses, paper_rotations_deg

MPP = 0.5
D = 24
ROT = np.linspace(-8.0, 8.0, 33)  # evenly spaced, fine enough for a Gaussian over yaw


def gaussian_scores(mu_crop: np.ndarray, cov_crop: np.ndarray, rotations_deg=ROT) -> np.ndarray:
    """Scores whose (S + 1) is a Gaussian of the hypotheses, peak S = 1: L of the paper is that Gaussian."""
    h = hypothesis_poses(rotations_deg, D, MPP)
    d = h - mu_crop
    m2 = np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov_crop), d)
    return 2.0 * np.exp(-0.5 * m2) - 1.0


# the paper's: L = S + 1 (the scores below are that Gaussian), cov(L) as it is, no prominence rule
PAPER = CalibrationConfig(sharpness=1.0, cov_scale=1.0, min_prominence=0.0)


def crop_cov(out, yaw: float) -> np.ndarray:
    J = rot_z(yaw)
    return J.T @ out.cov @ J


def test_homomorphic_for_gaussian_scores():
    """(S + 1) ~ N(mu, C), prior N(0, P): R == C to within the grid's resolution, z is mu itself (likelihood) or
    the Gaussian posterior's mean (map), whatever the prior's heading."""
    C = np.diag([0.6, 1.5, math.radians(1.2)]) ** 2
    C[0, 1] = C[1, 0] = 0.3 * 0.6 * 1.5
    mu = np.array([1.0, -2.0, math.radians(1.5)])
    P_crop = np.diag([3.0, 3.0, math.radians(3.0)]) ** 2
    scores = gaussian_scores(mu, C)
    valid = np.ones_like(scores, bool)
    for yaw in (0.0, 0.7, -2.5):
        J = rot_z(yaw)
        prior = np.array([100.0, -50.0, yaw])
        P_world = J @ P_crop @ J.T
        for z_from in ("likelihood", "map"):
            out = calibrate_volume(scores, valid, ROT, MPP, prior, P_world, replace(PAPER, z_from=z_from))
            grid = np.diag([MPP**2 / 12, MPP**2 / 12, math.radians(0.5) ** 2 / 12])
            np.testing.assert_allclose(
                crop_cov(out, yaw), C + grid, rtol=0.08, atol=2e-3 * np.sqrt(np.outer(np.diag(C), np.diag(C))).max()
            )
            post = np.linalg.inv(np.linalg.inv(C) + np.linalg.inv(P_crop))
            expect = mu if z_from == "likelihood" else post @ np.linalg.solve(C, mu)
            z_crop = out.xy_yaw - prior
            z_crop[:2] = J[:2, :2].T @ z_crop[:2]
            np.testing.assert_allclose(z_crop[:2], expect[:2], atol=0.12)
            assert abs(z_crop[2] - expect[2]) < math.radians(0.15)
            assert out.accepted and out.position_measured and out.unmeasured == 0, out.reason


def test_uneven_rotations_are_weighted_by_their_cells():
    """The model's rotation set (0.25 deg apart at 0, 1.2 deg at the ends): a Gaussian over yaw reads its own
    sigma, not one biased towards the densely sampled centre."""
    rot = paper_rotations_deg()
    C = np.diag([0.4, 0.4, math.radians(1.5)]) ** 2
    out = calibrate_volume(gaussian_scores(np.zeros(3), C, rot), np.ones((21, 2 * D + 1, 2 * D + 1), bool), rot,
                           MPP, np.zeros(3), np.eye(3), PAPER)  # fmt: skip
    assert abs(math.sqrt(out.cov[2, 2]) / math.radians(1.5) - 1.0) < 0.05


def test_a_ridge_along_the_road_measures_only_across_it():
    """Flat along the road (forward) over the whole search, sharp across: the along-road direction is not
    measured (a variance far above the search's), across it is, and the registration is kept for that."""
    ridge = gaussian_scores(np.zeros(3), np.diag([1e4, 0.16, math.radians(1.0) ** 2]))
    valid = np.ones_like(ridge, bool)
    for yaw in (0.0, 1.1):
        out = calibrate_volume(ridge, valid, ROT, MPP, np.array([5.0, 5.0, yaw]), np.eye(3), PAPER)
        R = crop_cov(out, yaw)
        assert R[0, 0] > 1e3 and 0.1 < R[1, 1] < 0.3 and out.unmeasured == 1
        assert out.accepted and not out.position_measured


def test_separate_heading_keeps_the_along_road_direction_free_of_heading():
    """A broad ridge along the road (sigma 5 m) whose flat direction carries a trace of yaw (forward-yaw correlation
    0.5): judged as
    eigen-directions of the joint spread, the measured information ties the heading to the along-road position
    (an estimator that knows its heading would read a position from it); judged apart (separate_heading), the
    along-road direction is a pure translation: no forward-yaw information, the heading still measured."""
    sigma_fwd_m, sigma_yaw_rad = 5.0, math.radians(1.0)
    C = np.diag([sigma_fwd_m**2, 0.16, sigma_yaw_rad**2])
    C[0, 2] = C[2, 0] = 0.5 * sigma_fwd_m * sigma_yaw_rad
    ridge = gaussian_scores(np.zeros(3), C)
    valid = np.ones_like(ridge, bool)

    def info(separate: bool) -> np.ndarray:
        out = calibrate_volume(
            ridge, valid, ROT, MPP, np.zeros(3), np.eye(3), replace(PAPER, separate_heading=separate)
        )
        assert out.accepted and out.unmeasured == 1 and not out.position_measured
        return np.linalg.inv(crop_cov(out, 0.0))

    joint, apart = info(False), info(True)
    # forward information conditional on a known heading: sigma of the along-road position it gives
    sigma_joint_m, sigma_apart_m = 1 / math.sqrt(joint[0, 0]), 1 / math.sqrt(apart[0, 0])
    assert sigma_joint_m < 30.0, "negative control: the joint eigen-direction leaves heading and position mixed"
    assert sigma_apart_m > 50.0 and abs(apart[0, 2]) / math.sqrt(apart[0, 0] * apart[2, 2]) < 0.05
    assert 1 / math.sqrt(apart[2, 2]) < math.radians(2.0)  # the heading is still measured


def test_a_rival_mode_along_the_road_is_not_measured():
    """Two peaks 10 m apart along the road, the second half as likely: along-road unmeasured (z there the prior's),
    across measured; ``map`` picks the mode near the prior. A rival below ``rival_ratio`` leaves the peak measured
    (its mass still widens the along-road sigma)."""
    C = np.diag([0.4, 0.4, math.radians(1.0)]) ** 2
    near, far = np.array([1.0, 0.5, 0.0]), np.array([-9.0, 0.5, 0.0])
    cfg = replace(PAPER, sharpness=20.0, rival_ratio=0.1)
    two = np.maximum(gaussian_scores(near, C), 0.5 ** (1 / 20) * (gaussian_scores(far, C) + 1) - 1)
    valid = np.ones_like(two, bool)
    prior_cov = np.diag([2.0, 2.0, math.radians(2.0)]) ** 2
    out = calibrate_volume(two, valid, ROT, MPP, np.zeros(3), prior_cov, cfg)
    assert 0.4 < out.rival_ratio < 0.6 and out.cov[0, 0] > 1e3 and out.cov[1, 1] < 0.2 and out.accepted
    np.testing.assert_allclose(out.xy_yaw[:2], [0.0, 0.5], atol=0.1)  # along the road: the prior's, not a mode's
    loose = replace(cfg, z_from="map", rival_ratio=0.6, unmeasured_spread=1.0)  # both measured: map picks the near
    out = calibrate_volume(two[:, ::-1], valid, ROT, MPP, np.zeros(3), prior_cov, loose)
    np.testing.assert_allclose(out.xy_yaw[:2], [-1.0, 0.5], atol=0.15)  # the mirrored near peak, not the best
    weak = np.maximum(gaussian_scores(near, C), 0.001 ** (1 / 20) * (gaussian_scores(far, C) + 1) - 1)
    out = calibrate_volume(weak, valid, ROT, MPP, np.zeros(3), prior_cov, cfg)
    assert out.rival_ratio == 0.0 and out.position_measured and out.cov[0, 0] < 0.4


def test_lane_markings_one_lane_over_leave_the_road_direction_measured():
    """Equal peaks 3.5 m apart across the road (periodic markings): across unmeasured, along measured."""
    C = np.diag([0.4, 0.4, math.radians(1.0)]) ** 2
    lanes = np.max([gaussian_scores(np.array([0.0, y, 0.0]), C) for y in (-3.5, 0.0, 3.5)], axis=0)
    out = calibrate_volume(lanes, np.ones_like(lanes, bool), ROT, MPP, np.zeros(3), np.eye(3), PAPER)
    assert out.cov[1, 1] > 1e3 and out.cov[0, 0] < 0.2 and out.accepted and not out.position_measured


def test_rejection_heuristics():
    """Each rule rejects on its own and names itself; a clear registration passes."""
    C = np.diag([0.4, 0.4, math.radians(1.0)]) ** 2
    prior_cov = np.diag([3.0, 3.0, math.radians(3.0)]) ** 2
    good = gaussian_scores(np.array([0.5, 0.2, 0.0]), C)
    valid = np.ones_like(good, bool)
    assert calibrate_volume(good, valid, ROT, MPP, np.zeros(3), prior_cov, PAPER).accepted
    # flat: noise ripples of 1 % over a constant score, no direction of translation measured
    rng = np.random.default_rng(0)
    flat = 0.4 + 0.01 * rng.uniform(size=good.shape)
    out = calibrate_volume(flat, valid, ROT, MPP, np.zeros(3), prior_cov, replace(PAPER, sharpness=150.0))
    assert not out.accepted and "no direction of translation" in out.reason
    # broad: measured, but a sigma of 3 m in its best direction
    broad = gaussian_scores(np.zeros(3), np.diag([3.0, 3.0, math.radians(1.0)]) ** 2)
    out = calibrate_volume(broad, valid, ROT, MPP, np.zeros(3), prior_cov, replace(PAPER, max_translation_sigma_m=2.0))
    assert not out.accepted and "translational sigma" in out.reason
    # low prominence: the same peak squeezed to 0.05 above the background
    low = 0.4 + 0.025 * (good + 1.0)
    out = calibrate_volume(low, valid, ROT, MPP, np.zeros(3), prior_cov, replace(PAPER, min_prominence=0.1))
    assert not out.accepted and "low prominence" in out.reason
    # far from a tight prior: a sharp likelihood peaking 10 m from a 1.5 m prior
    far = 0.5 * (gaussian_scores(np.array([10.0, 0.0, 0.0]), C) + 1.0)
    tight = np.diag([1.5, 1.5, math.radians(2.0)]) ** 2
    out = calibrate_volume(far, valid, ROT, MPP, np.zeros(3), tight, replace(PAPER, sharpness=50.0))
    assert abs(out.xy_yaw[0] - 10.0) < 0.2
    assert not out.accepted and "far from the prior" in out.reason


def test_floor_per_rotation_step_after_the_scale():
    """A one-hypothesis spike: R is the grid's resolution at the spike's own rotation step (wide at the end of the
    model's rotation set, fine at its centre) whatever ``cov_scale``, and positive definite."""
    rot = paper_rotations_deg()
    widths = np.deg2rad(np.gradient(rot))
    for r in (0, 10, 20):
        spike = np.full((21, 2 * D + 1, 2 * D + 1), -1.0)
        spike[r, D, D] = 1.0
        for scale in (0.1, 1.0):
            out = calibrate_volume(spike, np.ones_like(spike, bool), rot, MPP, np.zeros(3), np.eye(3),
                                   replace(PAPER, sharpness=150.0, cov_scale=scale))  # fmt: skip
            np.testing.assert_allclose(np.diag(out.cov), [MPP**2 / 12, MPP**2 / 12, widths[r] ** 2 / 12], rtol=1e-3)
            assert np.linalg.eigvalsh(out.cov).min() > 0
        half = calibrate_volume(spike, np.ones_like(spike, bool), rot, MPP, np.zeros(3), np.eye(3),
                                replace(PAPER, sharpness=150.0, floor_scale=0.5))  # fmt: skip
        np.testing.assert_allclose(np.diag(half.cov), [MPP**2 / 24, MPP**2 / 24, widths[r] ** 2 / 24], rtol=1e-3)


def test_invalid_hypotheses_and_bad_prior():
    scores = gaussian_scores(np.zeros(3), np.diag([0.4, 0.4, 0.02]) ** 2)
    with pytest.raises(ValueError, match="no valid hypothesis"):
        calibrate_volume(scores, np.zeros_like(scores, bool), ROT, MPP, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="positive definite"):
        calibrate_volume(scores, np.ones_like(scores, bool), ROT, MPP, np.zeros(3), -np.eye(3))
    with pytest.raises(ValueError, match="z_from"):
        CalibrationConfig(z_from="mean")


def test_paper_rotations_work():
    """The model's uneven rotation set: a Gaussian peak at a hypothesis is found there."""
    rot = paper_rotations_deg()
    C = np.diag([0.4, 0.4, math.radians(0.8)]) ** 2
    mu = np.array([0.0, 0.0, math.radians(rot[12])])
    out = calibrate_volume(gaussian_scores(mu, C, rot), np.ones((21, 2 * D + 1, 2 * D + 1), bool), rot,
                           MPP, np.zeros(3), np.diag([3.0, 3.0, 0.05]) ** 2, PAPER)  # fmt: skip
    assert abs(out.xy_yaw[2] - mu[2]) < math.radians(0.2) and np.linalg.norm(out.xy_yaw[:2]) < 0.1


def test_calibration_quality_on_true_covariances():
    """Errors drawn from their own covariances: 39 / 86 / 99 % inside 1 / 2 / 3 sigma, NEES mean 3; twice the
    errors read as overconfident."""
    rng = np.random.default_rng(0)
    n = 4000
    A = rng.normal(size=(n, 3, 3)) * [0.5, 0.5, 0.02]
    covs = A @ A.transpose(0, 2, 1) + np.eye(3) * 1e-3
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(covs), rng.normal(size=(n, 3)))
    q = calibration_quality(e, covs)
    assert abs(q["inside_1sigma"] - 0.393) < 0.03 and abs(q["inside_2sigma"] - 0.865) < 0.02
    assert abs(q["inside_3sigma"] - 0.989) < 0.01 and abs(q["nees_mean"] - 3.0) < 0.2
    over = calibration_quality(2 * e, covs)
    assert over["inside_1sigma"] < 0.2 and over["nees_mean"] > 10
