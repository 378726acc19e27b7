"""The gtsam KITTI logs: parsing against the files' own values, and the frame facts documented in
docs/formats/generic_csv.md ("gtsam KITTI logs"), checked on the data."""

import math

import gtsam  # noqa: F401  (a hard dependency, and the shipper of the logs: missing must fail)
import numpy as np
import pytest

from geoloc.geometry import wrap_angle_rad
from geoloc.io.generic_csv import read_generic_drive
from geoloc.io.gtsam_kitti import (
    DEFAULT_GPS_SIGMA_M,
    GPS_FILE,
    IMU_FILE,
    METADATA_FILE,
    convert_gtsam_kitti,
    gtsam_kitti_drive,
    gtsam_kitti_path,
    read_gtsam_kitti_gps,
    read_gtsam_kitti_imu,
    read_gtsam_kitti_metadata,
    yaw_from_motion,
)


def _raw_rows(name: str, sep: str | None) -> np.ndarray:
    """The file's data lines, parsed independently of the reader."""
    lines = gtsam_kitti_path(name).read_text().splitlines()[1:]
    return np.array([[float(v) for v in line.split(sep)] for line in lines if line.strip()])


@pytest.fixture(scope="module")
def drive():
    return gtsam_kitti_drive(every_n=10)


def test_metadata_values_from_file():
    meta = read_gtsam_kitti_metadata()
    raw = _raw_rows(METADATA_FILE, None)[0]
    assert np.array_equal(meta.T_body_imu, np.eye(4)) and meta.imu_is_body  # BodyP = 0 0 0 0 0 0
    assert np.all(raw[:6] == 0)
    got = (
        meta.accel_noise_density_mps2_rthz,
        meta.gyro_noise_density_radps_rthz,
        meta.integration_noise_density_mps_rthz,
        meta.accel_bias_rw_per_sample_sigma_mps2,
        meta.gyro_bias_rw_per_sample_sigma_radps,
    )
    assert got == tuple(raw[6:11])
    assert meta.average_dt_s == raw[11]


def test_imu_values_from_file():
    raw = _raw_rows(IMU_FILE, " ")
    imu = read_gtsam_kitti_imu()
    # record 0 is isolated: its dt is its own timestamp, and a gap of > 1 s follows it
    assert raw[0, 1] == raw[0, 0] and raw[1, 0] - raw[0, 0] > 1.0
    assert len(imu) == len(raw) - 1
    assert np.array_equal(imu.t_s, raw[1:, 0])
    assert np.array_equal(imu.accel_mps2, raw[1:, 2:5]) and np.array_equal(imu.gyro_radps, raw[1:, 5:8])
    np.testing.assert_allclose(raw[1:, 1], np.diff(raw[:, 0]), atol=1e-9)  # dt column = time steps
    assert len(read_gtsam_kitti_imu(drop_isolated_first=False)) == len(raw)
    assert 1.0 / np.median(np.diff(imu.t_s)) == pytest.approx(100.0, abs=0.1)


def test_gps_values_from_file():
    raw = _raw_rows(GPS_FILE, ",")
    gps = read_gtsam_kitti_gps()
    assert np.array_equal(gps.t_s, raw[:, 0]) and np.array_equal(gps.xyz_m, raw[:, 1:4])
    assert np.median(np.diff(gps.t_s)) == pytest.approx(1.0, abs=1e-3)
    imu = read_gtsam_kitti_imu(drop_isolated_first=False)
    assert np.all(np.isin(gps.t_s, imu.t_s))  # every GPS epoch is an IMU sample time


def test_bad_imu_file_names_line(tmp_path):
    lines = gtsam_kitti_path(IMU_FILE).read_text().splitlines()[:20]
    fields = lines[7].split(" ")
    fields[1] = "0.5"
    lines[7] = " ".join(fields)
    path = tmp_path / "imu.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"imu\.txt, line 8: dt = 0\.5 but the time step"):
        read_gtsam_kitti_imu(path)
    path.write_text("\n".join(lines[:5] + ["1 2 3"]) + "\n")
    with pytest.raises(ValueError, match=r"imu\.txt, line 6: 3 fields, expected 8"):
        read_gtsam_kitti_imu(path)


def _edit_field(lines: list[str], row: int, col: int, value: str, sep: str) -> list[str]:
    fields = lines[row].split(sep)
    fields[col] = value
    return [*lines[:row], sep.join(fields), *lines[row + 1 :]]


