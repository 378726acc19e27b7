"""OXTS records, KITTI timestamps and calibration parsing (geoloc.io.oxts, geoloc.io.kitti_common)."""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime
from pathlib import Path

import kitti_fixtures as kf
import numpy as np
import pytest

from geoloc.geo import GeoAnchor, LocalFrame
from geoloc.geometry import make_T, rot_x, rot_y, rpy_to_R, yaw_of_R
from geoloc.io.kitti_common import (
    KittiFormatError,
    format_kitti_timestamp,
    parse_kitti_timestamp,
    read_kitti_calib,
    read_kitti_timestamps,
    read_velodyne_bin,
)
from geoloc.io.oxts import (
    OXTS_FIELD_NAMES,
    OxtsRecord,
    anchor_from_oxts,
    format_oxts_record,
    imu_from_oxts,
    oxts_to_poses,
    parse_oxts_line,
    poses_to_oxts,
    read_oxts_dir,
    read_oxts_record,
)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
REAL_OXTS = SHARED / "kitti_raw_sample" / "2011_09_26" / "2011_09_26_drive_0001_sync" / "oxts"


def _real_oxts_dir() -> Path:
    if not (REAL_OXTS / "data" / "0000000000.txt").is_file():
        pytest.skip(f"real KITTI sample not found at {REAL_OXTS}")
    return REAL_OXTS


# ---------------------------------------------------------------- real files


def test_real_record_fields_match_the_file():
    path = _real_oxts_dir() / "data" / "0000000000.txt"
    rec = read_oxts_record(path)
    assert rec.lat_deg == 49.015003823272
    assert rec.lon_deg == 8.4342971002335
    tokens = path.read_text().split()
    assert len(tokens) == 30
    for token, value in zip(tokens, dataclasses.astuple(rec), strict=True):
        assert value == float(token)
    assert (rec.navstat, rec.numsats, rec.posmode, rec.velmode, rec.orimode) == (4, 11, 6, 6, 6)


def test_field_order_is_that_of_dataformat_txt():
    lines = (_real_oxts_dir() / "dataformat.txt").read_text().splitlines()
    names = [line.split(":")[0].strip() for line in lines if line.strip()]
    assert len(names) == 30
    expected = list(OXTS_FIELD_NAMES)
    expected[13] = "ay"  # dataformat.txt's own typo: its 14th field (az) is labelled "ay"
    assert names == expected


def test_real_timestamps():
    t = read_kitti_timestamps(_real_oxts_dir() / "timestamps.txt")
    assert len(t) == 108
    t0 = datetime(2011, 9, 26, 13, 2, 25, tzinfo=UTC).timestamp() + 0.964389445
    assert t[0] == pytest.approx(t0, abs=1e-6)
    assert np.all(np.diff(t) > 0.09) and np.all(np.diff(t) < 0.12)  # 10 Hz


def test_real_record_body_and_level_axes():
    """ax..az / wx..wz are body-fixed; af..au / wf..wu are the same vectors with roll and pitch removed."""
    rec = read_oxts_record(_real_oxts_dir() / "data" / "0000000000.txt")
    body = imu_from_oxts(np.array([0.0]), [rec], axes="body")
    level = imu_from_oxts(np.array([0.0]), [rec], axes="level")
    np.testing.assert_array_equal(body.accel_mps2[0], [rec.ax_mps2, rec.ay_mps2, rec.az_mps2])
    np.testing.assert_array_equal(level.gyro_radps[0], [rec.wf_radps, rec.wl_radps, rec.wu_radps])
    R_level_body = rot_y(rec.pitch_rad) @ rot_x(rec.roll_rad)
    np.testing.assert_allclose(R_level_body @ body.gyro_radps[0], level.gyro_radps[0], atol=5e-5)
    np.testing.assert_allclose(R_level_body @ body.accel_mps2[0], level.accel_mps2[0], atol=0.02)
    # without the rotation the lateral accelerations differ by gravity * sin(roll)
    assert abs(body.accel_mps2[0, 1] - level.accel_mps2[0, 1]) > 0.3
    # vf/vl are horizontal: same speed as vn/ve
    assert np.hypot(rec.vf_mps, rec.vl_mps) == pytest.approx(np.hypot(rec.vn_mps, rec.ve_mps), abs=1e-3)


