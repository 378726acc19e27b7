"""Dataset configs (geoloc.io.dataset_config, configs/datasets/*.yaml): every example loads and opens its drive."""

from __future__ import annotations

import math
from pathlib import Path

import kitti_fixtures as kf
import numpy as np
import pytest

from geoloc.config import ConfigError, config_dir
from geoloc.io.dataset_config import DatasetConfig, load_dataset_config, open_drive_from_config
from geoloc.io.generic_csv import write_generic_drive
from geoloc.types import Drive, ImuSamples, PoseMeasurement

EXAMPLES = ("kitti360", "kitti_raw", "generic_csv", "gtsam_kitti")
REAL_DRIVE = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "kitti_raw_sample"
    / "2011_09_26"
    / "2011_09_26_drive_0001_sync"
)


@pytest.mark.parametrize("name", EXAMPLES)
def test_every_example_loads_with_its_format(name):
    assert (config_dir() / "datasets" / f"{name}.yaml").is_file()
    cfg = load_dataset_config(f"datasets/{name}.yaml", [] if name == "gtsam_kitti" else ["path=/somewhere"])
    assert isinstance(cfg, DatasetConfig) and cfg.format == name
    assert sorted(p.stem for p in (config_dir() / "datasets").glob("*.yaml")) == sorted(EXAMPLES)


def test_kitti360_example_opens_the_fixture(tmp_path):
    root = kf.write_kitti360(tmp_path, n=3)
    drive = open_drive_from_config(
        load_dataset_config("datasets/kitti360.yaml", [f"path={root}", f"sequence={kf.SEQ}"])
    )
    assert drive.name == kf.SEQ and len(drive.frames) == 3 and len(drive.ground_truth) == 3
    by_poses = open_drive_from_config(
        load_dataset_config("datasets/kitti360.yaml", [f"path={root}", "sequence=null", "ground_truth=poses"])
    )
    np.testing.assert_array_equal(by_poses.ground_truth.t_s, [drive.frames[0].t_s, drive.frames[2].t_s])  # 0, 2
    np.testing.assert_allclose(by_poses.ground_truth.T_world_body, drive.ground_truth.T_world_body[[0, 2]], atol=1e-6)
    with pytest.raises(FileNotFoundError, match=r"imu\.csv: file not found .*imu_source='imu_csv'"):
        open_drive_from_config(
            load_dataset_config("datasets/kitti360.yaml", [f"path={root}", "sequence=null", "imu_source=imu_csv"])
        )


def _set_level_axes(oxts_dir, i: int, af_al_au) -> None:
    """Rewrites af, al, au (fields 15..17) of record i of a fixture, so they differ from ax, ay, az."""
    path = oxts_dir / "data" / f"{i:010d}.txt"
    tokens = path.read_text().split()
    tokens[14:17] = [repr(float(v)) for v in af_al_au]
    path.write_text(" ".join(tokens) + "\n")


def test_kitti_raw_example_and_oxts_axes(tmp_path):
    drive_dir = kf.write_kitti_raw_drive(tmp_path, n=3)
    _set_level_axes(drive_dir / "oxts", 1, (1.5, -2.5, 9.5))
    body = open_drive_from_config(load_dataset_config("datasets/kitti_raw.yaml", [f"path={drive_dir}"]))
    level = open_drive_from_config(
        load_dataset_config("datasets/kitti_raw.yaml", [f"path={drive_dir}", "oxts_imu_axes=level"])
    )
    assert body.name == kf.RAW_DRIVE and len(body.frames) == 3
    np.testing.assert_allclose(body.imu.accel_mps2[1], [0.1, 0.2, 9.82], atol=1e-12)
    np.testing.assert_array_equal(level.imu.accel_mps2[1], [1.5, -2.5, 9.5])
    # what KITTI raw does not have is refused, not ignored
    for override, option in (("ground_truth=poses", "ground_truth"), ("imu_source=imu_csv", "imu_source")):
        with pytest.raises(ValueError, match=rf"{option}='\w+' is not available for a kitti_raw drive"):
            open_drive_from_config(load_dataset_config("datasets/kitti_raw.yaml", [f"path={drive_dir}", override]))
    with pytest.raises(ValueError, match="has no sequences"):
        open_drive_from_config(DatasetConfig(path=str(drive_dir), sequence=kf.SEQ))
    # format auto detects the layout
    assert open_drive_from_config(DatasetConfig(path=str(drive_dir))).name == kf.RAW_DRIVE


