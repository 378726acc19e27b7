"""The estimators with their shipped configs on faulty measurements: outliers with wrong yaw, bursts of consistent
wrong matches, an outage, a start beyond the gate; and the fault injectors themselves."""

from __future__ import annotations

import math
from functools import cache, lru_cache

import numpy as np
import pytest

from factors.runs import load_estimator_config, load_run_configs, run_configs
from geoloc.metrics import evaluate_trajectory
from geoloc.sim.faults import with_bursts, with_outage, with_outliers
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import Drive, PoseSeries

SEED = 7


DURATION_S = 60.0


@lru_cache(maxsize=1)
def _base():
    motion = random_drive_motion(seed=SEED, duration_s=DURATION_S)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(SEED + 1))
    clean = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(SEED + 2))
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in clean]])
    poses = motion.at(t_gt).poses()
    return imu, clean, PoseSeries(poses.t_s, poses.T_world_body)


@cache
def _variant(name: str):
    """The measurements of a named variant of the base drive (and the fault intervals)."""
    _, clean, _ = _base()
    if name == "clean":
        return clean, ()
    if name == "outliers":
        return with_outliers(clean, np.random.default_rng(1), 0.2), ()
    if name == "bursts":
        return with_bursts(clean, np.random.default_rng(2), margin_s=10.0)
    if name == "outage":
        kept, interval = with_outage(clean, 30.0, 15.0)
        return kept, (interval,)
    raise KeyError(name)


@cache
def _run(variant: str, names=("ekf", "isam2", "batch"), overrides=()):
    """Every estimator of ``names`` with the shipped configs on a variant: label -> EstimatorRun."""
    imu, _, gt = _base()
    drive = Drive(name=variant, imu=imu, ground_truth=gt, measurements=_variant(variant)[0])
    _, runs = run_configs(drive, load_run_configs(names, list(overrides)), progress=False)
    return {r.label: r for r in runs}


# ------------------------------------------------------------------ the injectors


def test_fault_injectors_change_only_the_fault():
    _, clean, _ = _base()
    rng = np.random.default_rng(0)
    out = with_outliers(clean, rng, 0.2)
    bad = [o for o, c in zip(out, clean, strict=True) if o.source == "sim_outlier"]
    assert 0.1 < len(bad) / len(clean) < 0.3
    for o, c in zip(out, clean, strict=True):
        off = np.linalg.norm(o.xy_m - c.xy_m)
        dyaw = abs(math.remainder(o.yaw_rad - c.yaw_rad, 2 * math.pi))
        if o.source == "sim_outlier":
            assert 5.0 <= off <= 50.0 and math.radians(5) - 1e-9 <= dyaw <= math.radians(30) + 1e-9
            assert np.array_equal(o.cov, c.cov)  # the nominal covariance is kept
        else:
            assert o is c
    bursts, intervals = with_bursts(clean, rng, margin_s=10.0)
    assert len(intervals) == 3  # 10 % of 60 s in 2 s bursts
    for iv in intervals:
        inside = [(b, c) for b, c in zip(bursts, clean, strict=True) if iv.t_start_s <= b.t_s <= iv.t_end_s]
        assert len(inside) == 20 and all(b.source == "sim_burst" for b, _ in inside)
        offsets = np.array([b.xy_m - c.xy_m for b, c in inside])
        assert np.allclose(offsets, offsets[0])  # all off in the same direction
    kept, outage = with_outage(clean, 20.0, 30.0)
    assert all(not (20.0 <= m.t_s < 50.0) for m in kept) and len(kept) == len(clean) - 300
    assert (outage.t_start_s, outage.t_end_s) == (20.0, 50.0)


# ------------------------------------------------------------------ the shipped configs


def test_graph_config_is_shared_and_overridable_per_estimator():
    isam2, batch = load_estimator_config("isam2"), load_estimator_config("batch")
    assert isam2.graph == batch.graph
    assert isam2.graph.measurement.robust != "none"  # robust by default
    other = load_estimator_config("isam2", None, ["graph.imu.gyro_noise_density_radps_rthz=2e-3"])
    assert other.graph.imu.gyro_noise_density_radps_rthz == 2e-3
    assert load_estimator_config("batch").graph.imu.gyro_noise_density_radps_rthz != 2e-3