def test_real_record_pose():
    rec = read_oxts_record(_real_oxts_dir() / "data" / "0000000000.txt")
    anchor = anchor_from_oxts(rec)
    assert (anchor.lat_deg, anchor.lon_deg, anchor.alt_m) == (rec.lat_deg, rec.lon_deg, rec.alt_m)
    T = oxts_to_poses([rec], LocalFrame(anchor))[0]
    np.testing.assert_allclose(T[:3, 3], 0.0, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], rpy_to_R(rec.roll_rad, rec.pitch_rad, rec.yaw_rad), atol=1e-15)
    # the body x axis points where the vehicle goes (velocity east/north) to within 2 degrees
    heading_rad = yaw_of_R(T[:3, :3])
    course_rad = np.arctan2(rec.vn_mps, rec.ve_mps)
    assert abs(np.angle(np.exp(1j * (heading_rad - course_rad)))) < np.radians(2.0)


# ---------------------------------------------------------------- hand-made records (no ../shared/data needed)

G_MPS2 = 9.81
ROLL, PITCH, YAW = 0.1, 0.05, 2.0  # left side up, front down, heading 115 degrees (north-west)
SPEED_MPS, YAW_RATE_RADPS, DT = 8.0, 0.3, 0.1  # driving forward, turning left


def signed_oxts_lines() -> list[str]:
    """Two OXTS lines 0.1 s apart, from the meanings of dataformat.txt alone (no rotation matrix).

    The vehicle drives forward at constant speed on level ground, rolled and pitched by constant angles, and turns
    left at a constant yaw rate about the world's up axis. The up axis in body coordinates is
    ``(-sin pitch, cos pitch sin roll, cos pitch cos roll)`` (front down: up is behind; left side up: up is to
    the left), so at constant velocity the specific force is ``g`` times it and the body angular rate is the yaw
    rate times it; in the level frame they are ``(0, 0, g)`` and ``(0, 0, yaw rate)``.
    """
    up_body = np.array([-np.sin(PITCH), np.cos(PITCH) * np.sin(ROLL), np.cos(PITCH) * np.cos(ROLL)])
    lines = []
    lat, lon = 49.0, 8.4
    for k in range(2):
        yaw = YAW + YAW_RATE_RADPS * DT * k
        ve, vn = SPEED_MPS * np.cos(yaw), SPEED_MPS * np.sin(yaw)
        values = [lat, lon, 110.0, ROLL, PITCH, yaw, vn, ve, SPEED_MPS, 0.0, 0.0]
        values += [*(G_MPS2 * up_body), 0.0, 0.0, G_MPS2, *(YAW_RATE_RADPS * up_body), 0.0, 0.0, YAW_RATE_RADPS]
        lines.append(" ".join(f"{v:.14g}" for v in values) + " 0.05 0.02 4 11 6 6 6\n")
        # 0.8 m along the heading: north is the latitude's direction, east the longitude's (on a 6378137 m sphere,
        # the east metres of a degree scaled by cos(latitude) as in the devkit's Mercator)
        lat += np.degrees(SPEED_MPS * DT * np.sin(yaw) / 6378137.0)
        lon += np.degrees(SPEED_MPS * DT * np.cos(yaw) / (6378137.0 * np.cos(np.radians(49.0))))
    return lines


