"""``geoloc track|smooth|compare`` on a small synthetic generic CSV drive written in tmp_path."""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest

from geoloc.io.generic_csv import write_generic_drive
from geoloc.io.tum import read_tum
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import Drive, PoseSeries
from runners._estimators import ROWS, route_overrides
from runners.cli import main

FAST = ["isam2.isam2.lag_s=2", "batch.batch.covariance=false"]


@lru_cache(maxsize=1)
def _sim_drive() -> Drive:
    motion = random_drive_motion(seed=4, duration_s=20.0)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(5))
    # 2 Hz measurements at the ground-truth epochs (every 0.5 s)
    meas = simulate_pose_measurements(
        motion, 2.0, 0.5, np.deg2rad(0.5), np.random.default_rng(6), t_start_s=float(motion.t_s[0]) + 0.5
    )
    gt = motion.at(np.arange(motion.t_s[0], motion.t_s[-1], 0.5)).poses()
    return Drive(name="sim", imu=imu, ground_truth=PoseSeries(gt.t_s, gt.T_world_body), measurements=meas)


@pytest.fixture
def drive_dir(tmp_path):
    folder = tmp_path / "drive"
    write_generic_drive(folder, _sim_drive())
    return folder


def test_compare_writes_every_row(drive_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["compare", str(drive_dir), *FAST, "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    result = json.loads((out / "comparison.json").read_text())
    assert set(result["estimators"]) == set(ROWS)
    for row in ROWS:
        assert row in printed
        r = result["estimators"][row]
        for key in ("ape_mean_m", "ape_rmse_m", "ape_median_m", "ape_max_m", "yaw_mean_deg", "tracked", "runtime_s"):
            assert key in r, (row, key)
        tum = read_tum(out / f"{row}.tum")
        assert len(tum) == r["n_states"]
    ape = {row: result["estimators"][row]["ape_mean_m"] for row in ROWS}
    assert ape["imu_only"] > ape["ekf"] and ape["batch"] < 1.0
    assert (out / "comparison.png").is_file() and (out / "errors.png").is_file()
    # metrics at the ground-truth epochs after the start (every 0.5 s), states at those and every measurement
    gt_t = _sim_drive().ground_truth.t_s
    assert result["estimators"]["batch"]["n_epochs"] == len(gt_t) - 1
    assert result["estimators"]["batch"]["n_states"] == len(
        np.union1d(gt_t, [m.t_s for m in _sim_drive().measurements])
    )
    assert "held_out" not in result["estimators"]["batch"]


def test_track_and_smooth(drive_dir, tmp_path):
    out = tmp_path / "track"
    # overrides may come after options too
    assert main(["track", str(drive_dir), "--estimator", "isam2", "--out", str(out), "isam2.lag_s=2"]) == 0
    result = json.loads((out / "metrics.json").read_text())
    assert set(result["estimators"]) == {"isam2_online", "isam2_smoothed"}
    assert result["estimators"]["isam2_online"]["fallbacks"] == []
    out = tmp_path / "smooth"
    assert main(["smooth", str(drive_dir), "--out", str(out), "--set", "batch.covariance=false"]) == 0
    result = json.loads((out / "metrics.json").read_text())
    assert result["estimators"]["batch"]["tracked"] is True
    assert (out / "batch.tum").is_file()


def test_held_out_epochs_are_evaluated(tmp_path):
    # measurements only every 2 s while ground truth is every 0.5 s: the other epochs are held out
    d = _sim_drive()
    sparse = Drive(name="sparse", imu=d.imu, ground_truth=d.ground_truth, measurements=d.measurements[::4])
    folder = tmp_path / "sparse"
    write_generic_drive(folder, sparse)
    out = tmp_path / "out"
    assert main(["compare", str(folder), *FAST, "--estimators", "ekf,batch", "--out", str(out), "--no-progress"]) == 0
    result = json.loads((out / "comparison.json").read_text())
    held = result["estimators"]["batch"]["held_out"]
    assert held["n_epochs"] == len(np.setdiff1d(d.ground_truth.t_s[1:], [m.t_s for m in sparse.measurements]))
    assert held["n_epochs"] < result["estimators"]["batch"]["n_epochs"]


def test_bad_inputs_give_clear_errors(drive_dir, tmp_path, caplog):
    assert main(["compare", str(drive_dir), "lag_s=3", "--out", str(tmp_path / "o")]) == 1
    assert "expected PREFIX.key=value" in caplog.text
    assert main(["track", str(drive_dir), "isam2.no_such_key=1", "--out", str(tmp_path / "o")]) == 1
    assert "no_such_key" in caplog.text
    assert main(["compare", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    # measurements after the IMU's end are dropped with a warning, the run goes on
    d = _sim_drive()
    late = type(d.measurements[0])(d.imu.t_s[-1] + 5.0, [0.0, 0.0], 0.0, np.eye(3))
    folder = tmp_path / "late"
    write_generic_drive(
        folder, Drive(name="late", imu=d.imu, ground_truth=d.ground_truth, measurements=(*d.measurements, late))
    )
    caplog.clear()
    assert main(["track", str(folder), "--estimator", "ekf", "--out", str(tmp_path / "o2"), "--no-progress"]) == 0
    assert "outside the IMU's time span" in caplog.text


def test_route_overrides():
    assert route_overrides(["isam2.isam2.lag_s=3", "start.velocity=unknown"], ["isam2", "ekf"]) == {
        "start": ["velocity=unknown"],
        "metrics": [],
        "isam2": ["isam2.lag_s=3"],
        "ekf": [],
    }
    assert route_overrides(["isam2.lag_s=3"], ["isam2"], default="isam2")["isam2"] == ["isam2.lag_s=3"]