def test_batch_rejects_an_unknown_initialization():
    from factors.batch import BatchSmoother

    cfg = load_estimator_config("batch", None, ["batch.initialization=magic"])
    with pytest.raises(ValueError, match="batch.initialization"):
        BatchSmoother(cfg)


# ------------------------------------------------------------------ faults


def test_outliers_with_wrong_yaw_do_not_poison_the_smoothers():
    ref, runs = _run("clean"), _run("outliers")
    for label in ("batch", "isam2_smoothed", "isam2_online", "ekf"):
        assert runs[label].metrics.ape_mean_m <= 1.5 * ref[label].metrics.ape_mean_m, label
    assert runs["isam2_online"].metrics.ape_mean_m <= runs["ekf"].metrics.ape_mean_m
    assert runs["batch"].metrics.ape_mean_m < runs["isam2_online"].metrics.ape_mean_m
    n_out = sum(m.source == "sim_outlier" for m in _variant("outliers")[0])
    # every estimator says what it left out or down-weighted: about the outliers, not much more
    assert n_out * 0.9 <= runs["ekf"].extra["stats"]["rejected"] <= n_out * 1.1
    assert n_out * 0.9 <= runs["isam2_online"].extra["rejected"] <= n_out * 1.1
    assert n_out * 0.9 <= runs["batch"].extra["downweighted"] <= n_out * 1.3
    assert ref["isam2_online"].extra["rejected"] <= 0.01 * len(_variant("clean")[0])


_FROM_MEASUREMENTS = ("batch.batch.initialization=measurements",)
_FROZEN = ("batch.graph.constraints.nonholonomic_form=velocity",)


def test_what_outliers_poison_in_a_start_from_the_measurements():
    """Started on the measurements (outliers 5-30 deg off in yaw among them), the velocity form of the
    non-holonomic constraint, frozen at those yaws, ends far off (measured: 138 m against 0.085 m from the gated
    EKF); the chord form freezes nothing and ends where the gated start does (0.086 m). The gated EKF stays the
    default start: it keeps the outliers out of the start values whatever the graph."""
    gated = _run("outliers")["batch"].metrics.ape_mean_m
    snapped = _run("outliers", ("batch",), _FROM_MEASUREMENTS)["batch"].metrics.ape_mean_m
    assert snapped < 1.5 * gated
    frozen_gated = _run("outliers", ("batch",), _FROZEN)["batch"].metrics.ape_mean_m
    frozen_snapped = _run("outliers", ("batch",), _FROZEN + _FROM_MEASUREMENTS)["batch"].metrics.ape_mean_m
    assert frozen_gated < 1.5 * gated and frozen_snapped > 100 * frozen_gated


def test_gnc_from_the_poisoned_start():
    """Graduated non-convexity from the same poisoned start (velocity form, started on the measurements) gets most
    of the way (measured 0.201 m; not all: the option stays off by default; docs/estimators.md)."""
    snapped = _run("outliers", ("batch",), _FROZEN + _FROM_MEASUREMENTS)["batch"].metrics.ape_mean_m
    gnc = _run("outliers", ("batch",), _FROZEN + _FROM_MEASUREMENTS + ("batch.batch.optimizer=gnc",))
    assert gnc["batch"].metrics.ape_mean_m < min(snapped / 3, 3 * _run("clean")["batch"].metrics.ape_mean_m)
    assert gnc["batch"].extra["downweighted"] >= 0.9 * sum(m.source == "sim_outlier" for m in _variant("outliers")[0])


@pytest.mark.parametrize("variant", ["bursts", "outage"])
def test_bursts_and_outages_are_survived_and_recovered_within_10_s(variant):
    ref, runs = _run("clean"), _run(variant)
    faults = _variant(variant)[1]
    assert faults
    for label, run in runs.items():
        assert run.metrics.ape_max_m < 5.0, label
        for f in faults:  # back to the clean drive's error 10 s after the fault (up to the next one)
            nxt = min([g.t_start_s for g in faults if g.t_start_s > f.t_end_s], default=np.inf)
            m, c = run.metrics, ref[label].metrics
            win = (m.t_s > f.t_end_s + 10.0) & (m.t_s < nxt)
            assert np.all(m.ape_m[win] <= 1.5 * c.ape_m[win] + 0.1), (label, f)


