import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest

import geoloc.io.kitti360 as kitti360
import geoloc.io.kitti_raw as kitti_raw
from geoloc.geo import GeoAnchor
from geoloc.geometry import T_from_xy_yaw
from geoloc.io.drive import open_drive
from geoloc.io.generic_csv import (
    IMU_COLUMNS,
    MEASUREMENT_COLUMNS,
    read_generic_drive,
    read_geo_json,
    read_groundtruth_csv,
    read_imu_csv,
    read_measurements_csv,
    write_generic_drive,
    write_imu_csv,
    write_measurements_csv,
)
from geoloc.types import Drive, Frame, ImuSamples, PoseMeasurement, PoseSeries

IMU_HEADER = ",".join(IMU_COLUMNS)
MEAS_HEADER = ",".join(MEASUREMENT_COLUMNS)
GT_HEADER = "t_s,x_m,y_m,z_m,yaw_rad"


def _imu(n: int = 50, seed: int = 0) -> ImuSamples:
    rng = np.random.default_rng(seed)
    t = 1.3e9 + np.cumsum(rng.uniform(0.009, 0.011, n))
    acc = rng.normal(0, 1, (n, 3)) + [0, 0, 9.81]
    return ImuSamples(t, acc, rng.normal(0, 0.1, (n, 3)))


def _measurements() -> tuple[PoseMeasurement, ...]:
    rng = np.random.default_rng(1)
    out = []
    for i in range(6):
        A = rng.normal(size=(3, 3))
        cov = A @ A.T + 0.1 * np.eye(3)
        xy = rng.normal(0, 100, 2)
        if i % 2:
            out.append(PoseMeasurement(10.0 + i / 3, xy, float(rng.uniform(-3, 3)), cov))
        else:
            out.append(PoseMeasurement(10.0 + i / 3, xy, None, cov[:2, :2]))
    return tuple(out)


def _ground_truth() -> PoseSeries:
    t = np.array([0.1, 0.2 + 1e-12, 0.35])
    T = T_from_xy_yaw([1.0 / 3, -2.5, 1e6 + 0.1], [0.2, 0.7, -3.0], [0.1, -3.1, 3.0], [0.1, 0.2, 0.3])
    return PoseSeries(t, T)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ---------------------------------------------------------------- round trips


def test_imu_round_trip_is_exact(tmp_path):
    imu = _imu()
    write_imu_csv(tmp_path / "imu.csv", imu)
    back = read_imu_csv(tmp_path / "imu.csv")
    assert np.array_equal(back.t_s, imu.t_s)
    assert np.array_equal(back.accel_mps2, imu.accel_mps2)
    assert np.array_equal(back.gyro_radps, imu.gyro_radps)
    assert (tmp_path / "imu.csv").read_text().splitlines()[0] == IMU_HEADER


def test_measurements_round_trip_pose_and_position_only(tmp_path):
    meas = _measurements()
    write_measurements_csv(tmp_path / "m.csv", meas)
    back = read_measurements_csv(tmp_path / "m.csv")
    assert len(back) == len(meas)
    for a, b in zip(meas, back, strict=True):
        assert a.t_s == b.t_s and a.yaw_rad == b.yaw_rad
        assert np.array_equal(a.xy_m, b.xy_m) and np.array_equal(a.cov, b.cov)
    # position-only rows leave the four yaw fields empty
    row = (tmp_path / "m.csv").read_text().splitlines()[1].split(",")
    assert [row[MEASUREMENT_COLUMNS.index(c)] for c in ("yaw_rad", "cov_xyaw", "cov_yyaw", "cov_yawyaw")] == [""] * 4


