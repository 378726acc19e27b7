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


# ---------------------------------------------------------------- against a world

from dataclasses import replace  # noqa: E402

from geoloc.geometry import inv_T, transform_points  # noqa: E402
from geoloc.sim.motion import motion_along_path  # noqa: E402
from geoloc.sim.route import plan_route  # noqa: E402
from geoloc.sim.sensors import CameraConfig, CameraResponse, SensorConfig, SensorSimulator  # noqa: E402
from geoloc.sim.town import generate_town, load_town_config  # noqa: E402
from geoloc.sim.world import Material, World  # noqa: E402

SMALL_RIG = RigConfig(perspective_width_px=352, perspective_height_px=94, fisheye_size_px=160)


@pytest.fixture(scope="module")
def scene():
    town = generate_town(5, load_town_config("urban", ["size_m=300"]))
    world = World.from_town(town, epoch="drive", seed=5)
    route = plan_route(town.roads, 300.0, np.random.default_rng(0))
    height = lambda x, y: np.full(np.shape(x), BODY_HEIGHT_M)  # noqa: E731
    motion = motion_along_path(route.path_xy_m, None, np.random.default_rng(1), 100.0, 0.0, (), height)
    k = int(np.argmax(motion.speed_mps))  # a moment at speed
    return world, motion, k


def _sim(world, lidar=None, camera=None):
    cfg = SensorConfig()
    cfg = replace(cfg, lidar=lidar or replace(cfg.lidar, n_azimuth=512), camera=camera or cfg.camera)
    return SensorSimulator(world, build_rig(SMALL_RIG), cfg)


def test_lidar_points_lie_on_the_worlds_surfaces(scene):
    world, motion, k = scene
    sigma = 0.02
    sim = _sim(world, LidarConfig(n_azimuth=512, range_sigma_m=sigma, motion_in_sweep=False))
    T_wb, t = motion.T_world_body[k], float(motion.t_s[k])
    scan = sim.simulate_lidar(T_wb, t, np.random.default_rng(2))
    assert 10_000 < len(scan.points_lidar) < 512 * 64
    T_wl = T_wb @ sim.rig.T_body_lidar
    p = transform_points(T_wl, scan.points_lidar.astype(np.float64))
    o = T_wl[:3, 3]
    # independent check 1: ground points sit at the surface height the world reports for their x, y
    top = world.surface_height_m(p[:, :2], include_objects=True)
    ground = world.surface_height_m(p[:, :2]) >= top - 1e-6  # nothing above the ground there
    for dxy in ([0.3, 0], [-0.3, 0], [0, 0.3], [0, -0.3]):  # ... nor next to it (walls, curb faces)
        ground &= np.abs(world.surface_height_m(p[:, :2] + dxy, include_objects=True) - top) < 1e-6
    assert ground.mean() > 0.5
    dz = p[ground, 2] - top[ground]
    assert np.mean(np.abs(dz) < 4 * sigma + 0.02) > 0.97
    # check 2: seen from a point 1 m above the sensor, every point is on the first surface along its ray
    o2 = o + [0.0, 0.0, 1.0]
    d = p - o2
    dist = np.linalg.norm(d, axis=1)
    hits = world.raycast(np.broadcast_to(o2, p.shape), d / dist[:, None], 200.0, t_s=t)
    err = hits.range_m - dist
    assert np.mean(np.abs(err) < 5 * sigma + 0.05) > 0.9  # the rest: seen from o2, something else is in front
    assert np.std(err[np.abs(err) < 0.3]) == pytest.approx(sigma, rel=0.5)


def test_lidar_intensity_dropouts_and_range_limits(scene):
    world, motion, k = scene
    cfg = LidarConfig(n_azimuth=512, dropout_prob=0.1, far_dropout_prob=0.0, motion_in_sweep=False)
    sim = _sim(world, cfg)
    T_wb, t = motion.T_world_body[k], float(motion.t_s[k])
    clean = _sim(world, replace(cfg, dropout_prob=0.0)).simulate_lidar(T_wb, t, np.random.default_rng(3))
    scan = sim.simulate_lidar(T_wb, t, np.random.default_rng(3))
    assert len(scan.points_lidar) / len(clean.points_lidar) == pytest.approx(0.9, abs=0.02)
    r = np.linalg.norm(scan.points_lidar, axis=1)
    assert r.min() >= cfg.min_range_m and r.max() <= cfg.max_range_m + 0.2
    assert 0.0 <= scan.intensity.min() and scan.intensity.max() <= 1.0
    # intensity follows reflectance: markings are brighter than asphalt
    T_wl = T_wb @ sim.rig.T_body_lidar
    p = transform_points(T_wl, scan.points_lidar.astype(np.float64))
    d = (p - T_wl[:3, 3]) / r[:, None]
    mat = world.raycast(np.broadcast_to(T_wl[:3, 3], p.shape), d, 200.0, t_s=t).material
    road, marking = scan.intensity[mat == Material.ROAD], scan.intensity[mat == Material.MARKING]
    assert len(marking) > 20 and np.median(marking) > np.median(road) + 0.2