def check_signed_drive(T_world_body: np.ndarray, body, level=None) -> None:
    """The checks of :func:`test_hand_made_records_give_the_documented_axes` on a reader's poses and IMU."""
    R0, R1 = T_world_body[0, :3, :3], T_world_body[1, :3, :3]
    forward, left = R0[:, 0], R0[:, 1]
    # yaw: east = 0, counter-clockwise; pitch > 0: front down; roll > 0: left side up
    assert np.arctan2(forward[1], forward[0]) == pytest.approx(YAW, abs=1e-12)
    assert forward[2] == pytest.approx(-np.sin(PITCH), abs=1e-12) and forward[2] < 0
    assert left[2] == pytest.approx(np.cos(PITCH) * np.sin(ROLL), abs=1e-12) and left[2] > 0
    # the body moves where its x axis points (vn, ve, and the positions from latitude and longitude)
    step = T_world_body[1, :3, 3] - T_world_body[0, :3, 3]
    np.testing.assert_allclose(step, SPEED_MPS * DT * np.array([np.cos(YAW), np.sin(YAW), 0.0]), atol=1e-4)
    # the body-fixed accelerometer, rotated by the pose, reads gravity straight up
    np.testing.assert_allclose(R0 @ body.accel_mps2[0], [0.0, 0.0, G_MPS2], atol=1e-12)
    # the body-fixed gyro is the rotation between the two poses: R0^T R1 = Exp(w dt) (constant world rate)
    dR = R0.T @ R1
    sin_axis = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2.0
    angle = np.arctan2(np.linalg.norm(sin_axis), (np.trace(dR) - 1.0) / 2.0)
    np.testing.assert_allclose(sin_axis / np.sin(angle) * angle / DT, body.gyro_radps[0], atol=1e-12)
    assert body.gyro_radps[0, 2] > 0  # a left turn
    if level is not None:  # af al au / wf wl wu: gravity and the turn about the level frame's up axis
        np.testing.assert_allclose(level.accel_mps2[0], [0.0, 0.0, G_MPS2], atol=1e-12)
        np.testing.assert_allclose(level.gyro_radps[0], [0.0, 0.0, YAW_RATE_RADPS], atol=1e-12)


def test_hand_made_records_give_the_documented_axes(tmp_path):
    """Hand-made OXTS files (known roll, pitch, yaw, turn): reader poses and IMU axes have dataformat.txt's signs."""
    oxts = tmp_path / "oxts"
    (oxts / "data").mkdir(parents=True)
    (oxts / "timestamps.txt").write_text("2011-09-26 13:02:25.000000000\n2011-09-26 13:02:25.100000000\n")
    for i, line in enumerate(signed_oxts_lines()):
        (oxts / "data" / f"{i:010d}.txt").write_text(line)
    series = read_oxts_dir(oxts)
    assert series.t_s[1] - series.t_s[0] == pytest.approx(DT, abs=1e-6)
    T = oxts_to_poses(series.records, LocalFrame(anchor_from_oxts(series.records[0])))
    np.testing.assert_allclose(T[0, :3, 3], 0.0, atol=1e-9)
    body = imu_from_oxts(series.t_s, series.records, axes="body")
    level = imu_from_oxts(series.t_s, series.records, axes="level")
    check_signed_drive(T, body, level)
    # the level frame is the body frame with roll and pitch removed: Ry(pitch) Rx(roll) (written out here)
    cr, sr, cp, sp = np.cos(ROLL), np.sin(ROLL), np.cos(PITCH), np.sin(PITCH)
    R_level_body = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])
    np.testing.assert_allclose(R_level_body @ body.accel_mps2[0], level.accel_mps2[0], atol=1e-12)
    np.testing.assert_allclose(R_level_body @ body.gyro_radps[0], level.gyro_radps[0], atol=1e-12)
    # without the rotation the lateral accelerations differ by gravity * sin(roll)
    assert body.accel_mps2[0, 1] - level.accel_mps2[0, 1] == pytest.approx(G_MPS2 * cp * sr, abs=1e-12)


# ---------------------------------------------------------------- the conversion and its inverse


