"""Whole simulated drives: KITTI-360 files read back by the ordinary reader, determinism, resuming, markings seen
by camera and aerial image alike, and the IMU against the ground truth (noise-free and with default noise)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from imu_drift import drift_is_consistent, drift_ratio, scaled_noise, strapdown_drift_cov

from geoloc.aerial.tiles import TileSource
from geoloc.geo import LocalFrame
from geoloc.geometry import inv_T, transform_points, yaw_of_R
from geoloc.io.images import read_image
from geoloc.io.kitti360 import read_kitti360_drive
from geoloc.sim.drive import load_simulation_config, plan_drive, simulate_drive
from geoloc.sim.imu import ImuNoiseConfig, integrate_imu, simulate_imu
from geoloc.sim.town import GroundClass, generate_town, load_town_config
from runners.cli import main as cli_main

SEQ = "2013_05_28_drive_0000_sync"
TINY = [
    "seed=11",
    "style=urban",
    "duration_s=3",
    "render_every=10",
    "write_depth=true",
    "town_overrides=[size_m=300]",
    "rig.perspective_width_px=320",
    "rig.perspective_height_px=96",
    "rig.fisheye_size_px=128",
    "sensors.lidar.n_azimuth=256",
    "aerial.margin_m=30",
    "aerial.supersample=1",
    "aerial.zoom=20",
]


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cfg = load_simulation_config("sim/default.yaml", TINY)
    root = tmp_path_factory.mktemp("tiny")
    result = simulate_drive(root, cfg, progress=False)
    return cfg, root, result


def test_reader_reads_the_simulated_drive_with_no_special_case(tiny):
    cfg, root, result = tiny
    drive = read_kitti360_drive(root, SEQ)
    assert [f.index for f in drive.frames] == list(result.rendered_frames) == [0, 10, 20, 30]
    assert len(drive.ground_truth) == result.n_frames == 31
    assert len(drive.imu) == 301
    np.testing.assert_allclose(np.diff(drive.imu.t_s), 0.01, atol=1e-6)
    assert drive.frames[0].t_s == pytest.approx(cfg.start_unix_s)
    # the calibration read back is the simulated rig
    from geoloc.sim.rig import build_rig

    rig = build_rig(cfg.rig)
    for cam in rig.cameras:
        got = drive.rig.camera(cam.name)
        np.testing.assert_allclose(got.T_body_cam, cam.T_body_cam, atol=1e-9)
        assert got.intrinsics == cam.intrinsics
    np.testing.assert_allclose(drive.rig.T_body_lidar, rig.T_body_lidar, atol=1e-9)
    # ground truth: the same motion, in the reader's world frame (anchored at the first OXTS record)
    town_frame, read_frame = LocalFrame(result.town.anchor), LocalFrame(drive.anchor)
    t_rel = drive.ground_truth.t_s - cfg.start_unix_s
    truth = result.motion.at(t_rel)
    lat, lon = town_frame.to_geo(truth.position_world_m[:, 0], truth.position_world_m[:, 1])
    x, y = read_frame.to_local(lat, lon)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, 0, 3], x, atol=0.01)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, 1, 3], y, atol=0.01)
    # sensor files of every frame, at the rig's resolutions
    frame = drive.frames[1]
    assert not frame.missing
    for cam in rig.cameras:
        img = frame.load_image(cam.name)
        assert img.shape == (cam.intrinsics.height_px, cam.intrinsics.width_px, 3)
    scan = frame.load_scan()
    assert len(scan.points_lidar) > 5000
    depth = read_image(root / "data_2d_depth" / SEQ / "image_00" / "0000000010.png")
    assert depth.dtype == np.uint16 and depth.max() > 0
    town = json.loads((root / "town.json").read_text())
    assert town["seed"] == 11 and town["style"] == "urban" and town["anchor"]["lat_deg"] == pytest.approx(49.0)
    assert town["generator_version"] and town["simulator_version"]
    preview = read_image(root / "preview.png")
    assert preview.ndim == 3 and preview.shape[0] > 400 and preview.shape[1] > 800


@pytest.mark.slow
def test_same_config_same_bytes_and_resume(tiny, tmp_path):
    cfg, root, _ = tiny
    expected = _tree_bytes(root)
    again = tmp_path / "again"
    # the second run through the command line: its flags and overrides make the same config
    flags = {"seed": "--seed", "style": "--style", "duration_s": "--duration-s"}
    argv = ["simulate", "--out", str(again), "--no-progress"]
    for item in TINY:
        key, value = item.split("=", 1)
        argv += [flags[key], value] if key in flags else [item]
    assert cli_main(argv) == 0
    got = _tree_bytes(again)
    assert sorted(got) == sorted(expected)
    assert [k for k in expected if got[k] != expected[k]] == []
    # an interrupted run: frame 20 lost; the rerun renders it alone and writes the same bytes
    lost = again / "data_2d_raw" / SEQ / "image_02" / "data_rgb" / "0000000020.png"
    lost.unlink()
    (again / "preview.png").unlink()
    result = simulate_drive(again, cfg, progress=False)
    assert result.skipped_frames == (0, 10, 30)
    assert _tree_bytes(again) == expected
    # another config into the same folder is refused
    other = load_simulation_config("sim/default.yaml", [*TINY, "seed=12"])
    with pytest.raises(ValueError, match="another config"):
        simulate_drive(again, other, progress=False)


def _marking_points(town, spacing_m=0.25):
    """Points on the centre lines of the road markings, with the unit direction across each and its width."""
    pts, across, width = [], [], []
    for g in town.ground:
        if g.cls != GroundClass.MARKING:
            continue
        p = g.points_m
        for a, b in zip(p[:-1], p[1:], strict=True):
            d = b - a
            n = max(int(np.linalg.norm(d) / spacing_m), 1)
            t = (np.arange(n) + 0.5)[:, None] / n
            pts.append(a + t * d)
            nrm = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            across.append(np.repeat(nrm[None], n, axis=0))
            width.append(np.full(n, g.width_m))
    return np.vstack(pts), np.vstack(across), np.concatenate(width)


def test_a_road_marking_shows_in_camera_and_aerial_image_where_geometry_says(tiny):
    cfg, root, result = tiny
    town = result.town
    drive = read_kitti360_drive(root, SEQ)
    frame = LocalFrame(town.anchor)
    tiles = TileSource(root / "aerial")
    mpp = 0.05
    xy, across, width = _marking_points(town)
    off = (0.5 * width + 0.45)[:, None] * across  # plain asphalt beside the marking, either side
    cam = drive.rig.camera("cam_0")
    seen = 0
    for f in drive.frames:
        T_wb = result.motion.at([f.t_s - cfg.start_unix_s]).T_world_body[0]
        T_cw = inv_T(T_wb @ cam.T_body_cam)
        img = f.load_image("cam_0").astype(float).mean(axis=2)
        depth = read_image(root / "data_2d_depth" / SEQ / "image_00" / f"{f.index:010d}.png") / 256.0

        def look(points_xy, T_cw=T_cw, img=img, depth=depth):
            p = transform_points(T_cw, np.column_stack([points_xy, np.zeros(len(points_xy))]))
            uv, ok = cam.intrinsics.project(p)
            u, v = np.clip(np.round(uv).astype(int), 0, [img.shape[1] - 1, img.shape[0] - 1]).T
            ok &= (p[:, 2] > 3.0) & (p[:, 2] < 12.0)
            ok &= np.abs(depth[v, u] - p[:, 2]) < 0.05 * p[:, 2]  # nothing in front of it
            return ok, img[v, u]

        ok_m, on = look(xy)
        ok_a, side_a = look(xy + off)
        ok_b, side_b = look(xy - off)
        ok = ok_m & ok_a & ok_b
        if ok.sum() < 20:
            continue
        seen += 1
        beside = np.minimum(side_a, side_b)[ok]
        # camera: the marking is brighter than the asphalt right beside it
        assert np.median(on[ok] - beside) > 40, f"frame {f.index}"
        # aerial image (another epoch, cars and trees may cover some): the same places are brighter too
        sel = np.flatnonzero(ok)
        contrast = []
        for i in sel[:: max(len(sel) // 40, 1)]:
            c = tiles.crop_local(frame, float(xy[i, 0]), float(xy[i, 1]), 0.0, mpp, 41)
            img_a = c.image.astype(float).mean(axis=2)
            uv_side = c.en_to_uv(np.stack([off[i], -off[i]]))
            side_vals = [img_a[int(round(v)), int(round(u))] for u, v in uv_side]
            contrast.append(img_a[20, 20] - min(side_vals))
        assert np.median(contrast) > 30, f"frame {f.index}"
    assert seen >= 1


def test_oxts_carries_the_noisy_imu_and_reads_from_either_kitti360_folder(tmp_path):
    """OXTS's accelerations and rates are the IMU's own (noisy) readings at the frame times, and the reader finds
    the OXTS folder where the devkit reads it (data_poses/<seq>/oxts) as well as in the download's layout."""
    cfg = load_simulation_config(
        "sim/default.yaml",
        ["seed=5", "duration_s=8", "render_every=1000", "aerial.enabled=false", "preview=false",
         "rig.perspective_width_px=64", "rig.perspective_height_px=32", "rig.fisheye_size_px=32",
         "sensors.lidar.n_azimuth=64"],
    )  # fmt: skip
    simulate_drive(tmp_path, cfg, progress=False)
    csv_imu = read_kitti360_drive(tmp_path, SEQ, imu_source="imu_csv").imu
    oxts = read_kitti360_drive(tmp_path, SEQ, imu_source="oxts")
    j = np.searchsorted(csv_imu.t_s, oxts.imu.t_s - 1e-4)
    np.testing.assert_allclose(csv_imu.t_s[j], oxts.imu.t_s, atol=1e-4)
    np.testing.assert_allclose(oxts.imu.accel_mps2, csv_imu.accel_mps2[j], atol=1e-6)
    np.testing.assert_allclose(oxts.imu.gyro_radps, csv_imu.gyro_radps[j], atol=1e-9)
    assert len(oxts.imu.t_s) == len(oxts.ground_truth.t_s)  # 10 Hz
    # the devkit's place: data_poses/<seq>/oxts (the IMU CSV left behind: the IMU is then the OXTS)
    (tmp_path / "data_poses_oxts" / "data_poses" / SEQ / "oxts").rename(tmp_path / "data_poses" / SEQ / "oxts")
    moved = read_kitti360_drive(tmp_path, SEQ, imu_source="auto")
    np.testing.assert_array_equal(moved.ground_truth.T_world_body, oxts.ground_truth.T_world_body)
    np.testing.assert_array_equal(moved.imu.accel_mps2, oxts.imu.accel_mps2)


