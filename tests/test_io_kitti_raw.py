"""KITTI raw reader (geoloc.io.kitti_raw): real calibration and OXTS, fixtures in the published format, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import kitti_fixtures as kf
import numpy as np
import pytest
from test_io_oxts import check_signed_drive, signed_oxts_lines

from geoloc.geometry import inv_T, make_T, rpy_to_R, transform_points
from geoloc.io.kitti_common import KittiFormatError, format_kitti_timestamp, read_velodyne_txt
from geoloc.io.kitti_raw import read_kitti_raw_calibration, read_kitti_raw_drive

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
REAL_DATE = SHARED / "kitti_raw_sample" / "2011_09_26"


def _real_date_dir() -> Path:
    if not (REAL_DATE / "calib_cam_to_cam.txt").is_file():
        pytest.skip(f"real KITTI sample not found at {REAL_DATE}")
    return REAL_DATE


def _entry(path: Path, key: str) -> np.ndarray:
    """An entry of a real calibration file, parsed here independently of the reader."""
    for line in path.read_text().splitlines():
        if line.startswith(key + ":"):
            return np.array([float(v) for v in line.split(":", 1)[1].split()])
    raise AssertionError(f"{key} not in {path}")


# ---------------------------------------------------------------- real files


def test_real_calibration_lidar_and_cameras():
    date = _real_date_dir()
    rig = read_kitti_raw_calibration(date)
    R = _entry(date / "calib_imu_to_velo.txt", "R").reshape(3, 3)
    T = _entry(date / "calib_imu_to_velo.txt", "T")
    assert R[0, 0] == 9.999976e-01 and tuple(T) == (-8.086759e-01, 3.195559e-01, -7.997231e-01)
    np.testing.assert_allclose(rig.T_body_lidar, inv_T(make_T(R, T)), atol=1e-15)
    np.testing.assert_array_equal(rig.T_body_imu, np.eye(4))
    # rectified pinhole cameras from P_rect_0i / S_rect_0i
    P2 = _entry(date / "calib_cam_to_cam.txt", "P_rect_02").reshape(3, 4)
    cam2 = rig.camera("cam_2").intrinsics
    assert (cam2.fx_px, cam2.fy_px, cam2.cx_px, cam2.cy_px) == (P2[0, 0], P2[1, 1], P2[0, 2], P2[1, 2])
    assert (cam2.width_px, cam2.height_px) == (1242, 375)
    # physical layout (KITTI setup): cameras about 1.08 m ahead of and 0.73 m above the IMU, cam_1 0.54 m right
    # of cam_0, cam_2 0.06 m left of it, all looking forward
    pos = {c.name: c.T_body_cam[:3, 3] for c in rig.cameras}
    for c in rig.cameras:
        assert c.T_body_cam[0, 2] > 0.99 and c.T_body_cam[1, 0] < -0.99  # optical z forward, x right
        assert 1.0 < pos[c.name][0] < 1.2 and 0.65 < pos[c.name][2] < 0.8
    assert pos["cam_1"][1] - pos["cam_0"][1] == pytest.approx(-0.537, abs=0.005)
    assert pos["cam_2"][1] - pos["cam_0"][1] == pytest.approx(0.06, abs=0.005)


def test_real_calibration_unrectified_uses_K():
    date = _real_date_dir()
    K = _entry(date / "calib_cam_to_cam.txt", "K_00").reshape(3, 3)
    assert tuple(K[0]) == (9.842439e02, 0.0, 6.9e02)
    intr = read_kitti_raw_calibration(date, rectified=False).camera("cam_0").intrinsics
    assert (intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px) == (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    assert (intr.width_px, intr.height_px) == (1392, 512)


def test_real_drive_oxts_only():
    drive_dir = _real_date_dir() / "2011_09_26_drive_0001_sync"
    with pytest.warns(UserWarning, match="107 of 108 OXTS records missing"):
        drive = read_kitti_raw_drive(drive_dir)
    assert drive.frames == ()  # the sample holds no images or scans
    assert (drive.anchor.lat_deg, drive.anchor.lon_deg) == (49.015003823272, 8.4342971002335)
    assert len(drive.ground_truth) == 1 and len(drive.imu) == 1
    np.testing.assert_allclose(drive.ground_truth.T_world_body[0, :3, 3], 0.0, atol=1e-9)
    np.testing.assert_allclose(
        drive.ground_truth.T_world_body[0, :3, :3], rpy_to_R(0.035752, 0.00903, -2.6087069803847)
    )
    np.testing.assert_array_equal(drive.imu.accel_mps2[0], [-0.44519814607457, 0.042957369847256, 10.209865300506])
    np.testing.assert_array_equal(drive.imu.gyro_radps[0], [0.0090951755733632, -0.023140741253985, -0.017909034508194])


# ---------------------------------------------------------------- fixtures in the published format


def test_fixture_drive(tmp_path):
    drive = read_kitti_raw_drive(kf.write_kitti_raw_drive(tmp_path, n=4))
    assert drive.name == kf.RAW_DRIVE and [f.index for f in drive.frames] == [0, 1, 2, 3]
    np.testing.assert_allclose([f.t_s for f in drive.frames], kf.T0_S + 0.1 * np.arange(4) + 0.001, atol=1e-6)
    f = drive.frames[2]
    assert f.missing == () and sorted(f.image_paths) == ["cam_0", "cam_1", "cam_2", "cam_3"]
    np.testing.assert_array_equal(f.load_image("cam_0"), kf.image(2, kf.PERSP_SIZE_PX, grey=True))
    np.testing.assert_array_equal(f.load_image("cam_3"), kf.image(2, kf.PERSP_SIZE_PX))
    scan = f.load_scan()
    np.testing.assert_array_equal(scan.points_lidar, kf.scan_points(2)[:, :3])
    np.testing.assert_array_equal(scan.intensity, kf.scan_points(2)[:, 3])
    assert scan.t_s == f.t_s
    # ground truth: positions of the fixture's motion, to the precision of %.14g lat/lon (~1e-9 deg)
    m = kf.motion(4)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, 0, 3], m.east_m, atol=2e-4)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, 1, 3], m.north_m, atol=2e-4)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, 2, 3], m.up_m, atol=1e-9)
    np.testing.assert_allclose(drive.ground_truth.xy_yaw[:, 2], m.yaw_rad, atol=1e-12)
    np.testing.assert_allclose(drive.imu.accel_mps2[3], [0.3, 0.2, 9.84], atol=1e-12)


def test_hand_made_oxts_give_the_documented_axes(tmp_path):
    """Without ../shared/data: the drive reader's poses and IMU (body and level) of hand-made OXTS records."""
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=2, cameras=(), lidar=False)
    for i, line in enumerate(signed_oxts_lines()):
        (drive_dir / "oxts" / "data" / f"{i:010d}.txt").write_text(line)
    body = read_kitti_raw_drive(drive_dir)
    level = read_kitti_raw_drive(drive_dir, oxts_imu_axes="level")
    np.testing.assert_array_equal(body.rig.T_body_imu, np.eye(4))
    np.testing.assert_allclose(body.ground_truth.T_world_body[0, :3, 3], 0.0, atol=1e-9)
    check_signed_drive(body.ground_truth.T_world_body, body.imu, level.imu)


