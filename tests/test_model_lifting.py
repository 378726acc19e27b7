"""Lidar lifting and top-down grids (paper III-B): projection into pinhole and MEI cameras, bilinear sampling,
mean pooling over cameras, dropping unseen points; grid cells, rotations and max pooling."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geoloc.geometry import make_T, rot_z
from geoloc.model.grid import grid_cells, splat_rotations
from geoloc.model.lifting import image_area_mask, lift_features, prepare_ground, resized_size
from geoloc.types import Camera, LidarScan, MeiIntrinsics, PinholeIntrinsics, Rig

# camera frame (x right, y down, z forward) of a camera looking along body +x
R_BODY_CAM_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _pinhole_rig(yaws_deg=(0.0,)):
    cams = []
    for i, yaw in enumerate(yaws_deg):
        intr = PinholeIntrinsics(100.0, 100.0, 79.5, 39.5, 160, 80)
        T = make_T(rot_z(math.radians(yaw)) @ R_BODY_CAM_FORWARD, np.array([0.0, 0.0, 1.5]))
        cams.append(Camera(f"cam_{i}", intr, T))
    return Rig(tuple(cams), T_body_lidar=make_T(np.eye(3), np.array([0.0, 0.0, 1.7])), T_body_imu=np.eye(4))


def _prepare(rig, points_lidar, images=None, **kw):
    images = images or {c.name: np.zeros((80, 160, 3), np.uint8) for c in rig.cameras}
    scan = LidarScan(points_lidar, np.ones(len(points_lidar)), 0.0)
    args = dict(reach_m=50.0, target_pixels=160 * 80, voxel_m=0.0, max_points=10**6) | kw
    return prepare_ground(images, scan, rig, **args)


def test_points_behind_or_outside_are_dropped_and_coordinates_are_exact():
    rig = _pinhole_rig()
    pts = np.array([[10.0, 0.0, -0.2], [-10.0, 0.0, -0.2], [10.0, 30.0, -0.2], [5.0, 1.0, 0.3]], np.float32)
    g = _prepare(rig, pts)
    assert g.n_points == 2  # behind the camera and far outside the image are gone
    # a point 10 m ahead at camera height -1.9 + 1.7 ... check against the intrinsics' own projection
    p_body = pts[[0, 3]] + np.array([0.0, 0.0, 1.7])
    p_cam = (p_body - np.array([0.0, 0.0, 1.5])) @ R_BODY_CAM_FORWARD
    uv, ok = rig.cameras[0].intrinsics.project(p_cam)
    assert ok.all()
    expected = (uv + 0.5) / np.array([160, 80]) * 2 - 1
    np.testing.assert_allclose(g.grid_uv[0], expected, atol=1e-5)
    np.testing.assert_allclose(g.xy_body_m, p_body[:, :2], atol=1e-5)


def test_bilinear_sampling_of_a_linear_feature_map_is_exact():
    """Features u and v themselves: sampled values equal the projected pixel coordinates (bilinear is exact on
    linear maps), at any resolution of the feature map."""
    rig = _pinhole_rig()
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(5, 20, 200), rng.uniform(-3, 3, 200), rng.uniform(-1.5, 0.5, 200)].astype(np.float32)
    g = _prepare(rig, pts)
    for w, h in [(160, 80), (80, 40)]:
        s = 160 / w
        uu, vv = np.meshgrid(np.arange(w), np.arange(h))
        fmap = torch.tensor(np.stack([(uu + 0.5) * s - 0.5, (vv + 0.5) * s - 0.5]), dtype=torch.float32)
        feats = lift_features([fmap], torch.from_numpy(g.grid_uv), torch.from_numpy(g.seen)).numpy()
        uv = (g.grid_uv[0] + 1) / 2 * np.array([160, 80]) - 0.5
        inner = (uv[:, 0] > s) & (uv[:, 0] < 159 - s) & (uv[:, 1] > s) & (uv[:, 1] < 79 - s)
        assert inner.sum() > 50
        np.testing.assert_allclose(feats[inner], uv[inner], atol=1e-3)


def test_mean_pooling_over_cameras_that_see_a_point():
    rig = _pinhole_rig((0.0, 30.0))  # two overlapping cameras
    pts = np.array([[10.0, 2.5, -0.5], [10.0, -3.0, -0.5]], np.float32)
    g = _prepare(rig, pts)
    assert g.seen[:, 0].all() and g.seen[:, 1].tolist() == [True, False]
    maps = [torch.full((1, 80, 160), 2.0), torch.full((1, 80, 160), 4.0)]
    feats = lift_features(maps, torch.from_numpy(g.grid_uv), torch.from_numpy(g.seen))
    assert feats[:, 0].tolist() == pytest.approx([3.0, 2.0])


def test_fisheye_lens_circle_is_an_occluding_border():
    mei = MeiIntrinsics(1.2, 0.0, 0.0, 0.0, 0.0, 30.0, 30.0, 49.5, 49.5, 100, 100)  # lens circle r ~ 45 px
    cam = Camera("cam_2", mei, make_T(R_BODY_CAM_FORWARD, np.zeros(3)))
    mask = image_area_mask(cam, (50, 50))
    assert mask[25, 25] and not mask[0, 0]  # the corner is outside the lens circle
    rig = Rig((cam,), np.eye(4), np.eye(4))
    # points seen near the corner direction project inside the image rectangle but outside the lens circle
    pts, corner = [], []
    for az in np.linspace(-1.4, 1.4, 15):
        for el in np.linspace(-1.4, 1.4, 15):
            pts.append([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
    pts = np.array(pts, np.float32) * 10
    g = _prepare(rig, pts, images={"cam_2": np.zeros((100, 100, 3), np.uint8)}, target_pixels=2500)
    uv, ok = mei.project((pts.astype(np.float64)) @ R_BODY_CAM_FORWARD)
    corner = (
        ok & ~mask[np.clip((uv[:, 1] + 0.5) / 2, 0, 49).astype(int), np.clip((uv[:, 0] + 0.5) / 2, 0, 49).astype(int)]
    )
    assert corner.sum() > 0 and g.n_points == int((ok & ~corner).sum())


def test_reach_voxels_and_cap():
    rig = _pinhole_rig()
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(2, 60, 5000), rng.uniform(-2, 2, 5000), rng.uniform(-1.6, -1.5, 5000)].astype(np.float32)
    g_all = _prepare(rig, pts, reach_m=1e6)
    g_near = _prepare(rig, pts, reach_m=20.0)
    assert np.hypot(*g_near.xy_body_m.T).max() <= 20.0 < np.hypot(*g_all.xy_body_m.T).max()
    g_vox = _prepare(rig, pts, reach_m=1e6, voxel_m=1.0)
    keys = np.floor(np.c_[g_vox.xy_body_m, g_vox.z_body_m] / 1.0)
    assert len(np.unique(keys, axis=0)) == g_vox.n_points < g_all.n_points
    assert _prepare(rig, pts, reach_m=1e6, max_points=100).n_points == 100


def test_resized_size_keeps_aspect_and_never_enlarges():
    assert resized_size(704, 188, 31000) == (341, 91)
    assert resized_size(176, 176, 31000) == (176, 176)


def test_grid_cells_and_rotation():
    """Forward is up (-v), left is -u; a counter-clockwise rotation turns forward towards left."""
    G, q = 8, 0.5
    xy = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    cells = grid_cells(xy, torch.tensor([0.0, math.pi / 2], dtype=torch.float64), G, q)
    c = (G - 1) / 2  # 3.5: a point at the origin falls on the cell boundary; 1 m forward: v = 3.5 - 2 -> 2
    v0, u0 = divmod(int(cells[0, 0]), G)
    assert (v0, u0) == (math.floor(c - 2 + 0.5), math.floor(c + 0.5))
    v1, u1 = divmod(int(cells[1, 0]), G)  # turned by 90 deg: forward -> left -> u decreases
    assert (v1, u1) == (math.floor(c + 0.5), math.floor(c - 2 + 0.5))
    far = grid_cells(torch.tensor([[100.0, 0.0]], dtype=torch.float64), torch.zeros(1, dtype=torch.float64), G, q)
    assert int(far[0, 0]) == -1


def test_splat_max_pools_normalises_and_propagates_gradients():
    xy = torch.tensor([[0.1, 0.1], [0.15, 0.12], [2.0, 0.0]])
    f = torch.tensor([[1.0, 0.0], [0.5, 2.0], [0.0, -3.0]], requires_grad=True)
    grid, valid = splat_rotations(xy, f, np.array([0.0]), 8, 0.5)
    assert int(valid.sum()) == 2
    v, u = divmod(int(grid_cells(xy[:1], torch.zeros(1), 8, 0.5)[0, 0]), 8)
    np.testing.assert_allclose(grid[0, :, v, u].detach().numpy(), np.array([1.0, 2.0]) / math.sqrt(5), atol=1e-6)
    v2, u2 = divmod(int(grid_cells(xy[2:], torch.zeros(1), 8, 0.5)[0, 0]), 8)
    np.testing.assert_allclose(grid[0, :, v2, u2].detach().numpy(), [0.0, -1.0], atol=1e-6)
    grid.sum().backward()
    assert f.grad[0, 0] != 0 and f.grad[1, 1] != 0 and f.grad[0, 1] == 0  # max-pooled entries only


@pytest.mark.parametrize("normalize", [True, False])
def test_compiled_splat_equals_the_differentiable_one(normalize):
    """Inference uses a compiled loop, training the autograd scatter: the same cells, maxima and validity."""
    rng = np.random.default_rng(5)
    xy = torch.from_numpy(rng.uniform(-30, 30, (3000, 2)).astype(np.float32))
    xy[:50] = torch.from_numpy((np.round(rng.uniform(-20, 20, (50, 2)) / 0.5) * 0.5 + 0.25).astype(np.float32))
    f = torch.from_numpy(rng.normal(size=(3000, 5)).astype(np.float32))
    rot = np.linspace(-8, 8, 7)
    with torch.no_grad():
        fast, fast_valid = splat_rotations(xy, f, rot, 96, 0.5, normalize)
    slow, slow_valid = splat_rotations(xy, f.clone().requires_grad_(True), rot, 96, 0.5, normalize)
    assert torch.equal(fast_valid, slow_valid) and fast_valid.sum() > 1000
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-6, atol=1e-6)