def _record(lat, lon, alt, roll, pitch, yaw) -> OxtsRecord:
    return OxtsRecord(lat, lon, alt, roll, pitch, yaw, *([0.0] * 19), 4, 8, 5, 5, 5)


def test_oxts_to_poses_matches_the_devkit():
    first = _record(49.0, 8.4, 110.0, 0.0, 0.0, 0.0)
    recs = [first, _record(49.009, 8.41, 112.5, 0.01, -0.02, 1.2), _record(48.95, 8.5, 100.0, -0.1, 0.05, -3.0)]
    T = oxts_to_poses(recs, LocalFrame(anchor_from_oxts(first)))
    for rec, Ti in zip(recs, T, strict=True):
        expected = kf.devkit_translation_m(rec.lat_deg, rec.lon_deg, rec.alt_m, 49.0, 8.4, 110.0)
        np.testing.assert_allclose(Ti[:3, 3], expected, atol=1e-6)
        R = rot_x(rec.roll_rad)
        R = np.array(
            [
                [np.cos(rec.yaw_rad), -np.sin(rec.yaw_rad), 0],
                [np.sin(rec.yaw_rad), np.cos(rec.yaw_rad), 0],
                [0, 0, 1],
            ]
        ) @ (rot_y(rec.pitch_rad) @ R)
        np.testing.assert_allclose(Ti[:3, :3], R, atol=1e-15)


def test_poses_to_oxts_round_trip():
    rng = np.random.default_rng(3)
    n = 20
    frame = LocalFrame(GeoAnchor(42.36, -71.05, 12.0))
    T = make_T(
        rpy_to_R(rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-np.pi, np.pi, n)),
        rng.uniform(-3000, 3000, (n, 3)),
    )
    v = rng.normal(0, 10, (n, 3))
    acc = rng.normal(0, 3, (n, 3)) + [0, 0, 9.81]
    gyr = rng.normal(0, 0.3, (n, 3))
    records = poses_to_oxts(T, v, acc, gyr, frame)
    parsed = [parse_oxts_line(format_oxts_record(r), f"line {i}") for i, r in enumerate(records)]
    assert parsed == records  # text round trip is exact
    np.testing.assert_allclose(oxts_to_poses(parsed, frame), T, atol=1e-7)
    imu = imu_from_oxts(np.arange(n, dtype=float), parsed)
    np.testing.assert_array_equal(imu.accel_mps2, acc)
    np.testing.assert_array_equal(imu.gyro_radps, gyr)
    level = imu_from_oxts(np.arange(n, dtype=float), parsed, axes="level")
    roll, pitch = np.array([r.roll_rad for r in parsed]), np.array([r.pitch_rad for r in parsed])
    np.testing.assert_allclose(level.accel_mps2, np.einsum("nij,nj->ni", rot_y(pitch) @ rot_x(roll), acc), atol=1e-12)
    for r, vi, Ti in zip(parsed, v, T, strict=True):
        assert (r.ve_mps, r.vn_mps, r.vu_mps) == pytest.approx(tuple(vi), abs=1e-12)
        yaw = yaw_of_R(Ti[:3, :3])
        assert r.vf_mps == pytest.approx(np.cos(yaw) * vi[0] + np.sin(yaw) * vi[1], abs=1e-9)
        assert r.vl_mps == pytest.approx(-np.sin(yaw) * vi[0] + np.cos(yaw) * vi[1], abs=1e-9)


def test_imu_axes_must_be_known():
    with pytest.raises(ValueError, match="axes"):
        imu_from_oxts(np.zeros(1), [_record(49.0, 8.4, 0.0, 0, 0, 0)], axes="xyz")


# ---------------------------------------------------------------- bad OXTS input

GOOD_LINE = " ".join(["49.0", "8.4", "100.0"] + ["0.1"] * 22 + ["4", "10", "5", "5", "5"])