def test_drive_round_trip(tmp_path):
    drive = Drive(
        name="x",
        imu=_imu(),
        measurements=_measurements(),
        ground_truth=_ground_truth(),
        anchor=GeoAnchor(49.011, 8.4237, 112.5),
    )
    folder = tmp_path / "my_drive"
    write_generic_drive(folder, drive)
    assert sorted(p.name for p in folder.iterdir()) == ["geo.json", "groundtruth.csv", "imu.csv", "measurements.csv"]
    back = read_generic_drive(folder)
    assert back.name == "my_drive" and back.frames == () and back.root == folder
    assert np.array_equal(back.imu.accel_mps2, drive.imu.accel_mps2)
    assert len(back.measurements) == len(drive.measurements)
    assert back.anchor == drive.anchor
    assert np.array_equal(back.ground_truth.t_s, drive.ground_truth.t_s)
    np.testing.assert_allclose(back.ground_truth.T_world_body, drive.ground_truth.T_world_body, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.ground_truth.T_world_body[:, :3, 3], drive.ground_truth.T_world_body[:, :3, 3])
    assert open_drive(folder).name == "my_drive"


def test_optional_files_and_stale_files(tmp_path):
    folder = tmp_path / "d"
    write_generic_drive(folder, Drive(name="d", imu=_imu(), anchor=GeoAnchor(42.0, -71.0)))
    assert (folder / "geo.json").exists()
    write_generic_drive(folder, Drive(name="d", measurements=_measurements()))
    assert sorted(p.name for p in folder.iterdir()) == ["measurements.csv"]  # nothing stale, no temporary files
    back = read_generic_drive(folder)
    assert back.imu is None and back.ground_truth is None and back.anchor is None and len(back.measurements) == 6
    with pytest.raises(ValueError, match="neither IMU samples nor measurements"):
        write_generic_drive(folder, Drive(name="empty"))


def test_frames_are_not_written_with_a_warning(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="geoloc.io.generic_csv"):
        write_generic_drive(tmp_path, Drive(name="d", frames=(Frame(0, 1.0), Frame(1, 1.1)), imu=_imu()))
    assert "2 frames" in caplog.text and "not written" in caplog.text
    assert read_generic_drive(tmp_path).frames == ()


def test_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "measurements.csv"
    write_measurements_csv(path, _measurements())
    before = path.read_text()
    m = _measurements()
    with pytest.raises(ValueError, match="not after"):
        write_measurements_csv(path, (m[1], m[0]))
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["measurements.csv"]


def test_comments_blank_lines_bom_and_column_order(tmp_path):
    text = "\ufeff# my IMU\n\nt_s,wx_radps,wy_radps,wz_radps,ax_mps2,ay_mps2,az_mps2\n1.0, 0.1,0.2,0.3, 1,2,9.8\n\n"
    imu = read_imu_csv(_write(tmp_path / "imu.csv", text))
    np.testing.assert_array_equal(imu.accel_mps2, [[1.0, 2.0, 9.8]])
    np.testing.assert_array_equal(imu.gyro_radps, [[0.1, 0.2, 0.3]])


def test_groundtruth_has_zero_roll_pitch(tmp_path):
    gt = read_groundtruth_csv(_write(tmp_path / "gt.csv", f"{GT_HEADER}\n0,1,2,3,0.5\n1,2,3,4,-0.5\n"))
    np.testing.assert_allclose(gt.T_world_body[0], T_from_xy_yaw(1.0, 2.0, 0.5, 3.0))
    np.testing.assert_allclose(gt.T_world_body[:, 2, :3], [[0, 0, 1], [0, 0, 1]])


# ---------------------------------------------------------------- bad input: file, line and problem


IMU_ROW = "0.0,0,0,9.8,0,0,0"

