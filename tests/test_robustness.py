"""The estimators with their shipped configs on faulty measurements: outliers with wrong yaw, bursts of consistent
wrong matches, an outage, a start beyond the gate; and the fault injectors themselves."""

from __future__ import annotations

import math
from functools import cache, lru_cache

import numpy as np
import pytest

from geoloc.experiment import load_estimator_config, load_run_configs, run_configs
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
    """20 % outliers 5-50 m and 5-30 deg off, with the nominal covariance. Bounds from the spread over seeds 1-12
    (benchmarks/bench_reproducibility.py; seed 7 is this test's): with outliers over clean at most 1.37 (batch,
    seed 7) for every row, online iSAM2 over the EKF 0.82-1.06, batch over online iSAM2 0.36-0.67. Online iSAM2 is
    not held to "at most the EKF" on one drive: that ratio spans 1 across seeds (the benchmark's mean over seeds
    carries the ordering). Negative control: iSAM2 without its gate and robust kernel (2.27 m) breaks both of
    its bounds (0.165 and 0.174 m) by more than 3x."""
    ref, runs = _run("clean"), _run("outliers")
    for label in ("batch", "isam2_smoothed", "isam2_online", "ekf"):
        assert runs[label].metrics.ape_mean_m <= 1.5 * ref[label].metrics.ape_mean_m, label
    assert runs["isam2_online"].metrics.ape_mean_m <= 1.25 * runs["ekf"].metrics.ape_mean_m
    assert runs["batch"].metrics.ape_mean_m <= 0.8 * runs["isam2_online"].metrics.ape_mean_m
    n_out = sum(m.source == "sim_outlier" for m in _variant("outliers")[0])
    # every estimator says what it left out or down-weighted: about the outliers, not much more
    assert n_out * 0.9 <= runs["ekf"].extra["stats"]["rejected"] <= n_out * 1.1
    assert n_out * 0.9 <= runs["isam2_online"].extra["rejected"] <= n_out * 1.1
    assert n_out * 0.9 <= runs["batch"].extra["downweighted"] <= n_out * 1.3
    assert ref["isam2_online"].extra["rejected"] <= 0.01 * len(_variant("clean")[0])
    plain = _run("outliers", ("isam2",), ("isam2.isam2.gate=false", "isam2.graph.measurement.robust=none"))
    assert plain["isam2_online"].metrics.ape_mean_m > 3 * 1.5 * ref["isam2_online"].metrics.ape_mean_m
    assert plain["isam2_online"].metrics.ape_mean_m > 3 * 1.25 * runs["ekf"].metrics.ape_mean_m


_FROM_MEASUREMENTS = ("batch.batch.initialization=measurements",)
# the velocity form with the relinearize pass that refreezes its directions around the solution (factors/config.py)
_FROZEN = ("batch.graph.constraints.nonholonomic_form=velocity", "batch.batch.relinearize_passes=1")


def test_what_outliers_poison_in_a_start_from_the_measurements():
    """Started on the measurements (outliers 5-30 deg off in yaw among them), the velocity form of the
    non-holonomic constraint, frozen at those yaws, ends far off (measured: 123 m against 0.078 m from the gated
    EKF); the chord form freezes nothing and ends where the gated start does (0.079 m both). The gated EKF stays the
    default start: it keeps the outliers out of the start values whatever the graph."""
    gated = _run("outliers")["batch"].metrics.ape_mean_m
    snapped = _run("outliers", ("batch",), _FROM_MEASUREMENTS)["batch"].metrics.ape_mean_m
    assert snapped < 1.5 * gated
    frozen_gated = _run("outliers", ("batch",), _FROZEN)["batch"].metrics.ape_mean_m
    frozen_snapped = _run("outliers", ("batch",), _FROZEN + _FROM_MEASUREMENTS)["batch"].metrics.ape_mean_m
    assert frozen_gated < 1.5 * gated and frozen_snapped > 100 * frozen_gated