@pytest.mark.parametrize(
    ("line", "match"),
    [
        (GOOD_LINE.rsplit(" ", 1)[0], "expected 30 OXTS fields, got 29"),
        (GOOD_LINE + " 1", "expected 30 OXTS fields, got 31"),
        (GOOD_LINE.replace("8.4", "nan", 1), r"field 2 \(lon_deg\) is 'nan' \(NaN or infinite\)"),
        (GOOD_LINE.replace("100.0", "inf", 1), r"field 3 \(alt_m\) is 'inf'"),
        (GOOD_LINE.replace("49.0", "north", 1), r"field 1 \(lat_deg\) is 'north', not a number"),
        (GOOD_LINE.replace(" 10 ", " 10.5 ", 1), r"field 27 \(numsats\) is '10.5', not an integer"),
    ],
)
def test_bad_oxts_line(tmp_path, line, match):
    path = tmp_path / "0000000000.txt"
    path.write_text(line + "\n")
    with pytest.raises(KittiFormatError, match=match) as e:
        read_oxts_record(path)
    assert f"{path}:1" in str(e.value)


def test_oxts_file_with_two_records(tmp_path):
    path = tmp_path / "0000000000.txt"
    path.write_text(GOOD_LINE + "\n\n" + GOOD_LINE + "\n")
    with pytest.raises(KittiFormatError, match=rf"{path}: expected one OXTS line, got 2 non-empty lines"):
        read_oxts_record(path)
    path.write_text("\n" + GOOD_LINE + "\n")  # blank lines do not count; the error line is the record's
    assert read_oxts_record(path).lat_deg == 49.0
    path.write_text("\n" + GOOD_LINE.replace("49.0", "nan", 1) + "\n")
    with pytest.raises(KittiFormatError, match=rf"{path}:2: field 1 \(lat_deg\)"):
        read_oxts_record(path)


def test_oxts_dir_missing_record_warns_and_skips(tmp_path):
    t = [format_kitti_timestamp(1.0e9 + 0.1 * i) for i in range(3)]
    (tmp_path / "data").mkdir()
    (tmp_path / "timestamps.txt").write_text("\n".join(t) + "\n")
    for i in (0, 2):
        (tmp_path / "data" / f"{i:010d}.txt").write_text(GOOD_LINE + "\n")
    with pytest.warns(UserWarning, match=r"1 of 3 OXTS records missing \(records 1\)"):
        series = read_oxts_dir(tmp_path)
    np.testing.assert_array_equal(series.index, [0, 2])
    np.testing.assert_allclose(series.t_s, [1.0e9, 1.0e9 + 0.2])


def test_oxts_dir_missing_parts(tmp_path):
    with pytest.raises(FileNotFoundError, match="folder not found"):
        read_oxts_dir(tmp_path / "oxts")
    (tmp_path / "oxts").mkdir()
    with pytest.raises(FileNotFoundError, match=r"oxts/data: folder not found"):
        read_oxts_dir(tmp_path / "oxts")
    (tmp_path / "oxts" / "data").mkdir()
    with pytest.raises(FileNotFoundError, match=r"timestamps.txt: file not found"):
        read_oxts_dir(tmp_path / "oxts")


# ---------------------------------------------------------------- timestamps


def test_timestamp_parse_and_format():
    t = parse_kitti_timestamp("2011-09-26 13:02:25.964389445")
    assert t == pytest.approx(datetime(2011, 9, 26, 13, 2, 25, tzinfo=UTC).timestamp() + 0.964389445, abs=1e-7)
    text = format_kitti_timestamp(t)  # float64 keeps about 0.2 microseconds at this epoch
    assert text.startswith("2011-09-26 13:02:25.9643894") or text.startswith("2011-09-26 13:02:25.9643895")
    assert parse_kitti_timestamp(text) == t
    assert format_kitti_timestamp(1.25) == "1970-01-01 00:00:01.250000000"
    assert parse_kitti_timestamp("1970-01-01 00:00:01.5") == 1.5
    assert format_kitti_timestamp(0.9999999999) == "1970-01-01 00:00:01.000000000"
    assert format_kitti_timestamp(-0.5) == "1969-12-31 23:59:59.500000000"
    for bad in ("2011-09-26T13:02:25.1", "2011-09-26 13:02", "2011-02-30 10:00:00.0", "2011-09-26 13:02:25.1234567891"):
        with pytest.raises(ValueError):
            parse_kitti_timestamp(bad)