@pytest.mark.parametrize(
    ("name", "edit", "problem"),
    [
        (IMU_FILE, lambda ls: _edit_field(ls, 4, 3, "nan", " "), r"line 5: column accelY: 'nan' is not finite"),
        (IMU_FILE, lambda ls: _edit_field(ls, 9, 6, "inf", " "), r"line 10: column omegaY: 'inf' is not finite"),
        (IMU_FILE, lambda ls: [*ls[:3], ls[4], ls[3], *ls[5:]], r"line 5: Time goes backwards"),
        (GPS_FILE, lambda ls: _edit_field(ls, 3, 2, "nan", ","), r"line 4: column Y: 'nan' is not finite"),
        (GPS_FILE, lambda ls: [*ls[:3], ls[3] + ",7.0", *ls[4:]], r"line 4: 5 fields, expected 4"),
        (GPS_FILE, lambda ls: [*ls[:3], ls[2], *ls[3:]], r"line 4: Time repeats"),
    ],
)
def test_bad_logs_name_file_line_and_problem(tmp_path, name, edit, problem):
    lines = gtsam_kitti_path(name).read_text().splitlines()[:20]
    path = tmp_path / name
    path.write_text("\n".join(edit(lines)) + "\n")
    reader = read_gtsam_kitti_imu if name == IMU_FILE else read_gtsam_kitti_gps
    with pytest.raises(ValueError, match=problem) as err:
        reader(path)
    assert str(path) in str(err.value)


def test_missing_log_files(tmp_path):
    for reader, name in ((read_gtsam_kitti_imu, IMU_FILE), (read_gtsam_kitti_gps, GPS_FILE)):
        with pytest.raises(FileNotFoundError, match=rf"{tmp_path / name}: no such file"):
            reader(tmp_path / name)
    with pytest.raises(FileNotFoundError, match=r"KittiNoSuchLog\.txt: not found among gtsam's example data"):
        gtsam_kitti_path("KittiNoSuchLog.txt")


# ---------------------------------------------------------------- facts about the frames


def test_imu_z_is_up(drive):
    """Specific force averages +9.8 m/s^2 on z, little on x and y; at the near-stop it is gravity alone."""
    acc = drive.imu.accel_mps2
    mean = acc.mean(axis=0)
    assert 9.7 < mean[2] < 9.9 and abs(mean[0]) < 0.3 and abs(mean[1]) < 0.5
    gt = drive.ground_truth
    speed = np.linalg.norm(np.diff(gt.T_world_body[:, :2, 3], axis=0), axis=1) / np.diff(gt.t_s)
    k = int(np.argmin(speed))
    assert speed[k] < 0.1  # the one (near) stop of the drive
    at_rest = (drive.imu.t_s >= gt.t_s[k]) & (drive.imu.t_s < gt.t_s[k + 1])
    assert np.linalg.norm(acc[at_rest].mean(axis=0)) == pytest.approx(9.81, abs=0.05)


def _gps_kinematics(drive):
    """Velocity, heading and acceleration of the GPS track by central differences at interior epochs."""
    t, p = drive.ground_truth.t_s, drive.ground_truth.T_world_body[:, :2, 3]
    k = np.arange(2, len(t) - 1)  # skip epoch 0 (2.9 s gap, before the IMU stream)
    v_ahead = (p[k + 1] - p[k]) / (t[k + 1] - t[k])[:, None]
    v_behind = (p[k] - p[k - 1]) / (t[k] - t[k - 1])[:, None]
    vel = 0.5 * (v_ahead + v_behind)
    acc = (v_ahead - v_behind) / (0.5 * (t[k + 1] - t[k - 1]))[:, None]
    return t[k], vel, acc


def test_gyro_z_matches_gps_heading_counter_clockwise(drive):
    """Integrated wz follows the heading of the GPS track with the same sign: the GPS x-y frame is
    counter-clockwise seen from the IMU's up axis, i.e. right-handed with z up."""
    imu = drive.imu
    wz = imu.gyro_radps[:, 2]
    yaw_imu = np.concatenate([[0.0], np.cumsum(0.5 * (wz[1:] + wz[:-1]) * np.diff(imu.t_s))])
    t, vel, _ = _gps_kinematics(drive)
    moving = np.linalg.norm(vel, axis=1) > 3.0
    d_heading = wrap_angle_rad(np.diff(np.arctan2(vel[:, 1], vel[:, 0])))
    d_gyro = np.diff(np.interp(t, imu.t_s, yaw_imu))
    ok = moving[1:] & moving[:-1]
    assert np.corrcoef(d_heading[ok], d_gyro[ok])[0, 1] > 0.95
    assert np.sqrt(np.mean((d_heading[ok] - d_gyro[ok]) ** 2)) < math.radians(3.0)