BAD_CSV = [
    # (id, file, text, expected line, problem regex)
    ("missing column", "imu.csv", "t_s,ax_mps2,ay_mps2,az_mps2,wx_radps,wy_radps\n", 1, r"missing wz_radps"),
    ("unknown column", "imu.csv", IMU_HEADER + ",temp_c\n", 1, r"unknown temp_c"),
    ("repeated column", "imu.csv", IMU_HEADER + ",t_s\n", 1, r"repeated t_s"),
    ("trailing comma", "imu.csv", IMU_HEADER + ",\n", 1, r"unknown ''"),
    ("too few fields", "imu.csv", f"{IMU_HEADER}\n{IMU_ROW}\n0.1,0,0,9.8,0,0\n", 3, r"6 fields, expected 7"),
    ("too many fields", "imu.csv", f"{IMU_HEADER}\n{IMU_ROW},1\n", 2, r"8 fields, expected 7"),
    (
        "not a number",
        "imu.csv",
        f"{IMU_HEADER}\n{IMU_ROW}\n0.1,0,abc,9.8,0,0,0\n",
        3,
        r"ay_mps2: 'abc' is not a number",
    ),
    ("nan", "imu.csv", f"{IMU_HEADER}\n0.0,0,0,nan,0,0,0\n", 2, r"az_mps2: 'nan' is not finite"),
    ("inf", "imu.csv", f"{IMU_HEADER}\n{IMU_ROW}\n0.1,0,0,9.8,0,-inf,0\n", 3, r"wy_radps: '-inf' is not finite"),
    ("empty value", "imu.csv", f"{IMU_HEADER}\n0.0,0,0,,0,0,0\n", 2, r"az_mps2 is empty"),
    ("time backwards", "imu.csv", f"{IMU_HEADER}\n1.0,0,0,9.8,0,0,0\n0.5,0,0,9.8,0,0,0\n", 3, r"t_s goes backwards"),
    ("time repeats", "imu.csv", f"{IMU_HEADER}\n{IMU_ROW}\n{IMU_ROW}\n", 3, r"t_s repeats"),
    ("gt time repeats", "groundtruth.csv", f"{GT_HEADER}\n0,1,2,3,0\n0,1,2,3,0\n", 3, r"t_s repeats"),
    ("yaw without cov", "measurements.csv", f"{MEAS_HEADER}\n0,1,2,0.5,1,0,,1,,\n", 2, r"yaw_rad given but cov_xyaw"),
    (
        "cov without yaw",
        "measurements.csv",
        f"{MEAS_HEADER}\n0,1,2,,1,0,0,1,0,1\n",
        2,
        r"cov_xyaw, cov_yyaw, cov_yawyaw given but yaw_rad empty",
    ),  # noqa: E501
    ("partial yaw cov", "measurements.csv", f"{MEAS_HEADER}\n0,1,2,0.1,1,0,0,1,,1\n", 2, r"cov_yyaw empty"),
    (
        "cov 2x2 not PD",
        "measurements.csv",
        f"{MEAS_HEADER}\n0,1,2,,1,0,,1,,\n1,1,2,,1,2,,1,,\n",
        3,
        r"not positive definite",
    ),  # noqa: E501
    ("cov zero", "measurements.csv", f"{MEAS_HEADER}\n0,1,2,,0,0,,0,,\n", 2, r"not positive definite"),
    ("cov 3x3 not PD", "measurements.csv", f"{MEAS_HEADER}\n0,1,2,0.3,1,0,0,1,0,-0.1\n", 2, r"not positive definite"),
    ("empty x", "measurements.csv", f"{MEAS_HEADER}\n0,,2,,1,0,,1,,\n", 2, r"x_m is empty"),
]


@pytest.mark.parametrize(("name", "text", "line", "problem"), [c[1:] for c in BAD_CSV], ids=[c[0] for c in BAD_CSV])
def test_bad_csv_names_file_line_and_problem(tmp_path, name, text, line, problem):
    _write(tmp_path / name, text)
    with pytest.raises(ValueError) as err:
        read_generic_drive(tmp_path) if name != "groundtruth.csv" else read_groundtruth_csv(tmp_path / name)
    msg = str(err.value)
    assert str(tmp_path / name) in msg
    assert f"line {line}:" in msg
    assert re.search(problem, msg), msg


def test_empty_file(tmp_path):
    with pytest.raises(ValueError, match=r"imu\.csv: empty file, expected a header"):
        read_imu_csv(_write(tmp_path / "imu.csv", "# only a comment\n"))


