"""KITTI-360 reader and writer (geoloc.io.kitti360, geoloc.io.kitti360_write)."""

from __future__ import annotations

import builtins
import io
import logging
import math
import shutil
from pathlib import Path

import cv2
import kitti_fixtures as kf
import numpy as np
import pytest
from test_io_oxts import check_signed_drive, signed_oxts_lines

from geoloc.geo import GeoAnchor
from geoloc.geometry import inv_T, make_T, rpy_to_R, transform_points
from geoloc.io.generic_csv import write_imu_csv
from geoloc.io.kitti360 import (
    KITTI360_WORLD_ANCHOR,
    read_kitti360_drive,
    read_kitti360_poses,
    read_mei_yaml,
)
from geoloc.io.kitti360_write import Kitti360Writer
from geoloc.io.kitti_common import KittiFormatError, format_kitti_timestamp
from geoloc.io.oxts import OXTS_FIELD_NAMES
from geoloc.types import Camera, ImuSamples, LidarScan, MeiIntrinsics, PinholeIntrinsics, Rig

SEQ = kf.SEQ


# ---------------------------------------------------------------- reading the published layout


def test_fixture_rig_in_body_frame(tmp_path):
    rig = read_kitti360_drive(kf.write_kitti360(tmp_path, n=2), SEQ).rig
    assert [c.name for c in rig.cameras] == ["cam_0", "cam_1", "cam_2", "cam_3"]
    np.testing.assert_array_equal(rig.T_body_imu, np.eye(4))
    cam0, cam1, cam2, cam3 = (rig.camera(f"cam_{i}").T_body_cam for i in range(4))
    # body = x forward, y left, z up: the front cameras look forward, image x to the right, 0.65 m up
    assert cam0[0, 2] > 0.99 and cam0[1, 0] < -0.99 and cam0[2, 1] < -0.99
    np.testing.assert_allclose(cam0[:3, 3], [1.55, -0.01, 0.65])
    assert cam1[1, 3] == pytest.approx(-0.60)  # cam_1 is the right camera
    assert cam2[1, 2] == pytest.approx(1.0) and cam3[1, 2] == pytest.approx(-1.0)  # fisheyes: left, right
    assert cam2[2, 3] > 0.7 and cam3[2, 3] > 0.7
    # the Velodyne's axes are the body's (x forward, y left, z up), on the roof
    np.testing.assert_allclose(rig.T_body_lidar[:3, :3], np.eye(3), atol=0.1)
    assert rig.T_body_lidar[2, 3] > 0.5
    intr0 = rig.camera("cam_0").intrinsics
    f, cx, cy = (float(f"{v:e}") for v in (kf.K360_F_PX, kf.K360_CX_PX, kf.K360_CY_PX))  # as %e wrote them
    assert intr0 == PinholeIntrinsics(f, f, cx, cy, *kf.PERSP_SIZE_PX)
    p = kf.K360_MEI["image_03"]
    assert rig.camera("cam_3").intrinsics == MeiIntrinsics(
        p["xi"], p["k1"], p["k2"], p["p1"], p["p2"], p["gamma1"], p["gamma2"], p["u0"], p["v0"], *kf.FISH_SIZE_PX
    )


def test_hand_made_oxts_give_the_documented_axes(tmp_path):
    """Without real data: the KITTI-360 reader's OXTS ground truth and IMU of hand-made records have their signs."""
    root = kf.write_kitti360(tmp_path, n=2, cameras=(), placeholder=True, pose_frames=())
    for i, line in enumerate(signed_oxts_lines()):
        (root / "data_poses_oxts" / "data_poses" / SEQ / "oxts" / "data" / f"{i:010d}.txt").write_text(line)
    body = read_kitti360_drive(root, SEQ, ground_truth="oxts", imu_source="oxts")
    level = read_kitti360_drive(root, SEQ, ground_truth="oxts", imu_source="oxts", oxts_imu_axes="level")
    np.testing.assert_array_equal(body.rig.T_body_imu, np.eye(4))
    check_signed_drive(body.ground_truth.T_world_body, body.imu, level.imu)


def test_lidar_to_rectified_camera_like_kitti360scripts(tmp_path):
    """A Velodyne point lands in rectified camera 0 as R_rect_00 @ inv(T_velo_cam0) @ x (kitti360Scripts)."""
    rig = read_kitti360_drive(kf.write_kitti360(tmp_path, n=1), SEQ).rig
    x_velo = np.random.default_rng(1).uniform(-10, 10, (10, 3))
    expected = transform_points(make_T(kf.K360_R_RECT[0], np.zeros(3)) @ inv_T(kf.K360_T_VELO_CAM0), x_velo)
    got = transform_points(inv_T(rig.camera("cam_0").T_body_cam) @ rig.T_body_lidar, x_velo)
    np.testing.assert_allclose(got, expected, atol=1e-8)