def test_fixture_rig_projects_like_the_devkit(tmp_path):
    """A Velodyne point projects to the pixel of KITTI's formula P_rect_0i @ R_rect_00 @ T_cam0_velo @ x."""
    rig = read_kitti_raw_drive(kf.write_kitti_raw_drive(tmp_path, n=1, cameras=())).rig
    np.testing.assert_allclose(rig.T_body_lidar, inv_T(kf.RAW_T_VELO_IMU), atol=1e-6)
    rng = np.random.default_rng(0)
    x_velo = np.column_stack([rng.uniform(5, 30, 20), rng.uniform(-5, 5, 20), rng.uniform(-1.5, 1, 20)])
    K = np.array([[kf.RAW_F_PX, 0, kf.RAW_CX_PX], [0, kf.RAW_F_PX, kf.RAW_CY_PX], [0, 0, 1]])
    R_rect = make_T(kf.RAW_R_RECT_00, np.zeros(3))
    for i in range(4):
        P = np.hstack([K, (K @ [-kf.RAW_BASELINE_X_M[i], 0.0, 0.0])[:, None]])
        h = (P @ R_rect @ kf.RAW_T_CAM0_VELO @ np.column_stack([x_velo, np.ones(20)]).T).T
        expected_uv = h[:, :2] / h[:, 2:]
        cam = rig.camera(f"cam_{i}")
        points_cam = transform_points(inv_T(cam.T_body_cam) @ rig.T_body_lidar, x_velo)
        uv, _ = cam.intrinsics.project(points_cam)
        np.testing.assert_allclose(uv, expected_uv, atol=2e-3)  # %e keeps 7 digits


def test_extract_drive_reads_text_scans_and_warns(tmp_path):
    sync = kf.write_kitti_raw_drive(tmp_path, n=2, cameras=(0,), lidar=False)
    extract = sync.with_name(sync.name.replace("_sync", "_extract"))
    shutil.move(sync, extract)
    velo = extract / "velodyne_points"
    (velo / "data").mkdir(parents=True)
    (velo / "timestamps.txt").write_text("".join(format_kitti_timestamp(kf.T0_S + 0.1 * i) + "\n" for i in range(2)))
    for i in range(2):
        pts = kf.scan_points(i)
        (velo / "data" / f"{i:010d}.txt").write_text("".join(" ".join(f"{v:.6f}" for v in p) + "\n" for p in pts))
    with pytest.warns(UserWarning, match="not rectified"):
        drive = read_kitti_raw_drive(extract)
    np.testing.assert_allclose(drive.frames[1].load_scan().points_lidar, kf.scan_points(1)[:, :3], atol=1e-6)
    assert drive.rig.camera("cam_0").intrinsics.width_px == 1392  # S_00, K_00: unrectified


# ---------------------------------------------------------------- missing frames and bad input


