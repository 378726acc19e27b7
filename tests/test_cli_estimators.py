"""``geoloc track|smooth|compare`` on a small synthetic generic CSV drive written in tmp_path."""

from __future__ import annotations

import json
import re
from functools import lru_cache

import numpy as np
import pytest

from geoloc.estimation.registry import build, estimator_names
from geoloc.experiment import (
    MeasurementConfig,
    estimator_rows,
    load_profile,
    load_run_configs,
    prepare_inputs,
    route_overrides,
    run_named,
)
from geoloc.io.generic_csv import write_generic_drive
from geoloc.io.tum import read_tum
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import Drive, PoseSeries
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
    assert set(result["estimators"]) == set(estimator_rows())
    for row in estimator_rows():
        assert row in printed
        r = result["estimators"][row]
        for key in ("ape_mean_m", "ape_rmse_m", "ape_median_m", "ape_max_m", "yaw_mean_deg", "tracked", "runtime_s"):
            assert key in r, (row, key)
        tum = read_tum(out / f"{row}.tum")
        assert len(tum) == r["n_states"]
    ape = {row: result["estimators"][row]["ape_mean_m"] for row in estimator_rows()}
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
        "measurements": [],
        "validation": [],
        "tracking": [],
        "isam2": ["isam2.lag_s=3"],
        "ekf": [],
        "graph": [],  # iSAM2's shared section: the factor graph
    }
    assert route_overrides(["isam2.lag_s=3"], ["isam2"], default="isam2")["isam2"] == ["isam2.lag_s=3"]
    assert route_overrides(["graph.imu.gravity_mps2=9.8"], ["isam2", "batch"])["graph"] == ["imu.gravity_mps2=9.8"]


def test_the_shared_graph_section_reaches_every_estimator_that_reads_it(tmp_path):
    """``graph.KEY`` on the command line and a profile's ``graph:`` section set iSAM2's and batch's graph at once;
    an estimator's own section comes after it."""
    cfg = load_run_configs(["ekf", "isam2", "batch"], ["graph.constraints.lateral_sigma_mps=0.3"])
    assert cfg.estimators["isam2"].graph.constraints.lateral_sigma_mps == 0.3
    assert cfg.estimators["batch"].graph.constraints.lateral_sigma_mps == 0.3
    profile = tmp_path / "p.yaml"
    profile.write_text(
        "graph:\n  constraints:\n    z_sigma_m: 2.0\nbatch:\n  graph:\n    constraints:\n      z_sigma_m: 3.0\n"
    )
    cfg = load_run_configs(["isam2", "batch"], ["batch.graph.imu.gravity_mps2=9.8"], str(profile))
    assert cfg.estimators["isam2"].graph.constraints.z_sigma_m == 2.0
    assert cfg.estimators["batch"].graph.constraints.z_sigma_m == 3.0  # its own section wins
    assert cfg.estimators["batch"].graph.imu.gravity_mps2 == 9.8
    assert cfg.estimators["isam2"].graph.imu.gravity_mps2 == 9.81
    default = load_run_configs(["isam2"])
    assert default.estimators["isam2"].graph.constraints.z_sigma_m == 5.0


def test_supporting_estimators_read_the_run_s_profile_and_overrides():
    """Batch's initialising EKF and, for batch alone in the closed loop, the loop's iSAM2 are configured by the
    run (profile and command line), not by their shipped files."""
    cfg = load_run_configs(["batch"], ["ekf.gate_probability=0.99", "isam2.isam2.lag_s=7"])
    assert set(cfg.estimators) == {"batch"}
    assert cfg.config_of("ekf").gate_probability == 0.99
    assert cfg.config_of("isam2").isam2.lag_s == 7.0
    est = build("batch", cfg.config_of("batch"), None, cfg.build_configs())
    assert est.initializer().cfg.gate_probability == 0.99
    alone = load_run_configs(["ekf"])
    assert alone.support == {}


def test_profile_is_applied_and_overrides_come_last(drive_dir, tmp_path):
    profile = tmp_path / "strict.yaml"
    # a threshold no estimate meets: every row is "lost"; the profile also carries the fast settings
    profile.write_text("metrics:\n  lost_threshold_m: 1.0e-4\nbatch:\n  batch:\n    covariance: false\n")
    out = tmp_path / "p"
    args = ["compare", str(drive_dir), "--estimators", "ekf,batch", "--out", str(out), "--no-progress"]
    assert main([*args, "--profile", str(profile)]) == 0
    result = json.loads((out / "comparison.json").read_text())
    assert result["profile"] == str(profile)
    assert [r["tracked"] for r in result["estimators"].values()] == [False, False]
    tum = read_tum(out / "batch.tum")
    assert len(tum) == result["estimators"]["batch"]["n_states"]
    assert main([*args, "--profile", str(profile), "metrics.lost_threshold_m=100"]) == 0
    result = json.loads((out / "comparison.json").read_text())
    assert [r["tracked"] for r in result["estimators"].values()] == [True, True]
    out = tmp_path / "t"
    assert main(["track", str(drive_dir), "--estimator", "ekf", "--out", str(out), "--profile", str(profile)]) == 0
    assert json.loads((out / "metrics.json").read_text())["estimators"]["ekf"]["tracked"] is False