def test_gnc_from_the_poisoned_start():
    """Graduated non-convexity from the same poisoned start (velocity form, started on the measurements, 123 m off)
    gets most of the way: measured 0.177 m, 3.1x the clean drive's batch (1.8-3.7x over seeds 1-12, up to 4.2x on
    21-23; not all the way: the option stays off by default; docs/estimators.md); it down-weights 132 measurements
    for 117 outliers (1.09-1.20x over the seeds)."""
    snapped = _run("outliers", ("batch",), _FROZEN + _FROM_MEASUREMENTS)["batch"].metrics.ape_mean_m
    gnc = _run("outliers", ("batch",), _FROZEN + _FROM_MEASUREMENTS + ("batch.batch.optimizer=gnc",))
    assert gnc["batch"].metrics.ape_mean_m < min(snapped / 100, 5 * _run("clean")["batch"].metrics.ape_mean_m)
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


NOISY_SEEDS = (7, 1, 2)


@cache
def _noisy_imu_runs(seed: int) -> dict[str, dict[str, float]]:
    """A 60 s drive whose IMU is 5x the datasheet in white noise and bias walks: mean APE of every row with the
    shipped configs (``shipped``) and of the graph's rows with the datasheet's white noise (``datasheet``)."""
    motion = random_drive_motion(seed=seed, duration_s=DURATION_S)
    b = ImuNoiseConfig()
    noise = b.scaled(white_noise=5.0, bias_rw=5.0)
    imu = simulate_imu(motion, None, noise, np.random.default_rng(seed + 1))
    clean = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(seed + 2))
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in clean]])
    poses = motion.at(t_gt).poses()
    drive = Drive(name="noisy_imu", imu=imu, ground_truth=PoseSeries(poses.t_s, poses.T_world_body), measurements=clean)
    datasheet = [
        f"{e}.graph.imu.{k}={getattr(b, k)}"
        for e in ("isam2", "batch")
        for k in ("accel_noise_density_mps2_rthz", "gyro_noise_density_radps_rthz")
    ]
    ape = {}
    for name, names, overrides in (
        ("shipped", ("ekf", "isam2", "batch"), []),
        ("datasheet", ("isam2", "batch"), datasheet),
    ):
        _, runs = run_configs(drive, load_run_configs(names, overrides), progress=False)
        ape[name] = {r.label: r.metrics.ape_mean_m for r in runs}
    return ape


def test_conservative_imu_white_noise_holds_an_imu_5x_noisier_than_its_datasheet():
    """The graph's white noise is 3x the datasheet's. On drives whose IMU is 5x the datasheet in white noise and
    bias walks the shipped graph beats the datasheet's white noise, and the smoothers beat the EKF.

    One drive is too close to call: over seeds 1-12 shipped / datasheet spans 0.69-1.06 for online iSAM2 (0.64-0.99
    smoothed, 0.42-0.90 batch) and online iSAM2 / EKF 0.86-1.15. So these two are asserted on the APEs summed over
    three drives: measured on seeds 7, 1, 2 shipped / datasheet 0.77 online, 0.77 smoothed, 0.67 batch (at most 0.94,
    0.93, 0.82 for any three of seeds 1-12), online iSAM2 / EKF 1.01 (at most 1.12). Per drive, batch and smoothed
    iSAM2 over the EKF: 0.45-0.72. Negative control: with the datasheet's white noise the ratio is 1.
    """
    runs = [_noisy_imu_runs(s) for s in NOISY_SEEDS]

    def total(name: str, row: str) -> float:
        return sum(r[name][row] for r in runs)

    for r in runs:
        assert r["shipped"]["batch"] < 0.8 * r["shipped"]["ekf"]
        assert r["shipped"]["isam2_smoothed"] < 0.8 * r["shipped"]["ekf"]
    assert total("shipped", "isam2_online") <= 1.15 * total("shipped", "ekf")
    for row in ("isam2_online", "isam2_smoothed", "batch"):
        assert total("shipped", row) < 0.95 * total("datasheet", row), row