@pytest.mark.parametrize(
    ("lines", "line_no", "match"),
    [
        (["2011-09-26 13:02:25.1", "yesterday"], 2, "not a timestamp"),
        (["2011-09-26 13:02:25.1", "2011-09-26 13:02:25.0"], 2, "go backwards or repeat"),
        (["2011-09-26 13:02:25.1", "", "2011-09-26 13:02:25.1"], 3, "go backwards or repeat"),
    ],
)
def test_bad_timestamps_name_file_and_line(tmp_path, lines, line_no, match):
    path = tmp_path / "timestamps.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(KittiFormatError, match=match) as e:
        read_kitti_timestamps(path)
    assert f"{path}:{line_no}:" in str(e.value)


def test_empty_timestamp_line_is_nan(tmp_path):
    path = tmp_path / "timestamps.txt"
    path.write_text("2011-09-26 13:02:25.1\n\n2011-09-26 13:02:25.3\n")
    t = read_kitti_timestamps(path)
    assert np.isnan(t[1]) and t[2] - t[0] == pytest.approx(0.2)


# ---------------------------------------------------------------- calibration files and scans


def test_calib_file_errors(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("calib_time: 09-Jan-2012 13:57:47\nR: 1 0 0 0 1 0 0 0 1\nT: 1 2\nS: 1 nan\n")
    calib = read_kitti_calib(path)
    assert calib.text("calib_time") == "09-Jan-2012 13:57:47"
    np.testing.assert_array_equal(calib.array("R", (3, 3)), np.eye(3))
    with pytest.raises(KittiFormatError, match=rf"{path}:3: T: expected 3 values \(3,\), got 2"):
        calib.array("T", (3,))
    with pytest.raises(KittiFormatError, match=rf"{path}:4: S: value 2 is 'nan'"):
        calib.array("S", (2,))
    with pytest.raises(KeyError, match="no entry 'P_rect_00'"):
        calib.array("P_rect_00", (3, 4))
    path.write_text("S_rect_00: 1.242000e+03 3.75e+02\nS_rect_01: 12.5 -3\n")
    assert read_kitti_calib(path).size_px("S_rect_00") == (1242, 375)
    with pytest.raises(KittiFormatError, match=rf"{path}:2: S_rect_01 must be positive integers"):
        read_kitti_calib(path).size_px("S_rect_01")
    path.write_text("R: 1 0 0\nthis line has no colon\n")
    with pytest.raises(KittiFormatError, match=rf"{path}:2: expected 'key: values'"):
        read_kitti_calib(path)
    with pytest.raises(FileNotFoundError, match="missing.txt: file not found"):
        read_kitti_calib(tmp_path / "missing.txt")


def test_velodyne_bin(tmp_path):
    pts = np.arange(12, dtype=np.float32).reshape(3, 4)
    path = tmp_path / "0000000000.bin"
    path.write_bytes(pts.tobytes())
    scan = read_velodyne_bin(path, 5.0)
    np.testing.assert_array_equal(scan.points_lidar, pts[:, :3])
    np.testing.assert_array_equal(scan.intensity, pts[:, 3])
    assert scan.t_s == 5.0
    path.write_bytes(pts.tobytes()[:-2])
    with pytest.raises(ValueError, match=rf"{path}: 46 bytes is not a whole number of 16-byte points"):
        read_velodyne_bin(path, 5.0)
    pts[1, 2] = np.nan
    path.write_bytes(pts.tobytes())
    with pytest.raises(ValueError, match=rf"{path}: point 1 has NaN"):
        read_velodyne_bin(path, 5.0)
