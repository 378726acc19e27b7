"""The estimator registry (geoloc.estimation.registry): what the entry points register, what a spec must say,
and that an estimator added at run time goes through runs, tables and the closed loop's row list with no name
chain to edit."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from geoloc.estimation import registry
from geoloc.estimation.ekf import EkfConfig, EkfEstimator
from geoloc.estimation.registry import EstimatorSpec, build, estimator_names, get_spec, load_estimator_config
from geoloc.experiment import estimator_rows, load_run_configs, run_configs
from geoloc.experiment.closed_loop import closed_loop_rows
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import Drive, PoseSeries


def test_the_entry_points_register_every_shipped_estimator_in_table_order():
    assert estimator_names() == ("imu_only", "ekf", "isam2", "batch")
    assert estimator_rows() == ("imu_only", "ekf", "isam2_online", "isam2_smoothed", "batch")
    assert closed_loop_rows() == (*estimator_rows(), "batch_2nd_pass")
    assert closed_loop_rows(["ekf", "batch"], second_pass=False) == ("ekf", "batch")


def test_capabilities_say_how_each_estimator_runs_in_the_loop():
    caps = {n: (get_spec(n).takes_measurements, get_spec(n).causal, get_spec(n).smooths) for n in estimator_names()}
    assert caps == {
        "imu_only": (False, True, False),
        "ekf": (True, True, False),
        "isam2": (True, True, True),
        "batch": (True, False, True),  # its prediction has no covariance: it smooths a loop's registrations
    }
    assert get_spec("batch").uses == ("ekf",)
    assert dict(get_spec("isam2").shared_sections) == {"graph": "estimators/graph.yaml"}


def test_unknown_and_duplicate_names_and_bad_specs_are_errors():
    with pytest.raises(ValueError, match=r"unknown estimator 'ukf'.*'ekf'"):
        get_spec("ukf")
    with pytest.raises(ValueError, match="unknown estimator 'ukf'"):
        load_run_configs(["ukf"])
    with pytest.raises(ValueError, match="registered twice"):
        registry.register(replace(get_spec("ekf")))
    with pytest.raises(ValueError, match="not causal|final"):
        EstimatorSpec("x", EkfConfig, "estimators/ekf.yaml", lambda c, T, o: EkfEstimator(c, T), (("x", "online"),))
    with pytest.raises(ValueError, match="no rows"):
        EstimatorSpec("x", EkfConfig, "estimators/ekf.yaml", lambda c, T, o: EkfEstimator(c, T), ())


def test_build_loads_the_shipped_config_and_each_estimator_reports_statistics():
    for name in estimator_names():
        json.dumps(build(name).statistics())  # JSON-ready, also before a run
    assert build("ekf").cfg == load_estimator_config("ekf") == EkfConfig()


@pytest.fixture
def extra_estimator():
    """An estimator registered at run time: the EKF with its gate off, under a name of its own."""
    spec = EstimatorSpec(
        name="ekf_ungated",
        schema=EkfConfig,
        config_file="estimators/ekf.yaml",
        build=lambda cfg, T_body_imu, configs: EkfEstimator(replace(cfg, gate=False), T_body_imu),
        rows=(("ekf_ungated", "causal"),),
        order=15,
    )
    registry.register(spec)
    yield spec
    registry.unregister(spec.name)


def test_an_estimator_registered_at_run_time_runs_like_a_shipped_one(extra_estimator):
    assert estimator_names() == ("imu_only", "ekf", "ekf_ungated", "isam2", "batch")
    assert "ekf_ungated" in closed_loop_rows()
    motion = random_drive_motion(seed=4, duration_s=20.0)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(5))
    meas = simulate_pose_measurements(motion, 2.0, 0.5, np.deg2rad(0.5), np.random.default_rng(6),
                                      t_start_s=float(motion.t_s[0]) + 0.5)  # fmt: skip
    gt = motion.at(np.arange(motion.t_s[0], motion.t_s[-1], 0.5)).poses()
    drive = Drive(name="sim", imu=imu, ground_truth=PoseSeries(gt.t_s, gt.T_world_body), measurements=meas)
    cfg = load_run_configs(["ekf", "ekf_ungated"], ["ekf_ungated.gate_probability=0.99"])
    assert cfg.estimators["ekf_ungated"].gate_probability == 0.99  # its own section of overrides
    _, runs = run_configs(drive, cfg, progress=False)
    rows = {r.label: r for r in runs}
    assert list(rows) == ["ekf", "ekf_ungated"]
    assert rows["ekf_ungated"].metrics.ape_mean_m < 1.0
    assert rows["ekf_ungated"].extra["rejected"] == 0  # ungated: nothing rejected