def test_kitti_raw_example_on_the_real_sample():
    if not (REAL_DRIVE / "oxts" / "data" / "0000000000.txt").is_file():
        pytest.skip(f"real KITTI sample not found at {REAL_DRIVE}")
    record = (REAL_DRIVE / "oxts" / "data" / "0000000000.txt").read_text().split()
    with pytest.warns(UserWarning, match="OXTS records missing"):
        body = open_drive_from_config(load_dataset_config("datasets/kitti_raw.yaml", [f"path={REAL_DRIVE}"]))
    with pytest.warns(UserWarning, match="OXTS records missing"):
        level = open_drive_from_config(
            load_dataset_config("datasets/kitti_raw.yaml", [f"path={REAL_DRIVE}", "oxts_imu_axes=level"])
        )
    assert (body.anchor.lat_deg, body.anchor.lon_deg) == (float(record[0]), float(record[1]))
    np.testing.assert_array_equal(body.imu.accel_mps2[0], [float(v) for v in record[11:14]])  # ax ay az
    np.testing.assert_array_equal(level.imu.accel_mps2[0], [float(v) for v in record[14:17]])  # af al au
    np.testing.assert_array_equal(level.imu.gyro_radps[0], [float(v) for v in record[20:23]])  # wf wl wu


def test_generic_csv_example(tmp_path):
    t = np.arange(5) * 0.01
    imu = ImuSamples(t, np.tile([0.0, 0.0, 9.81], (5, 1)), np.zeros((5, 3)))
    meas = (PoseMeasurement(0.02, (1.0, 2.0), None, np.eye(2)),)
    write_generic_drive(tmp_path, Drive(name="d", imu=imu, measurements=meas))
    drive = open_drive_from_config(load_dataset_config("datasets/generic_csv.yaml", [f"path={tmp_path}"]))
    np.testing.assert_array_equal(drive.imu.t_s, t)
    assert drive.measurements[0].xy_m.tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match=r"ground_truth='oxts' is not available for a generic_csv drive"):
        open_drive_from_config(DatasetConfig(path=str(tmp_path), format="generic_csv", ground_truth="oxts"))
    with pytest.raises(FileNotFoundError, match="no such folder"):
        open_drive_from_config(DatasetConfig(path=str(tmp_path / "absent"), format="generic_csv"))


def test_gtsam_kitti_example_reads_the_wheel_logs():
    from geoloc.io.gtsam_kitti import read_gtsam_kitti_gps

    drive = open_drive_from_config(load_dataset_config("datasets/gtsam_kitti.yaml"))
    n_gps = len(read_gtsam_kitti_gps())
    assert len(drive.ground_truth) == n_gps and len(drive.measurements) == math.ceil(n_gps / 10)
    assert len(drive.imu) > 40_000 and drive.anchor is None


def test_gtsam_kitti_folder_must_hold_the_logs(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"KittiEquivBiasedImu_metadata\.txt: no such file"):
        open_drive_from_config(DatasetConfig(path=str(tmp_path), format="gtsam_kitti"))


@pytest.mark.parametrize(
    ("yaml_text", "problem"),
    [
        ("path: x\nformat: kitti\n", r"format='kitti': expected one of"),
        ("path: x\nground_truth: gps\n", r"ground_truth='gps': expected one of"),
        ("format: kitti360\n", r"path is required for format 'kitti360'"),
        ("path: x\ngps_every_n: 5\n", r"gps_every_n is an option of format 'gtsam_kitti' only"),
        ("format: gtsam_kitti\nsequence: s\n", r"sequence is not an option of format 'gtsam_kitti'"),
        ("format: gtsam_kitti\ngps_every_n: 0\n", r"gps_every_n=0: must be >= 1"),
        ("path: x\ncolour: red\n", r"colour"),
    ],
)
def test_bad_configs_name_the_file_and_the_key(tmp_path, yaml_text, problem):
    path = tmp_path / "dataset.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ConfigError, match=problem) as err:
        load_dataset_config(path)
    assert str(path) in str(err.value)
