"""Calibration of score volumes (geoloc.calibration, paper III-F): the transform is homomorphic for Gaussian
scores, turns with the prior's heading, keeps R positive definite, rejects by its three heuristics, and the
quality figures read true on errors drawn from the covariances they are checked against."""

from __future__ import annotations

import math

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


def test_homomorphic_for_gaussian_scores():
    """(S + 1) ~ N(mu, C), prior N(0, P): R == C to within the grid's resolution, z is the Gaussian posterior's
    mean (map) or mu itself (map_unbiased), whatever the prior's heading."""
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
        for z_from in ("map", "map_unbiased"):
            cfg = CalibrationConfig(z_from=z_from)
            out = calibrate_volume(scores, valid, ROT, MPP, prior, P_world, cfg)
            R_crop = J.T @ out.cov @ J
            grid = np.diag([MPP**2 / 12, MPP**2 / 12, math.radians(0.5) ** 2 / 12])
            np.testing.assert_allclose(
                R_crop, C + grid, rtol=0.08, atol=2e-3 * np.sqrt(np.outer(np.diag(C), np.diag(C))).max()
            )
            post = np.linalg.inv(np.linalg.inv(C) + np.linalg.inv(P_crop))
            expect = post @ np.linalg.solve(C, mu) if z_from == "map" else mu
            z_crop = out.xy_yaw - prior
            z_crop[:2] = J[:2, :2].T @ z_crop[:2]
            np.testing.assert_allclose(z_crop[:2], expect[:2], atol=0.12)
            assert abs(z_crop[2] - expect[2]) < math.radians(0.15)
            assert out.accepted, out.reason


def test_prior_picks_the_mode_and_R_stays_positive_definite():
    """Two equal peaks, 10 m apart along the road: the one near the prior wins; R is positive definite and no
    smaller than the grid resolves even for a one-hypothesis spike."""
    C = np.diag([0.4, 0.4, math.radians(1.0)]) ** 2
    near = np.array([1.0, 0.5, 0.0])
    far = np.array([-9.0, 0.5, 0.0])
    scores = np.maximum(gaussian_scores(near, C), gaussian_scores(far, C))
    valid = np.ones_like(scores, bool)
    prior_cov = np.diag([2.0, 2.0, math.radians(2.0)]) ** 2
    out = calibrate_volume(scores, valid, ROT, MPP, np.zeros(3), prior_cov)
    np.testing.assert_allclose(out.xy_yaw[:2], near[:2], atol=0.15)
    spike = np.full_like(scores, -1.0)
    spike[16, D, D] = 1.0
    out = calibrate_volume(spike, valid, ROT, MPP, np.zeros(3), prior_cov)
    floor = np.array([MPP**2, MPP**2, math.radians(0.5) ** 2]) / 12  # the finest spacing of ROT: 0.5 deg
    scaled = out.cov / np.sqrt(np.outer(floor, floor))
    assert np.linalg.eigvalsh(scaled).min() >= 0.999 and np.all(np.isfinite(out.cov))


def test_rejection_heuristics():
    """Each of the three rules rejects on its own and names itself; a clear registration passes."""
    C = np.diag([0.4, 0.4, math.radians(1.0)]) ** 2
    prior_cov = np.diag([3.0, 3.0, math.radians(3.0)]) ** 2
    good = gaussian_scores(np.array([0.5, 0.2, 0.0]), C)
    valid = np.ones_like(good, bool)
    assert calibrate_volume(good, valid, ROT, MPP, np.zeros(3), prior_cov).accepted
    # ambiguous: a ridge along the road (forward), flat over 20 m
    ridge = gaussian_scores(np.zeros(3), np.diag([1e4, 0.16, math.radians(1.0) ** 2]))
    out = calibrate_volume(ridge, valid, ROT, MPP, np.zeros(3), np.diag([30.0, 30.0, 0.1]) ** 2)
    assert not out.accepted and "ambiguous" in out.reason
    # low score: the same peak scaled down to S <= -0.5
    low = (good + 1.0) * 0.25 - 1.0
    out = calibrate_volume(low, valid, ROT, MPP, np.zeros(3), prior_cov, CalibrationConfig(min_score=0.0))
    assert not out.accepted and "low score" in out.reason
    # far from a tight prior: a sharp likelihood (gamma 50, background S = 0) peaking 10 m from a 1.5 m prior
    far = 0.5 * (gaussian_scores(np.array([10.0, 0.0, 0.0]), C) + 1.0)
    tight = np.diag([1.5, 1.5, math.radians(2.0)]) ** 2
    out = calibrate_volume(far, valid, ROT, MPP, np.zeros(3), tight, CalibrationConfig(sharpness=50.0))
    assert abs(out.xy_yaw[0] - 10.0) < 0.2
    assert not out.accepted and "far from the prior" in out.reason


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
                           MPP, np.zeros(3), np.diag([3.0, 3.0, 0.05]) ** 2)  # fmt: skip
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
