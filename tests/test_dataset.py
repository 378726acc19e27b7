"""``geoloc dataset``: many drives as tasks (geoloc.experiment.dataset), in this process and on a local Dask
cluster; folders named by the config, reruns skipping finished drives, failed drives reported."""

from __future__ import annotations

import json
import shutil
from functools import lru_cache

import numpy as np
import pytest

from geoloc.experiment import load_run_configs
from geoloc.experiment.dataset import dataset_tasks, find_drives, format_summary, run_dataset, task_key
from geoloc.io.generic_csv import write_generic_drive
from geoloc.io.run_folder import MANIFEST
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import Drive, PoseSeries
from runners.cli import main

NAMES = ["ekf", "batch"]
FAST = ["batch.batch.covariance=false"]


@lru_cache(maxsize=4)
def _sim_drive(seed: int) -> Drive:
    motion = random_drive_motion(seed=seed, duration_s=15.0)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(seed + 1))
    meas = simulate_pose_measurements(
        motion, 2.0, 0.5, np.deg2rad(0.5), np.random.default_rng(seed + 2), t_start_s=float(motion.t_s[0]) + 0.5
    )
    gt = motion.at(np.arange(motion.t_s[0], motion.t_s[-1], 0.5)).poses()
    return Drive(name=f"sim{seed}", imu=imu, ground_truth=PoseSeries(gt.t_s, gt.T_world_body), measurements=meas)


@pytest.fixture
def drives(tmp_path):
    """A folder of two generic CSV drives and one folder that is not a drive."""
    root = tmp_path / "drives"
    for seed in (4, 9):
        write_generic_drive(root / f"d{seed}", _sim_drive(seed))
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a drive")
    return root


def test_find_drives_expands_a_folder_of_drives(drives):
    assert [d for d, _ in find_drives([drives])] == [str(drives / "d4"), str(drives / "d9")]
    assert find_drives([drives / "d9"]) == [(str(drives / "d9"), None)]
    with pytest.raises(ValueError, match="notes: neither a drive folder nor a folder of drives"):
        find_drives([drives / "notes"])
    with pytest.raises(FileNotFoundError, match="no such folder"):
        find_drives([drives / "missing"])


def test_the_folder_key_follows_the_config():
    a, b = load_run_configs(NAMES), load_run_configs(NAMES, ["ekf.gate=false"])
    assert task_key(a, mode="auto") == task_key(load_run_configs(NAMES), mode="auto")
    assert task_key(a, mode="auto") != task_key(b, mode="auto")
    assert task_key(a, mode="auto") != task_key(a, mode="drive")


def test_in_process_run_then_rerun_skips_and_a_failed_drive_does_not_stop_the_others(drives, tmp_path):
    cfg = load_run_configs(NAMES, FAST)
    out = tmp_path / "out"
    tasks = dataset_tasks([drives], cfg, out)
    assert [t.name for t in tasks] == ["d4", "d9"]
    assert all(t.out_dir.startswith(str(out / t.name) + "-") for t in tasks)
    first = run_dataset(tasks, workers=0)
    assert first.counts() == {"done": 2, "skipped": 0, "failed": 0}
    for o in first.outcomes:
        assert set(o.rows) >= {"ekf", "batch"} and o.rows["batch"]["ape_mean_m"] < 1.0 and o.mode == "drive"
        manifest = json.loads((tmp_path / o.out_dir / MANIFEST).read_text())
        assert manifest["dataset_key"] == tasks[0].key
    again = run_dataset(dataset_tasks([drives], cfg, out), workers=0)
    assert again.counts() == {"done": 0, "skipped": 2, "failed": 0}
    assert [o.rows for o in again.outcomes] == [o.rows for o in first.outcomes]
    # another config: new folders beside the old; a drive broken since (its IMU file emptied) fails alone
    (drives / "d4" / "imu.csv").write_text("")
    other = run_dataset(dataset_tasks([drives], load_run_configs(NAMES, [*FAST, "ekf.gate=false"]), out), workers=0)
    assert [o.status for o in other.outcomes] == ["failed", "done"]
    assert "imu.csv" in other.outcomes[0].error
    assert not any(p.name.startswith("d4-") and p.name != tasks[0].out_dir.split("/")[-1] for p in out.iterdir())
    assert len(list(out.glob("d9-*"))) == 2
    table = format_summary(other)
    assert "failed" in table and "d9" in table and "1 failed" in table


def test_a_local_dask_cluster_gives_the_figures_of_the_in_process_run(drives, tmp_path):
    cfg = load_run_configs(NAMES, FAST)
    alone = run_dataset(dataset_tasks([drives], cfg, tmp_path / "alone"), workers=0)
    seen = []
    dask = run_dataset(dataset_tasks([drives], cfg, tmp_path / "dask"), workers=1, on_outcome=seen.append)
    assert dask.workers == 1 and dask.scheduler.startswith("tcp://127.0.0.1")
    assert sorted(o.name for o in seen) == ["d4", "d9"]
    assert all(o.worker.startswith("tcp://") for o in dask.outcomes)
    strip = lambda r: {k: {m: v for m, v in row.items() if m != "runtime_s"} for k, row in r.items()}  # noqa: E731
    assert [strip(o.rows) for o in dask.outcomes] == [strip(o.rows) for o in alone.outcomes]


def test_the_command_writes_the_summary_and_fails_when_a_drive_fails(drives, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["dataset", str(drives / "d9"), "--out", str(out), "--workers", "0", "--estimators", "ekf"]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"] == {"done": 1, "skipped": 0, "failed": 0}
    assert "d9" in capsys.readouterr().out
    shutil.copytree(drives / "d9", drives / "broken")
    (drives / "broken" / "imu.csv").write_text("t_s,ax\n1,2\n")
    assert main(["dataset", str(drives / "broken"), str(drives / "d9"), "--out", str(out), "--workers", "0",
                 "--estimators", "ekf"]) == 1  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"] == {"done": 0, "skipped": 1, "failed": 1}
