"""FFT matching (paper III-C): equal to direct correlation, the right answer on a hand-built case, the mapping from
a hypothesis to a world pose, peak refinement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geoloc.aerial.crop import AerialCrop
from geoloc.geo import yaw_rad_to_bearing_deg
from geoloc.model.grid import splat_rotations
from geoloc.model.matching import (
    correlate,
    correlate_direct,
    crop_to_world,
    fft_size,
    hypothesis_poses,
    paper_rotations_deg,
)
from geoloc.model.registration import _parabola_vertex, peak_pose_crop


def _random_maps(B, c, A, G, R, seed=0, p_aerial=0.9, p_grid=0.4):
    g = torch.Generator().manual_seed(seed)
    a = torch.nn.functional.normalize(torch.randn(B, c, A, A, generator=g, dtype=torch.float64), dim=1)
    va = torch.rand(B, A, A, generator=g) < p_aerial
    m = torch.nn.functional.normalize(torch.randn(B, R, c, G, G, generator=g, dtype=torch.float64), dim=2)
    vm = torch.rand(B, R, G, G, generator=g) < p_grid
    return a, va, m, vm


@pytest.mark.parametrize("A,G,D", [(30, 16, 7), (24, 24, 5), (20, 28, 6), (40, 16, 12)])
def test_fft_equals_direct_correlation(A, G, D):
    """Scores, overlaps and validity of the FFT path equal explicit shifting, for aerial larger, equal to and
    smaller than the grid, and searches that reach past the aerial border (where wrap-around would show)."""
    a, va, m, vm = _random_maps(2, 3, A, G, 4, seed=A + G + D)
    rot = np.arange(4.0)
    fft = correlate(a, va, m, vm, rot, 0.5, D, alpha=0.3)
    direct = correlate_direct(a, va, m, vm, rot, 0.5, D, alpha=0.3)
    assert fft.scores.shape == (2, 4, 2 * D + 1, 2 * D + 1)
    assert torch.equal(fft.valid, direct.valid)
    if A < G + 2 * D:  # the search leaves the aerial map: partial overlaps, where wrap-around would show
        assert float(fft.overlap.min()) < 1.0
    assert torch.allclose(fft.overlap, direct.overlap, atol=1e-9)
    assert torch.allclose(fft.scores, direct.scores, atol=1e-9)


def test_fft_size_is_smooth_and_large_enough():
    for A, G, D in [(176, 128, 24), (176, 128, 70), (512, 512, 40), (31, 17, 3)]:
        n = fft_size(A, G, D)
        assert n >= (A + G) / 2 + D
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        assert m == 1


def test_paper_rotations():
    rot = paper_rotations_deg()
    assert len(rot) == 21 and rot[0] == -8.0 and rot[-1] == 8.0 and 0.0 in rot
    np.testing.assert_allclose(rot, -rot[::-1])
    steps = np.diff(rot[10:])
    assert np.all(np.diff(steps) > 0), "denser near 0"


def test_gradient_flows_through_matching():
    a, va, m, vm = _random_maps(1, 3, 20, 12, 2)
    a.requires_grad_(True)
    m.requires_grad_(True)
    vol = correlate(a, va, m, vm, np.zeros(2), 0.5, 4, 0.3)
    vol.scores[vol.valid].sum().backward()
    assert a.grad.abs().sum() > 0 and m.grad.abs().sum() > 0


def test_hand_built_case_finds_the_true_pose():
    """Ground points carry the aerial feature of the pixel they fall on under a known hypothesis; matching must
    return that hypothesis with S = 1, and its pose must agree with the aerial crop's own pixel geometry."""
    mpp, A, G, D = 0.5, 48, 32, 6
    rot = paper_rotations_deg(7, 6.0)
    r_true, dv, du = 5, 2, -3
    gen = torch.Generator().manual_seed(3)
    fa = torch.nn.functional.avg_pool2d(torch.randn(1, 4, A + 4, A + 4, generator=gen, dtype=torch.float64), 5, 1)
    fa = torch.nn.functional.normalize(fa, dim=1)  # smooth, so wrong hypotheses score high but below 1
    rng = np.random.default_rng(0)
    reach = G / 2 * mpp * 0.95
    xy = rng.uniform(-reach, reach, size=(4000, 2))
    th = math.radians(rot[r_true])
    xr = math.cos(th) * xy[:, 0] - math.sin(th) * xy[:, 1]
    yr = math.sin(th) * xy[:, 0] + math.cos(th) * xy[:, 1]
    cA = (A - 1) / 2
    ua = np.floor(cA + du - yr / mpp + 0.5).astype(int)
    va_ = np.floor(cA + dv - xr / mpp + 0.5).astype(int)
    feats = fa[0][:, va_, ua].T  # (N, c)
    grid, gvalid = splat_rotations(torch.from_numpy(xy), feats, rot, G, mpp)
    vol = correlate(fa, torch.ones(1, A, A, dtype=torch.bool), grid[None], gvalid[None], rot, mpp, D, alpha=0.6)
    s = vol.scores[0].masked_fill(~vol.valid[0], -2)
    best = np.unravel_index(int(s.argmax()), s.shape)
    assert best == (r_true, dv + D, du + D)
    assert float(s.max()) == pytest.approx(1.0, abs=1e-9)
    assert float(torch.topk(s.flatten(), 2).values[1]) < 0.999

    # the hypothesis's pose in the world frame, against the crop's own uv -> east/north mapping
    prior = np.array([120.0, -40.0, 0.7])
    pose_crop = hypothesis_poses(rot, D, mpp)[best]
    world = crop_to_world(prior, pose_crop)
    crop = AerialCrop(np.zeros((A, A, 3), np.uint8), np.ones((A, A), bool), mpp, 49.0, 8.4,
                      float(yaw_rad_to_bearing_deg(prior[2])))  # fmt: skip
    en = crop.uv_to_en(np.array([[cA + du, cA + dv]]))[0]
    np.testing.assert_allclose(world[:2], prior[:2] + en, atol=1e-9)
    assert world[2] == pytest.approx(prior[2] + math.radians(rot[r_true]))


def test_parabola_vertex_uneven_spacing():
    x = np.array([-1.3, 0.2, 2.0])
    y = -((x - 0.5) ** 2) + 3.0
    assert _parabola_vertex(x, y) == pytest.approx(0.5)
    assert _parabola_vertex(x, np.array([1.0, 0.0, 1.0])) == 0.2  # not concave: the middle


def test_peak_refinement_recovers_sub_pixel_peak():
    """A concave quadratic score volume with its peak between hypotheses: the refined pose is the true peak."""
    D, mpp = 5, 0.5
    rot = paper_rotations_deg(9, 6.0)
    dv0, du0, yaw0 = 1.3, -2.2, 1.1
    d = np.arange(-D, D + 1.0)
    s = (
        0.9
        - 0.01 * (d[None, :, None] - dv0) ** 2
        - 0.01 * (d[None, None, :] - du0) ** 2
        - 0.002 * (rot[:, None, None] - yaw0) ** 2
    )
    pose, score, _ = peak_pose_crop(s, np.ones_like(s, bool), rot, mpp)
    np.testing.assert_allclose(pose, [-dv0 * mpp, -du0 * mpp, math.radians(yaw0)], atol=1e-9)
    assert score == pytest.approx(s.max())