def test_missing_frame_file_warns_and_marks_missing(tmp_path):
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=4, skip={"cam_1": (1,), "lidar": (1, 3)})
    with pytest.warns(UserWarning) as record:
        drive = read_kitti_raw_drive(drive_dir)
    messages = [str(w.message) for w in record]
    assert any("2 of 4 lidar frame files missing (frames 1, 3)" in m for m in messages)
    assert any("image_01/data: 1 of 4 cam_1 frame files missing (frames 1)" in m for m in messages)
    f1 = drive.frames[1]
    assert set(f1.missing) == {"cam_1", "lidar"} and "cam_1" not in f1.image_paths and f1.scan_path is None
    assert f1.t_s == pytest.approx(kf.T0_S + 0.101, abs=1e-6)  # the lidar's timestamp still gives the time
    with pytest.raises(KeyError, match="no image for camera 'cam_1'"):
        f1.load_image("cam_1")
    with pytest.raises(KeyError, match="no lidar scan"):
        f1.load_scan()
    assert drive.frames[2].missing == ()


def test_missing_folders_and_files(tmp_path):
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=2)
    with pytest.raises(FileNotFoundError, match="folder not found"):
        read_kitti_raw_drive(tmp_path / "2011_09_26" / "2011_09_26_drive_9999_sync")
    (drive_dir / "image_02" / "timestamps.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"image_02/timestamps.txt: file not found"):
        read_kitti_raw_drive(drive_dir)
    shutil.rmtree(drive_dir / "image_02")
    shutil.rmtree(drive_dir / "oxts")
    with pytest.raises(FileNotFoundError, match=r"oxts: folder not found"):
        read_kitti_raw_drive(drive_dir)
    (drive_dir.parent / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"calib_velo_to_cam.txt: file not found"):
        read_kitti_raw_drive(drive_dir)


def test_bad_calibration_values(tmp_path):
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=1)
    calib = drive_dir.parent / "calib_imu_to_velo.txt"
    lines = calib.read_text().splitlines()
    calib.write_text("\n".join([lines[0], lines[1] + " 1.0", lines[2]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{calib}:2: R: expected 9 values \(3, 3\), got 10"):
        read_kitti_raw_drive(drive_dir)
    calib.write_text("\n".join([lines[0], lines[1], "T: 0.1 inf 0.2"]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{calib}:3: T: value 2 is 'inf'"):
        read_kitti_raw_drive(drive_dir)


def test_bad_oxts_and_timestamps(tmp_path):
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=3)
    rec = drive_dir / "oxts" / "data" / "0000000001.txt"
    good = rec.read_text()
    rec.write_text(good.replace(good.split()[4], "nan", 1))
    with pytest.raises(KittiFormatError, match=rf"{rec}:1: field 5 \(pitch_rad\) is 'nan'"):
        read_kitti_raw_drive(drive_dir)
    rec.write_text(good)
    stamps = drive_dir / "velodyne_points" / "timestamps.txt"
    lines = stamps.read_text().splitlines()
    stamps.write_text("\n".join([lines[0], lines[2], lines[1]]) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{stamps}:3: .* timestamps go backwards"):
        read_kitti_raw_drive(drive_dir)


def test_unreadable_image_and_scan(tmp_path):
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=2)
    png = drive_dir / "image_02" / "data" / "0000000001.png"
    png.write_bytes(b"not a png")
    scan = drive_dir / "velodyne_points" / "data" / "0000000001.bin"
    scan.write_bytes(b"\x00" * 15)
    drive = read_kitti_raw_drive(drive_dir)  # opening reads neither
    with pytest.raises(ValueError, match=rf"{png}: cannot decode image"):
        drive.frames[1].load_image("cam_2")
    with pytest.raises(ValueError, match=rf"{scan}: 15 bytes is not a whole number"):
        drive.frames[1].load_scan()


def test_bad_text_scan_of_an_extract_drive(tmp_path):
    path = tmp_path / "0000000000.txt"
    path.write_text("1.0 2.0 3.0 0.5\n4.0 5.0 0.5\n")
    with pytest.raises(KittiFormatError, match=rf"{path}:2: expected 4 values .*, got 3"):
        read_velodyne_txt(path, 0.0)
    path.write_text("1.0 2.0 3.0 0.5\n4.0 nan 6.0 0.5\n")
    with pytest.raises(KittiFormatError, match=rf"{path}:2: value 2 is 'nan'"):
        read_velodyne_txt(path, 0.0)
    path.write_text("1.0 2.0 3.0 0.5\n4.0 5.0 6.0 0.25\n")
    np.testing.assert_array_equal(read_velodyne_txt(path, 0.0).intensity, np.float32([0.5, 0.25]))


def test_open_drive_dispatches_to_the_kitti_raw_reader(tmp_path):
    from geoloc.io.drive import open_drive

    drive = open_drive(kf.write_kitti_raw_drive(tmp_path, n=2))
    assert drive.name == kf.RAW_DRIVE and len(drive.frames) == 2 and drive.rig.camera("cam_3") is not None