def test_fixture_frames_and_ground_truth(tmp_path):
    drive = read_kitti360_drive(kf.write_kitti360(tmp_path, n=5), SEQ)
    assert drive.name == SEQ and len(drive.frames) == 5
    f = drive.frames[3]
    assert f.t_s == pytest.approx(kf.T0_S + 0.301, abs=1e-6) and f.missing == ()
    np.testing.assert_array_equal(f.load_image("cam_1"), kf.image(3, kf.PERSP_SIZE_PX))
    np.testing.assert_array_equal(f.load_image("cam_2"), kf.image(3, kf.FISH_SIZE_PX))
    np.testing.assert_array_equal(f.load_scan().points_lidar, kf.scan_points(3)[:, :3])
    assert (drive.anchor.lat_deg, drive.anchor.alt_m) == (kf.LAT0_DEG, kf.ALT0_M)
    m = kf.motion(5)
    np.testing.assert_allclose(drive.ground_truth.xy_yaw[:, 0], m.east_m, atol=2e-4)
    np.testing.assert_allclose(drive.ground_truth.xy_yaw[:, 2], m.yaw_rad, atol=1e-12)
    assert len(drive.imu) == 5  # no imu.csv: the 10 Hz OXTS


def test_poses_txt_matches_oxts(tmp_path):
    """poses.txt (KITTI-360's world, made by the devkit's formulas in the fixture) lands on the OXTS poses."""
    root = kf.write_kitti360(tmp_path, n=5)
    oxts = read_kitti360_drive(root, SEQ)
    poses = read_kitti360_poses(root, SEQ, oxts.anchor)
    np.testing.assert_array_equal(poses.frame_index, [0, 2, 4])
    np.testing.assert_allclose(poses.T_world_body, oxts.ground_truth.T_world_body[[0, 2, 4]], atol=1e-6)
    # cam0_to_world: the same, through the rectified camera; its lever arm is in KITTI-360 world units, which
    # differ from the local frame's by the Mercator scale ratio cos(48.98)/cos(49.02) (0.06 %: 1 mm here)
    T_rect0 = np.array([c.T_body_cam for c in oxts.rig.cameras if c.name == "cam_0"])[0]
    np.testing.assert_array_equal(poses.cam0_frame_index, [0, 2, 4])
    np.testing.assert_allclose(poses.T_world_cam0[:, :3, :3], (poses.T_world_body @ T_rect0)[:, :3, :3], atol=1e-8)
    np.testing.assert_allclose(poses.T_world_cam0[:, :3, 3], (poses.T_world_body @ T_rect0)[:, :3, 3], atol=3e-3)
    gt = read_kitti360_drive(root, SEQ, ground_truth="poses").ground_truth
    np.testing.assert_allclose(gt.t_s, [oxts.frames[i].t_s for i in (0, 2, 4)])
    np.testing.assert_allclose(gt.T_world_body, poses.T_world_body)


def test_kitti360_world_anchor_is_the_devkit_origin(tmp_path):
    """A pose at the KITTI-360 world origin is at the devkit's origin latitude/longitude."""
    root = kf.write_kitti360(tmp_path, n=1, pose_frames=())
    (root / "data_poses" / SEQ).mkdir(parents=True)
    (root / "data_poses" / SEQ / "poses.txt").write_text("0 1 0 0 0 0 1 0 0 0 0 1 100\n")
    poses = read_kitti360_poses(root, SEQ, KITTI360_WORLD_ANCHOR)
    np.testing.assert_allclose(poses.T_world_body[0, :3, 3], [0.0, 0.0, 100.0], atol=1e-9)
    np.testing.assert_allclose(poses.T_world_body[0, :3, :3], np.diag([1.0, -1.0, -1.0]))  # pose is FRD


def test_imu_csv_is_preferred(tmp_path):
    root = kf.write_kitti360(tmp_path, n=3)
    t = kf.T0_S + 0.01 * np.arange(30)
    imu = ImuSamples(t, np.tile([0.1, 0.0, 9.8], (30, 1)), np.tile([0.0, 0.0, 0.2], (30, 1)))
    write_imu_csv(root / "data_poses_oxts" / "data_poses" / SEQ / "imu.csv", imu)
    got = read_kitti360_drive(root, SEQ).imu
    np.testing.assert_array_equal(got.t_s, t)
    np.testing.assert_array_equal(got.accel_mps2, imu.accel_mps2)
    from_oxts = read_kitti360_drive(root, SEQ, imu_source="oxts").imu  # one sample per OXTS record
    np.testing.assert_allclose(from_oxts.t_s, kf.motion(3).t_s)
    with pytest.raises(ValueError, match="imu_source must be one of"):
        read_kitti360_drive(root, SEQ, imu_source="gps")