def test_isam2_started_beyond_its_gate_recovers():
    """A start 15 m off (its covariance says 0.5 m): every measurement fails the gate; after 5 s iSAM2 accepts
    them until one passes the gate again (as the EKF re-initialises), and is back on track."""
    imu, clean, gt = _base()
    T0 = gt.T_world_body.copy()
    T0[0, :2, 3] += (12.0, -9.0)
    drive = Drive(name="offset_start", imu=imu, ground_truth=PoseSeries(gt.t_s, T0), measurements=clean)
    _, runs = run_configs(drive, load_run_configs(("isam2",), ["start.velocity=unknown"]), progress=False)
    online = next(r for r in runs if r.label == "isam2_online")
    assert len(online.extra["resets_t_s"]) == 1, online.extra["resets_t_s"]
    assert 5.0 <= online.extra["resets_t_s"][0] - gt.t_s[0] <= 5.5
    m = evaluate_trajectory(online.trajectory, gt)
    assert np.all(m.ape_m[m.t_s > gt.t_s[0] + 10.0] < 1.0)


def test_ekf_braking_to_a_stop_in_an_outage_does_not_reverse():
    """Seed 13 stops at 141-150 s: during an outage from 126 s the integrated deceleration's error took the EKF's
    speed to -0.8 m/s (16 m behind at the end); projected onto v >= 0 it stays near the stop."""
    motion = random_drive_motion(seed=13, duration_s=300.0)  # the drive depends on its duration
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(14))
    clean = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(15))
    kept, _ = with_outage(clean, 126.0, 30.0)
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in clean]])
    poses = motion.at(t_gt).poses()
    drive = Drive(name="stop", imu=imu, ground_truth=PoseSeries(poses.t_s, poses.T_world_body), measurements=kept)
    err = {}
    for reverse in (False, True):
        _, runs = run_configs(drive, load_run_configs(("ekf",), [f"ekf.allow_reverse={reverse}"]), progress=False)
        m = runs[0].metrics
        err[reverse] = m.ape_m[(m.t_s > 145.0) & (m.t_s < 156.0)].max()
    assert err[False] < 0.5 * err[True]


def test_conservative_imu_white_noise_holds_an_imu_5x_noisier_than_its_datasheet():
    """The graph's white noise is 3x the datasheet's. A 60 s drive whose IMU is 5x the datasheet in white noise
    and bias walks (measured: EKF 0.138 m; shipped figures online iSAM2 0.143, smoothed 0.083, batch 0.076 m;
    with the datasheet's figures 0.187, 0.110 and 0.105 m)."""
    from dataclasses import replace

    motion = random_drive_motion(seed=SEED, duration_s=DURATION_S)
    b = ImuNoiseConfig()
    noise = replace(
        b,
        accel_noise_density_mps2_rthz=5 * b.accel_noise_density_mps2_rthz,
        gyro_noise_density_radps_rthz=5 * b.gyro_noise_density_radps_rthz,
        accel_bias_rw_mps2_rts=5 * b.accel_bias_rw_mps2_rts,
        gyro_bias_rw_radps_rts=5 * b.gyro_bias_rw_radps_rts,
    )
    imu = simulate_imu(motion, None, noise, np.random.default_rng(SEED + 1))
    _, clean, gt = _base()
    drive = Drive(name="noisy_imu", imu=imu, ground_truth=gt, measurements=clean)
    datasheet = [
        f"{e}.graph.imu.{k}={v}"
        for e in ("isam2", "batch")
        for k, v in (
            ("accel_noise_density_mps2_rthz", b.accel_noise_density_mps2_rthz),
            ("gyro_noise_density_radps_rthz", b.gyro_noise_density_radps_rthz),
        )
    ]
    ape = {}
    for name, overrides in (("shipped", []), ("datasheet", datasheet)):
        _, runs = run_configs(drive, load_run_configs(("ekf", "isam2", "batch"), overrides), progress=False)
        ape[name] = {r.label: r.metrics.ape_mean_m for r in runs}
    shipped = ape["shipped"]
    assert shipped["batch"] < shipped["ekf"] and shipped["isam2_smoothed"] < shipped["ekf"]
    assert shipped["isam2_online"] <= 1.1 * shipped["ekf"]
    for row in ("isam2_online", "isam2_smoothed", "batch"):
        assert shipped[row] < 0.85 * ape["datasheet"][row], row