def test_shipped_gtsam_kitti_profile():
    cfg = load_run_configs(("ekf", "isam2", "batch"), ["isam2.isam2.lag_s=10"], "gtsam_kitti")
    assert cfg.profile.endswith("configs/profiles/gtsam_kitti.yaml")
    assert cfg.measurements.position_sigma_m == 0.1
    assert cfg.start.velocity == "unknown" and cfg.start.sigma_xy_m == 0.1
    isam2, batch = cfg.estimators["isam2"], cfg.estimators["batch"]
    assert isam2.graph.imu.gyro_noise_density_radps_rthz == 4e-3
    assert batch.graph.imu.gyro_noise_density_radps_rthz == 4e-3  # tune_kitti_profile.py
    assert isam2.graph.constraints.roll_pitch_sigma_rad == 0.02 and batch.graph.constraints.z_sigma_m == 1.0
    assert isam2.graph.constraints.nonholonomic_form == "chord"  # the default: nothing frozen at 10 s fixes
    assert isam2.isam2.lag_s == 10.0  # the command line beats the profile's 30 s
    assert cfg.estimators["ekf"] == load_run_configs(("ekf",)).estimators["ekf"]


def test_position_sigma_replaces_the_measurement_covariance():
    d = _sim_drive()
    inputs = prepare_inputs(d, measurements_cfg=MeasurementConfig(position_sigma_m=0.2))
    for m, orig in zip(inputs.measurements, [m for m in d.measurements if m.t_s > inputs.t0_s], strict=True):
        np.testing.assert_allclose(m.cov, np.diag([0.04, 0.04, orig.cov[2, 2]]), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="position_sigma_m"):
        prepare_inputs(d, measurements_cfg=MeasurementConfig(position_sigma_m=-1.0))


def test_bad_profiles_name_the_file(tmp_path, drive_dir, caplog):
    with pytest.raises(FileNotFoundError, match="gtsam_kitti"):
        load_profile("no_such_profile")
    bad = tmp_path / "bad.yaml"
    bad.write_text("isam3:\n  lag_s: 1\n")
    with pytest.raises(ValueError, match=r"bad\.yaml.*unknown section 'isam3'"):
        load_profile(str(bad))
    bad.write_text("isam2:\n  no_such_key: 1\n")
    assert main(["compare", str(drive_dir), "--out", str(tmp_path / "o"), "--profile", str(bad)]) == 1
    assert "no_such_key" in caplog.text


def _defective_drive(tmp_path, name: str, csv_name: str, edit) -> str:
    folder = tmp_path / name
    write_generic_drive(folder, _sim_drive())
    path = folder / csv_name
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    return str(folder)


def _set_cell(lines: list[str], row: int, col: int, value: str) -> list[str]:
    cells = lines[row].split(",")
    cells[col] = value
    return [*lines[:row], ",".join(cells), *lines[row + 1 :]]


@pytest.mark.parametrize(
    ("csv_name", "edit", "expected"),
    [
        ("imu.csv", lambda ls: [*ls[:100], ls[101], ls[100], *ls[102:]], r"imu\.csv, line 102: t_s goes backwards"),
        (
            "imu.csv",
            lambda ls: _set_cell(ls, 200, 2, "nan"),
            r"imu\.csv, line 201: column ay_mps2: 'nan' is not finite",
        ),
        ("measurements.csv", lambda ls: _set_cell(ls, 3, 1, "nan"), r"measurements\.csv, line 4: column x_m"),
    ],
    ids=["unsorted_imu", "nan_imu", "nan_measurement"],
)
def test_defective_drive_files_name_file_line_and_field(tmp_path, caplog, csv_name, edit, expected):
    folder = _defective_drive(tmp_path, "bad", csv_name, edit)
    assert main(["compare", folder, "--estimators", "ekf", "--out", str(tmp_path / "o"), "--no-progress"]) == 1
    assert re.search(expected, caplog.text), caplog.text


def test_imu_gap_is_bridged_or_refused_by_policy(tmp_path, caplog):
    # 1 s of IMU removed (100 Hz): a gap over validation.max_imu_gap_s = 0.5 s
    folder = _defective_drive(tmp_path, "gap", "imu.csv", lambda ls: [*ls[:800], *ls[900:]])
    out = str(tmp_path / "o")
    assert main(["track", folder, "--estimator", "ekf", "--out", out, "--no-progress"]) == 0
    assert re.search(r"gap \(IMU\): 1 IMU gap\(s\) over 0\.5 s.*bridges them", caplog.text)
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["estimators"]["ekf"]["stats"]["gaps"] == 1
    caplog.clear()
    assert main(["track", folder, "--estimator", "ekf", "--out", out, "validation.imu_gap_policy=error"]) == 1
    assert "gap (IMU): 1 IMU gap(s) over 0.5 s" in caplog.text and "bridges" not in caplog.text


def test_every_estimator_gives_trajectories_with_xy_yaw_covariance():
    # one interface: every row has T_world_body and a finite, positive definite x, y, yaw covariance per epoch;
    # online, predict() after the last epoch returns a state with one too
    inputs = prepare_inputs(_sim_drive())
    cfg = load_run_configs(estimator_names(), ["isam2.isam2.lag_s=2"])
    for name in estimator_names():
        for run in run_named(name, inputs, cfg.estimators[name]):
            traj = run.trajectory
            assert traj.T_world_body.shape == (len(traj), 4, 4) and traj.cov_xy_yaw.shape == (len(traj), 3, 3)
            assert np.all(np.isfinite(traj.cov_xy_yaw)), run.label
            assert np.all(np.linalg.eigvalsh(traj.cov_xy_yaw) > 0), run.label
        t_next = float(run.trajectory.t_s[-1]) + 0.05
        pred = run.estimator.predict(t_next)
        assert pred.t_s == t_next and pred.T_world_body.shape == (4, 4), name
        if name != "batch":  # the batch smoother predicts from its recorded initial values, without a covariance
            assert np.all(np.linalg.eigvalsh(pred.cov_xy_yaw) > 0), name