@pytest.mark.slow
def test_opening_10000_frames_reads_no_image_or_scan(tmp_path, monkeypatch):
    root = kf.write_kitti360(tmp_path, n=10_000, cameras=(0,), placeholder=True, pose_frames=())
    opened: list[str] = []

    def watch(original):
        def wrapper(file, *args, **kwargs):
            if str(file).endswith((".png", ".bin")):
                opened.append(str(file))
            return original(file, *args, **kwargs)

        return wrapper

    monkeypatch.setattr(io, "open", watch(io.open))
    monkeypatch.setattr(builtins, "open", watch(builtins.open))
    monkeypatch.setattr(cv2, "imread", watch(cv2.imread))
    drive = read_kitti360_drive(root, SEQ)
    assert len(drive.frames) == 10_000 and opened == []
    # the monitor sees real reads of both kinds (the placeholder image is empty, so it does not decode)
    assert drive.frames[9_999].load_scan().points_lidar.shape == (0, 3)
    with pytest.raises(ValueError, match="cannot decode image"):
        drive.frames[9_998].load_image("cam_0")
    assert opened == [str(drive.frames[9_999].scan_path), str(drive.frames[9_998].image_paths["cam_0"])]


# ---------------------------------------------------------------- missing frames and bad input


def test_missing_frame_and_not_captured(tmp_path):
    root = kf.write_kitti360(tmp_path, n=4, skip={"cam_2": (2,)})
    stamps = root / "data_2d_raw" / SEQ / "image_03" / "timestamps.txt"
    lines = stamps.read_text().splitlines()
    lines[1] = ""  # image_03 did not capture frame 1: not a loss, no warning
    stamps.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match=r"image_02/data_rgb: 1 of 4 cam_2 frame files missing \(frames 2\)") as rec:
        drive = read_kitti360_drive(root, SEQ)
    assert len(rec) == 1
    assert drive.frames[1].missing == ("cam_3",) and drive.frames[2].missing == ("cam_2",)
    assert "cam_3" not in drive.frames[1].image_paths


def test_missing_sequence_or_sensors(tmp_path):
    root = kf.write_kitti360(tmp_path, n=2)
    with pytest.raises(FileNotFoundError, match=rf"'2013_05_28_drive_9999_sync' not found .*\['{SEQ}'\]"):
        read_kitti360_drive(root, "2013_05_28_drive_9999_sync")
    shutil.rmtree(root / "data_2d_raw")
    shutil.rmtree(root / "data_3d_raw")
    with pytest.raises(FileNotFoundError, match="has no sensor folder"):
        read_kitti360_drive(root, SEQ)


@pytest.mark.parametrize(
    ("remove", "match"),
    [
        ("calibration/image_03.yaml", r"calibration/image_03.yaml: file not found"),
        ("calibration/perspective.txt", r"calibration/perspective.txt: file not found"),
        ("calibration/calib_cam_to_velo.txt", r"calibration/calib_cam_to_velo.txt: file not found"),
        ("calibration/calib_cam_to_pose.txt", r"calibration/calib_cam_to_pose.txt: file not found"),
        ("calibration", r"calibration: folder not found"),
        (f"data_poses_oxts/data_poses/{SEQ}/oxts", r"oxts: folder not found"),
        (f"data_poses_oxts/data_poses/{SEQ}/oxts/timestamps.txt", r"oxts/timestamps.txt: file not found"),
        (f"data_2d_raw/{SEQ}/image_01/timestamps.txt", r"image_01/timestamps.txt: file not found"),
    ],
)
def test_missing_file_or_folder(tmp_path, remove, match):
    root = kf.write_kitti360(tmp_path, n=2)
    path = root / remove
    shutil.rmtree(path) if path.is_dir() else path.unlink()
    with pytest.raises(FileNotFoundError, match=match):
        read_kitti360_drive(root, SEQ)


def test_missing_data_folder_or_poses(tmp_path):
    root = kf.write_kitti360(tmp_path, n=2, pose_frames=())
    with pytest.raises(FileNotFoundError, match=r"poses.txt: file not found"):
        read_kitti360_drive(root, SEQ, ground_truth="poses")
    with pytest.raises(ValueError, match="ground_truth must be"):
        read_kitti360_drive(root, SEQ, ground_truth="gps")
    shutil.rmtree(root / "data_3d_raw" / SEQ / "velodyne_points" / "data")
    with pytest.raises(FileNotFoundError, match=r"velodyne_points/data: folder not found"):
        read_kitti360_drive(root, SEQ)


