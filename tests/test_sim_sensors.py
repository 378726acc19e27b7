"""Rig, camera rays and lidar beam pattern of the simulator; lidar and camera renders against the world."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.sim.rig import BODY_HEIGHT_M, RigConfig, build_rig, kitti360_rig
from geoloc.sim.sensors import LidarConfig, lidar_beam_directions


def _pixel_grid(width_px: int, height_px: int) -> np.ndarray:
    v, u = np.mgrid[0:height_px, 0:width_px]
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)


@pytest.mark.parametrize("name", ["cam_0", "cam_2", "cam_3"])
def test_unproject_inverts_project(name):
    cam = kitti360_rig().camera(name)
    intr = cam.intrinsics
    uv = _pixel_grid(intr.width_px, intr.height_px) + 0.25
    rays, valid = intr.unproject(uv)
    assert valid.mean() > 0.5
    np.testing.assert_allclose(np.linalg.norm(rays[valid], axis=1), 1.0, atol=1e-12)
    uv_back, front = intr.project(rays[valid] * 7.0)
    assert front.all()
    np.testing.assert_allclose(uv_back, uv[valid], atol=1e-6)


def test_fisheye_sees_a_hemisphere_and_only_inside_its_lens_circle():
    intr = kitti360_rig().camera("cam_2").intrinsics
    rays, valid = intr.unproject(_pixel_grid(intr.width_px, intr.height_px))
    angle_deg = np.rad2deg(np.arccos(np.clip(rays[valid, 2], -1, 1)))
    assert angle_deg.max() > 85.0  # close to 180 degrees across
    corner_rays, corner_valid = intr.unproject(np.array([[0.0, 0.0], [intr.width_px - 1.0, 0.0]]))
    assert not corner_valid.any() and np.isnan(corner_rays).all()


def test_kitti360_rig_geometry():
    rig = kitti360_rig()
    assert [c.name for c in rig.cameras] == ["cam_0", "cam_1", "cam_2", "cam_3"]
    for cam in rig.cameras:
        R = cam.T_body_cam[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert 1.0 < cam.T_body_cam[2, 3] + BODY_HEIGHT_M < 2.2  # on the car, above the road
    fwd = {c.name: c.T_body_cam[:3, 2] for c in rig.cameras}
    assert fwd["cam_0"][0] > 0.99 and fwd["cam_2"][1] > 0.99 and fwd["cam_3"][1] < -0.99
    # cam_1 is the right camera of the stereo pair, 0.6 m away; image "down" is world down for all cameras
    assert rig.camera("cam_1").T_body_cam[1, 3] - rig.camera("cam_0").T_body_cam[1, 3] == pytest.approx(-0.6)
    for cam in rig.cameras:
        assert cam.T_body_cam[2, 1] < -0.99


def test_ring_rig_covers_360_degrees():
    rig = build_rig(RigConfig(kind="ring", ring_cameras=5, perspective_width_px=64, perspective_height_px=32))
    yaws = sorted(np.arctan2(c.T_body_cam[1, 2], c.T_body_cam[0, 2]) for c in rig.cameras)
    gaps = np.diff(np.r_[yaws, yaws[0] + 2 * np.pi])
    np.testing.assert_allclose(gaps, 2 * np.pi / 5, atol=1e-9)
    with pytest.raises(ValueError, match="rig.kind"):
        build_rig(RigConfig(kind="bus"))


def test_lidar_beam_pattern_is_hdl64_like():
    cfg = LidarConfig(n_azimuth=360)
    dirs, dt_s = lidar_beam_directions(cfg)
    assert dirs.shape == (360 * 64, 3)
    elev_deg = np.rad2deg(np.arcsin(dirs[:64, 2]))
    np.testing.assert_allclose([elev_deg.max(), elev_deg.min()], [2.0, -24.8], atol=1e-9)
    az = np.arctan2(dirs[::64, 1], dirs[::64, 0])
    assert np.all(np.diff(np.unwrap(az)) < 0)  # clockwise seen from above
    # the forward-facing column fires at the frame time, the sweep spans one period
    forward = np.argmax(dirs[::64, 0])
    assert abs(dt_s[forward]) <= cfg.sweep_period_s / 360
    assert dt_s.max() - dt_s.min() == pytest.approx(cfg.sweep_period_s, rel=0.01)