def test_missing_folder_and_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        read_generic_drive(tmp_path / "nope")
    (tmp_path / "groundtruth.csv").write_text(GT_HEADER + "\n")
    with pytest.raises(FileNotFoundError, match=r"neither imu\.csv nor measurements\.csv"):
        read_generic_drive(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"imu\.csv: no such file"):
        read_imu_csv(tmp_path / "imu.csv")
    with pytest.raises(FileNotFoundError, match=r"geo\.json: no such file"):
        read_geo_json(tmp_path / "geo.json")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('{"lat_deg": 49.0,\n "lon_deg": }', r"line 2: not valid JSON"),
        ('{"lat_deg": 49.0}', r"missing keys \['lon_deg'\]"),
        ('{"lat_deg": 49.0, "lon_deg": 8.0, "zoom": 3}', r"unknown keys \['zoom'\]"),
        ('{"lat_deg": "49", "lon_deg": 8.0}', r"lat_deg = '49' is not a finite number"),
        ('{"lat_deg": NaN, "lon_deg": 8.0}', r"lat_deg = nan is not a finite number"),
        ('{"lat_deg": 89.0, "lon_deg": 8.0}', r"lat_deg=89.0"),
        ("[49.0, 8.0]", r"expected a JSON object"),
    ],
)
def test_bad_geo_json(tmp_path, text, problem):
    with pytest.raises(ValueError, match=problem) as err:
        read_geo_json(_write(tmp_path / "geo.json", text))
    assert str(tmp_path / "geo.json") in str(err.value)


def test_geo_json_reads_anchor(tmp_path):
    anchor = read_geo_json(_write(tmp_path / "geo.json", '{"lat_deg": 42.360995, "lon_deg": -71.051685}'))
    assert anchor == GeoAnchor(42.360995, -71.051685, 0.0)
    assert json.loads((tmp_path / "geo.json").read_text())["lat_deg"] == 42.360995


# ---------------------------------------------------------------- open_drive


def test_open_drive_unrecognised_folder_lists_layouts(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError) as err:
        open_drive(tmp_path)
    msg = str(err.value)
    for expected in ("notes.txt", "imu.csv", "measurements.csv", "calibration/", "data_poses", "_drive_", "oxts/"):
        assert expected in msg
    with pytest.raises(FileNotFoundError, match="no such folder"):
        open_drive(tmp_path / "missing")


def test_open_drive_generic_refuses_sequence(tmp_path):
    write_imu_csv(tmp_path / "imu.csv", _imu())
    assert len(open_drive(tmp_path).imu) == 50
    with pytest.raises(ValueError, match="has no sequences"):
        open_drive(tmp_path, sequence="2013_05_28_drive_0000_sync")


def test_open_drive_kitti360_dispatch(tmp_path, monkeypatch):
    seq = "2013_05_28_drive_0003_sync"
    (tmp_path / "calibration").mkdir()
    (tmp_path / "data_poses" / seq).mkdir(parents=True)
    calls = []
    monkeypatch.setattr(
        kitti360, "read_kitti360_drive", lambda root, s, *a, **k: calls.append((root, s)) or Drive(name=s)
    )
    assert open_drive(tmp_path).name == seq  # the only sequence
    (tmp_path / "data_poses" / "2013_05_28_drive_0007_sync").mkdir()
    with pytest.raises(ValueError, match="2 sequences"):
        open_drive(tmp_path)
    assert open_drive(tmp_path, seq).name == seq
    assert calls == [(tmp_path, seq), (tmp_path, seq)]


def test_open_drive_kitti_raw_dispatch(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(kitti_raw, "read_kitti_raw_drive", lambda d, **k: calls.append(d) or Drive(name=d.name))
    for name in ("2011_09_26_drive_0001_sync", "2011_10_03_drive_0027_extract"):
        (tmp_path / name / "oxts").mkdir(parents=True)
        assert open_drive(tmp_path / name).name == name
    assert calls == [tmp_path / "2011_09_26_drive_0001_sync", tmp_path / "2011_10_03_drive_0027_extract"]
    (tmp_path / "2011_09_26_drive_0002_sync").mkdir()  # no oxts/: not a drive
    with pytest.raises(ValueError, match="not a drive folder"):
        open_drive(tmp_path / "2011_09_26_drive_0002_sync")