def test_imu_x_forward_y_left(drive):
    """Accelerometer x follows the GPS track's longitudinal acceleration, y its lateral (left) acceleration."""
    imu = drive.imu
    t, vel, acc = _gps_kinematics(drive)
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    c, s = np.cos(heading), np.sin(heading)
    a_long, a_lat = c * acc[:, 0] + s * acc[:, 1], -s * acc[:, 0] + c * acc[:, 1]
    a_imu = np.array([imu.accel_mps2[(imu.t_s >= ti - 0.5) & (imu.t_s < ti + 0.5)].mean(axis=0) for ti in t])
    moving = np.linalg.norm(vel, axis=1) > 3.0
    assert np.corrcoef(a_imu[moving, 0], a_long[moving])[0, 1] > 0.95
    assert np.corrcoef(a_imu[moving, 1], a_lat[moving])[0, 1] > 0.9
    slope_long = np.polyfit(a_long[moving], a_imu[moving, 0], 1)[0]
    slope_lat = np.polyfit(a_lat[moving], a_imu[moving, 1], 1)[0]
    assert 0.9 < slope_long < 1.1 and 0.9 < slope_lat < 1.15


# ---------------------------------------------------------------- the drive


def test_drive_content(drive):
    gps = read_gtsam_kitti_gps()
    assert drive.anchor is None and drive.rig is None and drive.frames == ()
    assert np.array_equal(drive.ground_truth.t_s, gps.t_s)
    assert np.array_equal(drive.ground_truth.T_world_body[:, :3, 3], gps.xyz_m)
    np.testing.assert_allclose(drive.ground_truth.T_world_body[:, 2, :3], np.tile([0.0, 0.0, 1.0], (len(gps), 1)))
    assert [m.t_s for m in drive.measurements] == list(gps.t_s[::10])
    for m, xyz in zip(drive.measurements, gps.xyz_m[::10], strict=True):
        assert not m.has_yaw and m.source == "gps"
        assert np.array_equal(m.xy_m, xyz[:2])
        np.testing.assert_array_equal(m.cov, np.eye(2) * DEFAULT_GPS_SIGMA_M**2)
    # IMU samples before the first GPS epoch GTSAM's example uses (epoch 1) are kept
    assert drive.imu.t_s[0] < gps.t_s[1]
    assert DEFAULT_GPS_SIGMA_M**2 == pytest.approx(0.07)


def test_derived_yaw_follows_motion(drive):
    """At a moving epoch the derived yaw lies between the directions of the GPS steps before and after it."""
    xy_yaw = drive.ground_truth.xy_yaw
    step = np.diff(xy_yaw[:, :2], axis=0)
    step_yaw = np.arctan2(step[:, 1], step[:, 0])
    moving = np.linalg.norm(step, axis=1) > 3.0
    interior = np.flatnonzero(moving[:-1] & moving[1:]) + 1  # epochs with moving steps on both sides
    turn = wrap_angle_rad(step_yaw[interior] - step_yaw[interior - 1])
    from_before = wrap_angle_rad(xy_yaw[interior, 2] - step_yaw[interior - 1])
    assert len(interior) > 400
    assert np.all(from_before * np.sign(turn) >= -1e-9)
    assert np.all(np.abs(from_before) <= np.abs(turn) + 1e-9)


def test_yaw_from_motion_synthetic():
    t = np.arange(40.0)
    ang = 0.1 * t
    xy = np.column_stack([50 * np.cos(ang), 50 * np.sin(ang)])  # CCW circle: yaw = angle + 90 deg
    xy[20:23] = xy[20]  # standing still for 2 s
    yaw = yaw_from_motion(t, xy)
    moving = np.r_[1:19, 24:39]
    np.testing.assert_allclose(wrap_angle_rad(yaw[moving] - ang[moving] - np.pi / 2), 0.0, atol=1e-9)
    assert np.all(np.abs(wrap_angle_rad(yaw[20:23] - ang[20] - np.pi / 2)) < 0.2)  # interpolated while standing
    with pytest.raises(ValueError, match="never moves"):
        yaw_from_motion(t, np.zeros((40, 2)))


def test_bad_arguments():
    with pytest.raises(ValueError, match="every_n=0"):
        gtsam_kitti_drive(every_n=0)
    with pytest.raises(ValueError, match="gps_sigma_m=-1"):
        gtsam_kitti_drive(gps_sigma_m=-1.0)


def test_convert_writes_readable_drive(tmp_path):
    out = tmp_path / "kitti_gps"
    written = convert_gtsam_kitti(out, every_n=1, gps_sigma_m=2.0)
    assert sorted(p.name for p in out.iterdir()) == ["groundtruth.csv", "imu.csv", "measurements.csv"]
    back = read_generic_drive(out)
    assert back.name == "kitti_gps" == written.name
    assert len(back.measurements) == len(back.ground_truth) == len(written.ground_truth)
    assert np.array_equal(back.imu.accel_mps2, written.imu.accel_mps2)
    np.testing.assert_array_equal(back.measurements[5].cov, np.eye(2) * 4.0)