def test_bad_calibration_files(tmp_path):
    root = kf.write_kitti360(tmp_path, n=1)
    cam_to_pose = root / "calibration" / "calib_cam_to_pose.txt"
    lines = cam_to_pose.read_text().splitlines()
    cam_to_pose.write_text("\n".join([lines[0], lines[1] + " 0.5", *lines[2:]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{cam_to_pose}:2: image_01: expected 12 values"):
        read_kitti360_drive(root, SEQ)
    cam_to_pose.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(KeyError, match="no entry 'image_00'"):
        read_kitti360_drive(root, SEQ)
    cam_to_pose.write_text("\n".join(lines) + "\n")
    velo = root / "calibration" / "calib_cam_to_velo.txt"
    velo.write_text(velo.read_text().replace(velo.read_text().split()[3], "nan", 1))
    with pytest.raises(KittiFormatError, match=rf"{velo}:1: value 4 is 'nan'"):
        read_kitti360_drive(root, SEQ)


# KITTI-360's own fisheye calibrations (calibration/image_02.yaml, image_03.yaml), full precision
K360_PUBLISHED_MEI = {
    "image_02": dict(
        xi=2.2134047507854890e00, k1=1.6798235660113681e-02, k2=1.6548773243373522e00,
        p1=4.2223943394772046e-04, p2=4.2462134260997584e-04, gamma1=1.3363220825849971e03,
        gamma2=1.3357883350012958e03, u0=7.1694323510126321e02, v0=7.0576498308221585e02,
    ),
    "image_03": dict(
        xi=2.5535139132482758e00, k1=4.9370396274089505e-02, k2=4.5068455478645308e00,
        p1=1.3477698472982495e-03, p2=-7.0340482615055284e-04, gamma1=1.4854388981875156e03,
        gamma2=1.4849477411748708e03, u0=6.9888316784030962e02, v0=6.9814541887723055e02,
    ),
}  # fmt: skip


def _mei_pixel(c: dict, X: float, Y: float, Z: float, tangential: bool = True) -> tuple[float, float]:
    """One pixel of the unified model (Mei and Rives, ICRA 2007), written out scalar by scalar."""
    norm = math.sqrt(X * X + Y * Y + Z * Z)
    xs, ys, zs = X / norm, Y / norm, Z / norm  # onto the unit sphere
    mx, my = xs / (zs + c["xi"]), ys / (zs + c["xi"])  # from the point xi above the centre onto z = 1
    rho2 = mx * mx + my * my
    radial = 1.0 + c["k1"] * rho2 + c["k2"] * rho2 * rho2
    dx = 2.0 * c["p1"] * mx * my + c["p2"] * (rho2 + 2.0 * mx * mx) if tangential else 0.0
    dy = c["p1"] * (rho2 + 2.0 * my * my) + 2.0 * c["p2"] * mx * my if tangential else 0.0
    xd, yd = mx * radial + dx, my * radial + dy
    return c["gamma1"] * xd + c["u0"], c["gamma2"] * yd + c["v0"]  # no skew (KITTI-360 has none)


MEI_TEST_POINTS = np.array(
    [
        [0.0, 0.0, 4.0],  # on the optical axis: the principal point
        [1.0, 0.0, 1.0],  # 45 degrees right
        [0.0, -3.0, 3.0],  # 45 degrees up
        [-2.0, 1.5, 3.0],
        [0.3, -0.8, 0.2],  # 77 degrees off axis
        [5.0, 5.0, 0.4],  # 87 degrees off axis, near the lens circle
        [-12.0, -1.0, 30.0],
    ]
)


@pytest.mark.parametrize("name", ["image_02", "image_03"])
def test_mei_projection_gives_the_published_models_pixels(tmp_path, name):
    """KITTI-360's own fisheye calibration, read from its yaml, projects points to the pixels of Mei's model."""
    c = K360_PUBLISHED_MEI[name]
    path = tmp_path / f"{name}.yaml"
    path.write_text(
        f"%YAML:1.0\n---\nmodel_type: MEI\ncamera_name: {name}\nimage_width: 1400\nimage_height: 1400\n"
        f"mirror_parameters:\n   xi: {c['xi']:.16e}\n"
        "distortion_parameters:\n" + "".join(f"   {k}: {c[k]:.16e}\n" for k in ("k1", "k2", "p1", "p2"))
        + "projection_parameters:\n" + "".join(f"   {k}: {c[k]:.16e}\n" for k in ("gamma1", "gamma2", "u0", "v0"))
    )  # fmt: skip
    mei = read_mei_yaml(path)
    uv, valid = mei.project(MEI_TEST_POINTS)
    expected = np.array([_mei_pixel(c, *p) for p in MEI_TEST_POINTS])
    np.testing.assert_allclose(uv, expected, rtol=0, atol=1e-6)
    assert valid.all()  # all inside the 1400 x 1400 image
    np.testing.assert_allclose(uv[0], [c["u0"], c["v0"]], atol=1e-9)
    # 45 degrees right of the axis: x_s = z_s = 1/sqrt(2), so m = (1/sqrt(2)) / (1/sqrt(2) + xi), about 0.24
    m = 1.0 / (1.0 + c["xi"] * np.sqrt(2.0))
    u_45 = c["gamma1"] * (m * (1 + c["k1"] * m**2 + c["k2"] * m**4) + 3 * c["p2"] * m**2) + c["u0"]
    v_45 = c["gamma2"] * c["p1"] * m**2 + c["v0"]
    np.testing.assert_allclose(uv[1], [u_45, v_45], atol=1e-9)
    # the tangential terms matter (0.33 px on these points for image_02, 0.76 px for image_03); kitti360scripts'
    # cam2image leaves them out: with p1 = p2 = 0 the pixels are that radial-only formula's
    radial_only = np.array([_mei_pixel(c, *p, tangential=False) for p in MEI_TEST_POINTS])
    assert np.max(np.abs(uv - radial_only)) > 0.3
    no_tangential = MeiIntrinsics(
        c["xi"], c["k1"], c["k2"], 0.0, 0.0, *(c[k] for k in ("gamma1", "gamma2", "u0", "v0")), 1400, 1400
    )
    np.testing.assert_allclose(no_tangential.project(MEI_TEST_POINTS)[0], radial_only, rtol=0, atol=1e-6)


def test_bad_mei_yaml(tmp_path):
    root = kf.write_kitti360(tmp_path, n=1)
    path = root / "calibration" / "image_02.yaml"
    good = path.read_text()
    assert read_mei_yaml(path).width_px == kf.FISH_SIZE_PX[0]
    lines = good.splitlines()
    k2_line = next(i for i, line in enumerate(lines) if line.strip().startswith("k2:"))
    lines[k2_line] = "   k2: .nan"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{path}:{k2_line + 1}: distortion_parameters.k2 is '.nan'"):
        read_mei_yaml(path)
    path.write_text(good.replace("   u0:", "   u_0:"))
    with pytest.raises(KittiFormatError, match=rf"{path}: missing projection_parameters.u0"):
        read_mei_yaml(path)
    path.write_text(good.replace("model_type: MEI", "model_type: KANNALA_BRANDT"))
    with pytest.raises(KittiFormatError, match="model_type must be MEI"):
        read_mei_yaml(path)


def test_bad_poses_txt(tmp_path):
    root = kf.write_kitti360(tmp_path, n=5)
    poses = root / "data_poses" / SEQ / "poses.txt"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join([lines[0], lines[1] + " 1.0", lines[2]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{poses}:2: expected 13 values"):
        read_kitti360_poses(root, SEQ, KITTI360_WORLD_ANCHOR)
    poses.write_text("\n".join([lines[1], lines[0], lines[2]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{poses}:2: frame indices must increase"):
        read_kitti360_poses(root, SEQ, KITTI360_WORLD_ANCHOR)


def test_backwards_frame_timestamps(tmp_path):
    root = kf.write_kitti360(tmp_path, n=3)
    stamps = root / "data_3d_raw" / SEQ / "velodyne_points" / "timestamps.txt"
    lines = stamps.read_text().splitlines()
    stamps.write_text("\n".join([lines[1], lines[0], lines[2]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{stamps}:2: .* go backwards"):
        read_kitti360_drive(root, SEQ)


def test_frame_times_backwards_across_sensors(tmp_path):
    """Frame 1 has no lidar stamp; its camera stamp lies before frame 0's lidar time."""
    root = kf.write_kitti360(tmp_path, n=3)
    velo = root / "data_3d_raw" / SEQ / "velodyne_points" / "timestamps.txt"
    lines = velo.read_text().splitlines()
    velo.write_text("\n".join([lines[0], "", lines[2]]) + "\n")
    cam = root / "data_2d_raw" / SEQ / "image_00" / "timestamps.txt"
    cam_lines = cam.read_text().splitlines()
    # increasing in its own file, but frame 1's camera time is before frame 0's lidar time
    early = [format_kitti_timestamp(kf.T0_S - 1.0), format_kitti_timestamp(kf.T0_S - 0.5)]
    cam.write_text("\n".join([*early, cam_lines[2]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"frame 1: time .* is not after frame 0 .*{velo}"):
        read_kitti360_drive(root, SEQ)


def test_bad_oxts_record_and_imu_csv(tmp_path):
    root = kf.write_kitti360(tmp_path, n=3)
    rec = root / "data_poses_oxts" / "data_poses" / SEQ / "oxts" / "data" / "0000000002.txt"
    good = rec.read_text()
    rec.write_text(good.rsplit(" ", 2)[0] + "\n")
    with pytest.raises(KittiFormatError, match=rf"{rec}:1: expected 30 OXTS fields, got 28"):
        read_kitti360_drive(root, SEQ)
    rec.write_text(good)
    imu_csv = root / "data_poses_oxts" / "data_poses" / SEQ / "imu.csv"
    imu_csv.write_text("t_s,ax_mps2,ay_mps2,az_mps2,wx_radps,wy_radps,wz_radps\n0,0,0,9.8,0,0,0\n1,0,0,nan,0,0,0\n")
    with pytest.raises(ValueError, match=rf"{imu_csv}, line 3: column az_mps2: 'nan' is not finite"):
        read_kitti360_drive(root, SEQ)


def test_poses_without_a_frame_warn(tmp_path):
    root = kf.write_kitti360(tmp_path, n=5)  # poses at frames 0, 2, 4
    for folder in ("data_3d_raw/{s}/velodyne_points", *(f"data_2d_raw/{{s}}/image_0{i}" for i in range(4))):
        stamps = root / folder.format(s=SEQ) / "timestamps.txt"
        stamps.write_text("\n".join(stamps.read_text().splitlines()[:3]) + "\n")  # frames 0..2 only
    with pytest.warns(UserWarning, match=r"poses.txt: 1 of 3 poses are at frames without a timestamp \(frames 4\)"):
        gt = read_kitti360_drive(root, SEQ, ground_truth="poses").ground_truth
    assert len(gt) == 2


def test_nan_in_poses_txt(tmp_path):
    root = kf.write_kitti360(tmp_path, n=3)
    poses = root / "data_poses" / SEQ / "poses.txt"
    lines = poses.read_text().splitlines()
    fields = lines[1].split()
    fields[4] = "nan"
    poses.write_text("\n".join([lines[0], " ".join(fields)]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{poses}:2: value 5 is 'nan' \(NaN or infinite\)"):
        read_kitti360_drive(root, SEQ, ground_truth="poses")


def test_unreadable_images_and_scan(tmp_path):
    root = kf.write_kitti360(tmp_path, n=2)
    rect = root / "data_2d_raw" / SEQ / "image_00" / "data_rect" / "0000000001.png"
    fisheye = root / "data_2d_raw" / SEQ / "image_03" / "data_rgb" / "0000000000.png"
    scan = root / "data_3d_raw" / SEQ / "velodyne_points" / "data" / "0000000001.bin"
    rect.write_bytes(b"\x89PNG truncated")
    fisheye.write_bytes(b"")
    scan.write_bytes(np.array([[1.0, 2.0, np.inf, 0.5]], "<f4").tobytes())
    drive = read_kitti360_drive(root, SEQ)  # opening reads none of them
    with pytest.raises(ValueError, match=rf"{rect}: cannot decode image"):
        drive.frames[1].load_image("cam_0")
    with pytest.raises(ValueError, match=rf"{fisheye}: cannot decode image"):
        drive.frames[0].load_image("cam_3")
    with pytest.raises(ValueError, match=rf"{scan}: point 0 has NaN or infinite values"):
        drive.frames[1].load_scan()
    scan.unlink()  # removed after opening: the error names the file
    with pytest.raises(FileNotFoundError, match=rf"{scan}: file not found"):
        drive.frames[1].load_scan()


# ---------------------------------------------------------------- the writer


def _writer_rig() -> Rig:
    pin0 = PinholeIntrinsics(30.5, 31.0, 15.2, 7.9, 32, 16)
    pin1 = PinholeIntrinsics(29.0, 29.5, 16.0, 8.1, 32, 16)
    mei = MeiIntrinsics(2.2, 0.017, 1.65, 4e-4, -3e-4, 20.1, 20.0, 11.4, 11.6, 24, 24)
    R_front = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ rpy_to_R(0.05, 0.01, -0.02)
    cameras = (
        Camera("cam_0", pin0, make_T(R_front, [1.58, 0.01, 0.72])),
        Camera("cam_1", pin1, make_T(R_front @ rpy_to_R(0.0, 0.01, 0.0), [1.58, -0.59, 0.71])),
        Camera("cam_2", mei, make_T(rpy_to_R(-np.pi / 2, 0.0, 0.0) @ rpy_to_R(0.0, 0.0, 0.03), [0.7, 0.45, 0.8])),
        Camera("cam_3", mei, make_T(rpy_to_R(-np.pi / 2, 0.0, np.pi), [0.7, -0.45, 0.8])),
    )
    return Rig(cameras, T_body_lidar=make_T(rpy_to_R(0.01, -0.02, 0.03), [0.8, -0.3, 0.84]), T_body_imu=np.eye(4))


ANCHOR = GeoAnchor(42.360995, -71.051685, 12.5)


def _write_drive(root: Path, rig: Rig):
    rng = np.random.default_rng(7)
    t_frames = 1.6e9 + 0.1 * np.arange(3)
    shapes = {c.name: (c.intrinsics.height_px, c.intrinsics.width_px, 3) for c in rig.cameras}
    images = {i: {name: rng.integers(0, 256, shape, np.uint8) for name, shape in shapes.items()} for i in range(3)}
    del images[1]["cam_3"]  # cam_3 does not capture frame 1
    scans = {i: LidarScan(rng.normal(0, 10, (50, 3)), rng.uniform(0, 1, 50), t_frames[i]) for i in range(3)}
    n = 6
    t_oxts = 1.6e9 + 0.05 * np.arange(n)
    T = make_T(
        rpy_to_R(rng.uniform(-0.05, 0.05, n), rng.uniform(-0.05, 0.05, n), 0.3 + 0.1 * np.arange(n)),
        np.column_stack([200 + np.arange(n) * 1.0, -50 + np.arange(n) * 0.5, 0.1 * np.arange(n)]),
    )
    v = rng.normal(0, 5, (n, 3))
    acc, gyr = rng.normal(0, 1, (n, 3)) + [0, 0, 9.81], rng.normal(0, 0.1, (n, 3))
    imu = ImuSamples(1.6e9 + 0.01 * np.arange(25), rng.normal(0, 1, (25, 3)), rng.normal(0, 0.1, (25, 3)))
    with Kitti360Writer(root, SEQ, rig, ANCHOR) as w:
        w.write_calibration()
        for i in range(3):
            w.write_frame(i, t_frames[i], images[i], scans[i])
        w.write_oxts(t_oxts, T, v, acc, gyr)
        w.write_poses([0, 2, 4], T[[0, 2, 4]])
        w.write_imu_csv(imu)
    return images, scans, t_frames, T, imu


def test_writer_round_trip(tmp_path):
    rig = _writer_rig()
    images, scans, t_frames, T, imu = _write_drive(tmp_path, rig)
    drive = read_kitti360_drive(tmp_path, SEQ)
    # rig
    for cam in rig.cameras:
        got = drive.rig.camera(cam.name)
        assert got.intrinsics == cam.intrinsics
        np.testing.assert_allclose(got.T_body_cam, cam.T_body_cam, atol=1e-12)
    np.testing.assert_allclose(drive.rig.T_body_lidar, rig.T_body_lidar, atol=1e-12)
    # frames, images, scans
    np.testing.assert_allclose([f.t_s for f in drive.frames], t_frames, atol=1e-6)
    assert drive.frames[1].missing == ("cam_3",)
    for f in drive.frames:
        for name, img in images[f.index].items():
            np.testing.assert_array_equal(f.load_image(name), img)
        scan = f.load_scan()
        np.testing.assert_array_equal(scan.points_lidar, scans[f.index].points_lidar)
        np.testing.assert_array_equal(scan.intensity, scans[f.index].intensity)
    # anchor, OXTS ground truth and IMU
    assert drive.anchor.lat_deg != ANCHOR.lat_deg  # the reader anchors at the first OXTS record...
    shift = drive.ground_truth.T_world_body[0, :3, 3] - T[0, :3, 3]  # ...so its world is shifted by T[0]'s offset
    poses = read_kitti360_poses(tmp_path, SEQ, ANCHOR)
    np.testing.assert_allclose(poses.T_world_body, T[[0, 2, 4]], atol=1e-6)
    np.testing.assert_allclose(poses.T_world_cam0, T[[0, 2, 4]] @ rig.camera("cam_0").T_body_cam, atol=1e-6)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, :3, :3], T[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(
        drive.ground_truth.T_world_body[:, :3, 3] - T[:, :3, 3], np.tile(shift, (6, 1)), atol=2e-3
    )
    np.testing.assert_allclose(drive.ground_truth.T_world_body[0, :3, 3], 0.0, atol=1e-9)
    np.testing.assert_array_equal(drive.imu.t_s, imu.t_s)
    np.testing.assert_array_equal(drive.imu.accel_mps2, imu.accel_mps2)
    np.testing.assert_array_equal(drive.imu.gyro_radps, imu.gyro_radps)
    dataformat = (tmp_path / "data_poses_oxts" / "data_poses" / SEQ / "oxts" / "dataformat.txt").read_text()
    assert [line.split(":")[0] for line in dataformat.splitlines()] == list(OXTS_FIELD_NAMES)
    # poses.txt as ground truth, in the reader's own anchor
    with pytest.warns(UserWarning, match=r"1 of 3 poses are at frames without a timestamp \(frames 4\)"):
        gt = read_kitti360_drive(tmp_path, SEQ, ground_truth="poses").ground_truth
    np.testing.assert_allclose(gt.t_s, t_frames[[0, 2]], atol=1e-6)  # frame 4 has no frame
    np.testing.assert_allclose(gt.T_world_body, drive.ground_truth.T_world_body[[0, 2]], atol=1e-6)


def test_writer_output_is_deterministic(tmp_path):
    rig = _writer_rig()
    _write_drive(tmp_path / "a", rig)
    _write_drive(tmp_path / "b", rig)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) > 20
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert not any(p.name.startswith(".") for p in files_a)  # no temporary file left behind


def test_writer_rejects_rigs_it_cannot_write(tmp_path):
    rig = _writer_rig()
    extra = Rig((*rig.cameras, Camera("cam_4", rig.cameras[0].intrinsics, np.eye(4))), rig.T_body_lidar, np.eye(4))
    with pytest.raises(ValueError, match="'cam_4' has no KITTI-360 slot"):
        Kitti360Writer(tmp_path, SEQ, extra, ANCHOR)
    swapped = Rig((Camera("cam_0", rig.cameras[2].intrinsics, np.eye(4)),), rig.T_body_lidar, np.eye(4))
    with pytest.raises(ValueError, match="cam_0 must be a pinhole camera"):
        Kitti360Writer(tmp_path, SEQ, swapped, ANCHOR)
    with pytest.raises(ValueError, match="needs cam_0"):
        Kitti360Writer(tmp_path, SEQ, Rig(rig.cameras[1:], rig.T_body_lidar, np.eye(4)), ANCHOR)
    w = Kitti360Writer(tmp_path, SEQ, rig, ANCHOR)
    with pytest.raises(ValueError, match="is not the camera's"):
        w.write_frame(0, 1.0, {"cam_0": np.zeros((4, 4, 3), np.uint8)}, None)
    w.write_frame(0, 1.0, {}, None)
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.write_frame(1, 2.0, {}, None)


def test_simulator_rig_round_trips(tmp_path):
    from geoloc.sim.rig import kitti360_rig

    rig = kitti360_rig()
    w = Kitti360Writer(tmp_path, SEQ, rig, ANCHOR)
    w.write_calibration()
    w.close()
    from geoloc.io.kitti360 import read_kitti360_calibration

    got = read_kitti360_calibration(tmp_path / "calibration")
    for cam in rig.cameras:
        assert got.camera(cam.name).intrinsics == cam.intrinsics
        np.testing.assert_allclose(got.camera(cam.name).T_body_cam, cam.T_body_cam, atol=1e-12)
    np.testing.assert_allclose(got.T_body_lidar, rig.T_body_lidar, atol=1e-12)


def test_open_drive_finds_the_writer_output(tmp_path):
    from geoloc.io.drive import open_drive

    _write_drive(tmp_path, _writer_rig())
    drive = open_drive(tmp_path)
    assert drive.name == SEQ and len(drive.frames) == 3 and [c.name for c in drive.rig.cameras][-1] == "cam_3"


def test_drive_with_cameras_but_no_tiles_names_the_ways_to_get_them(tmp_path, caplog):
    from runners.cli import main

    root = kf.write_kitti360(tmp_path / "k360", n=4, placeholder=True)
    with caplog.at_level(logging.WARNING):
        code = main(["track", str(root), "--estimator", "ekf", "--registration", "loop", "--out", str(tmp_path / "o")])
    assert code == 1
    for name in ("--tiles", "geoloc tiles fetch", "geoloc tiles import"):
        assert name in caplog.text, name
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        main(["track", str(root), "--estimator", "ekf", "--out", str(tmp_path / "o2")])
    assert "no aerial tiles" in caplog.text and "geoloc tiles fetch" in caplog.text


def test_oxts_in_the_devkit_folder_reads_the_same(tmp_path):
    root = kf.write_kitti360(tmp_path / "a", n=5, placeholder=True)
    ref = read_kitti360_drive(root, SEQ)
    (root / "data_poses_oxts" / "data_poses" / SEQ / "oxts").rename(root / "data_poses" / SEQ / "oxts")
    moved = read_kitti360_drive(root, SEQ)
    np.testing.assert_array_equal(moved.ground_truth.T_world_body, ref.ground_truth.T_world_body)
    np.testing.assert_array_equal(moved.imu.accel_mps2, ref.imu.accel_mps2)
    assert moved.anchor == ref.anchor


def test_reader_warnings_go_through_the_log(tmp_path, caplog):
    from runners.cli import main

    root = kf.write_kitti360(tmp_path / "k360", n=4, placeholder=True, skip={"lidar": (1,)})
    with caplog.at_level(logging.WARNING):
        main(["track", str(root), "--estimator", "ekf", "--out", str(tmp_path / "o")])
    hits = [r for r in caplog.records if "frame" in r.getMessage() and "lidar" in r.getMessage().lower()]
    assert hits and all(r.name.split(".")[0] == "geoloc" for r in hits)  # geoloc's loggers, not warnings.warn
    assert not any("warnings.warn" in r.getMessage() or "UserWarning" in r.getMessage() for r in caplog.records)


def test_tiles_of_another_place_stop_before_any_work(tmp_path, caplog):
    from geoloc.aerial import import_georeferenced_image
    from runners.cli import main

    root = kf.write_kitti360(tmp_path / "k360", n=4, placeholder=True)
    far = tmp_path / "boston"
    img = np.full((64, 64, 3), 90, np.uint8)
    import_georeferenced_image(img, 42.360995, -71.051685, 0.0, 0.5, far, 19, progress=False)
    for cmd in (["track", str(root), "--estimator", "ekf", "--out", str(tmp_path / "o")],
                ["register", str(root), "--out", str(tmp_path / "r")]):  # fmt: skip
        caplog.clear()
        with caplog.at_level(logging.ERROR):
            assert main([*cmd, "--tiles", str(far)]) == 1
        text = caplog.text
        assert "boston" in text and "42.36" in text and "km away" in text, text
        assert not (tmp_path / "o").exists() and not (tmp_path / "r" / "registration.json").exists()