@pytest.mark.slow
def test_noise_free_imu_integrates_to_the_ground_truth_after_60_s(tmp_path):
    """End to end through the files: imu.csv and OXTS ground truth read back by the KITTI-360 reader."""
    cfg = load_simulation_config(
        "sim/default.yaml",
        ["seed=4", "duration_s=60", "render_every=1000", "aerial.enabled=false", "preview=false",
         "rig.perspective_width_px=64", "rig.perspective_height_px=32", "rig.fisheye_size_px=32",
         "sensors.lidar.n_azimuth=64", "imu.accel_noise_density_mps2_rthz=0", "imu.gyro_noise_density_radps_rthz=0",
         "imu.accel_bias_rw_mps2_rts=0", "imu.gyro_bias_rw_radps_rts=0", "imu.accel_bias_sigma_mps2=0",
         "imu.gyro_bias_sigma_radps=0"],
    )  # fmt: skip
    simulate_drive(tmp_path, cfg, progress=False)
    drive = read_kitti360_drive(tmp_path, SEQ)
    gt = drive.ground_truth
    assert gt.t_s[0] == drive.imu.t_s[0]
    driven = np.sum(np.linalg.norm(np.diff(gt.T_world_body[:, :3, 3], axis=0), axis=1))
    heading = np.unwrap(yaw_of_R(gt.T_world_body[:, :3, :3]))
    assert driven > 200.0 and np.ptp(heading) > np.pi / 3  # a real drive through the town, with turns
    T_wi0 = gt.T_world_body[0] @ drive.rig.T_body_imu
    strap = integrate_imu(drive.imu, T_wi0, np.zeros(3))  # the drive starts at rest
    k = np.searchsorted(drive.imu.t_s, gt.t_s)
    err = np.linalg.norm(strap.position_world_m[k] - gt.T_world_body[:, :3, 3], axis=1)
    assert err[-1] < 0.5
    assert err.max() < 0.5