def test_lidar_motion_within_the_sweep(scene):
    world, motion, k = scene
    cfg = LidarConfig(n_azimuth=256, range_sigma_m=0.0, dropout_prob=0.0, far_dropout_prob=0.0)
    sim = _sim(world, cfg)
    t = float(motion.t_s[k])
    columns = motion.at(t + sim.column_time_offsets_s).T_world_body
    scan = sim.simulate_lidar(motion.T_world_body[k], t, np.random.default_rng(0), columns)
    # each point's firing column: points are in the lidar frame of their own firing time
    az = np.arctan2(scan.points_lidar[:, 1], scan.points_lidar[:, 0])
    col = np.clip(np.floor((np.pi - az) / (2 * np.pi) * cfg.n_azimuth).astype(int), 0, cfg.n_azimuth - 1)
    p_true = np.einsum("nij,nj->ni", (columns @ sim.rig.T_body_lidar)[col, :3, :3], scan.points_lidar)
    p_true += (columns @ sim.rig.T_body_lidar)[col, :3, 3]
    p_frame = transform_points(motion.T_world_body[k] @ sim.rig.T_body_lidar, scan.points_lidar.astype(np.float64))
    top = world.surface_height_m(p_true[:, :2], include_objects=True)
    ground = (world.surface_height_m(p_true[:, :2]) >= top - 1e-6) & (np.abs(p_true[:, 2]) < 0.05)
    assert np.median(np.abs(p_true[ground, 2] - top[ground])) < 0.01
    # de-skewing by the frame pose alone is off by up to half a sweep of travel
    shift = np.linalg.norm(p_true - p_frame, axis=1)
    speed = motion.speed_mps[k]
    assert shift.max() == pytest.approx(0.5 * cfg.sweep_period_s * speed, rel=0.2)


def test_lidar_points_projected_into_cameras_agree_with_rendered_depth(scene):
    world, motion, k = scene
    sim = _sim(world, LidarConfig(n_azimuth=512, range_sigma_m=0.01, dropout_prob=0.0, motion_in_sweep=False))
    T_wb, t = motion.T_world_body[k], float(motion.t_s[k])
    rng = np.random.default_rng(4)
    response = CameraResponse.sample(sim.cfg.camera, rng)
    frame = sim.render_frame(T_wb, t, response, rng)
    p_body = transform_points(sim.rig.T_body_lidar, frame.scan.points_lidar.astype(np.float64))
    for cam in sim.rig.cameras:
        render = frame.cameras[cam.name]
        p_cam = transform_points(inv_T(cam.T_body_cam), p_body)
        uv, valid = cam.intrinsics.project(p_cam)
        assert valid.sum() > 300, cam.name
        z = p_cam[valid, 2]
        # bilinear interpolation of the depth image between the 4 pixel centres around the point
        h, w = render.depth_m.shape
        u0, v0 = np.floor(uv[valid]).astype(int).T
        fu, fv = uv[valid, 0] - u0, uv[valid, 1] - v0
        corner = [
            render.depth_m[np.clip(v0 + dv, 0, h - 1), np.clip(u0 + du, 0, w - 1)] for dv in (0, 1) for du in (0, 1)
        ]
        depth = (1 - fv) * ((1 - fu) * corner[0] + fu * corner[1]) + fv * ((1 - fu) * corner[2] + fu * corner[3])
        depth[np.min(corner, axis=0) == 0] = 0  # next to the sky or the lens circle
        rel = np.abs(depth - z) / z
        # most agree; the rest are hidden from the camera (seen past an edge from the lidar's other viewpoint)
        assert np.median(rel) < 0.005, cam.name
        assert np.mean(rel < 0.02) > 0.85, cam.name


def test_camera_images_sky_fisheye_circle_and_exposure(scene):
    world, motion, k = scene
    sim = _sim(world)
    T_wb, t = motion.T_world_body[k], float(motion.t_s[k])
    cfg = sim.cfg.camera
    response = CameraResponse.sample(cfg, np.random.default_rng(0))
    front = sim.render_camera("cam_0", T_wb, t, response, np.random.default_rng(1))
    assert front.rgb.dtype == np.uint8 and front.rgb.shape == (94, 352, 3)
    sky = front.depth_m == 0
    assert sky[:5].mean() > 0.1 and sky[-5:].mean() < 0.01  # sky above, road below
    blue = front.rgb[sky].astype(float)
    assert np.mean(blue[:, 2] > blue[:, 0]) > 0.9
    fish = sim.render_camera("cam_2", T_wb, t, response, np.random.default_rng(1))
    assert np.all(fish.rgb[0, 0] == 0) and fish.depth_m[0, 0] == 0  # outside the lens circle
    assert fish.rgb[80, 80].sum() > 0
    # the same frame is the same image; exposure varies over time and between drives
    again = sim.render_camera("cam_0", T_wb, t, response, np.random.default_rng(1))
    np.testing.assert_array_equal(front.rgb, again.rgb)
    gains = np.array([response.gain_at(s).mean() for s in np.arange(0.0, 60.0, 1.0)])
    assert gains.std() > 0.01
    other = CameraResponse.sample(cfg, np.random.default_rng(9))
    assert not np.allclose(other.wb_gains, response.wb_gains)
    flat = CameraResponse.sample(CameraConfig(white_balance_sigma=0, exposure_sigma=0, exposure_frame_sigma=0),
                                 np.random.default_rng(0))  # fmt: skip
    np.testing.assert_allclose(flat.gain_at(12.3), 1.0)