@pytest.fixture(scope="module")
def town_drive_5_min():
    cfg = load_simulation_config("sim/default.yaml", ["seed=21", "duration_s=300", "town_overrides=[size_m=800]"])
    town = generate_town(cfg.seed, load_town_config(cfg.style, cfg.town_overrides))
    return plan_drive(town, cfg)[1]


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1.0, 10.0, 0.1])
def test_imu_dead_reckoning_with_default_noise_drifts_hundreds_of_metres_in_5_minutes(town_drive_5_min, scale):
    """IMU-only dead reckoning through the town drifts as the noise figures predict; 10x more or less is caught.

    The paper saw over 300 m after 5 minutes. With the KITTI figures read as continuous-time densities
    (geoloc.sim.imu), the gyroscope's angle random walk and bias tilt the integrated gravity: the linear error
    propagation of tests/imu_drift.py along this drive predicts sigma ~770 m per horizontal axis (less than on a
    random road: the body-fixed gyro bias averages out over the town's turns). The three seeds' drifts must be
    within a factor 3 of it (RMS Mahalanobis per axis, measured 1.20); a unit slip (10x: 12.0, 0.1x: 0.12) or a
    missing gravity term falls outside.
    """
    motion = town_drive_5_min
    noise = ImuNoiseConfig()
    cov = strapdown_drift_cov(motion, noise)[:2, :2]
    assert 300.0 < np.sqrt(cov[0, 0]) < 2000.0  # hundreds of metres
    T_wi0 = motion.T_world_body[0]
    errors = []
    for seed in range(3):
        imu = simulate_imu(motion, np.eye(4), scaled_noise(noise, scale), np.random.default_rng(seed))
        strap = integrate_imu(imu, T_wi0, motion.velocity_world_mps[0])
        errors.append(strap.position_world_m[-1, :2] - motion.position_world_m[-1, :2])
    assert drift_is_consistent(np.array(errors), cov) == (scale == 1.0), (scale, drift_ratio(np.array(errors), cov))
