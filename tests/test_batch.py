"""Batch Levenberg-Marquardt smoothing: accuracy against online iSAM2, covariances, robustness, second pass."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_isam2 import graph_config_for, initial_from_truth, run_isam2, sim_case

from factors.batch import BatchSmoother
from factors.config import BatchConfig, BatchEstimatorConfig, Isam2Config, Isam2EstimatorConfig
from geoloc.estimation.interface import run_estimator
from geoloc.metrics import evaluate_trajectory
from geoloc.types import PoseMeasurement


def run_batch(case, cfg: BatchEstimatorConfig) -> tuple[BatchSmoother, object]:
    est = BatchSmoother(cfg)
    _, final = run_estimator(
        est, case.imu, case.measurements, initial_from_truth(case), float(case.ground_truth.t_s[0])
    )
    return est, final


def test_batch_beats_online_and_gives_consistent_covariances():
    case = sim_case()
    graph = graph_config_for(case.noise)
    est, final = run_batch(case, BatchEstimatorConfig(graph=graph))
    _, causal, _ = run_isam2(case, Isam2EstimatorConfig(graph=graph, isam2=Isam2Config(lag_s=3.0)))
    m_batch = evaluate_trajectory(final, case.ground_truth)
    assert m_batch.ape_mean_m < evaluate_trajectory(causal, case.ground_truth).ape_mean_m
    assert est.result is not None and est.result.final_error < est.result.initial_error
    assert final.label == "batch" and len(final) == len(case.measurements) + 1
    assert np.all(np.linalg.eigvalsh(final.cov_xy_yaw) > 0)
    err = final.xy_yaw[:, :2] - case.ground_truth.xy_yaw[np.searchsorted(case.ground_truth.t_s, final.t_s), :2]
    d2 = np.einsum("ni,nij,nj->n", err, np.linalg.inv(final.cov_xy_yaw[:, :2, :2]), err)
    assert 0.5 < np.mean(d2) / 2.0 < 2.0  # normalised estimation error squared near 1 per dimension


def test_robust_kernel_rejects_gross_outliers():
    clean, dirty = sim_case(), sim_case(outlier_fraction=0.2)
    graph = graph_config_for(clean.noise)
    robust = replace(graph, measurement=replace(graph.measurement, robust="cauchy", robust_k=2.0))
    graph = replace(graph, measurement=replace(graph.measurement, robust="none"))
    cfg = BatchConfig(covariance=False)
    ape_clean = evaluate_trajectory(run_batch(clean, BatchEstimatorConfig(robust, cfg))[1], clean.ground_truth)
    ape_robust = evaluate_trajectory(run_batch(dirty, BatchEstimatorConfig(robust, cfg))[1], dirty.ground_truth)
    ape_plain = evaluate_trajectory(run_batch(dirty, BatchEstimatorConfig(graph, cfg))[1], dirty.ground_truth)
    assert ape_robust.ape_mean_m < 1.5 * ape_clean.ape_mean_m
    assert ape_plain.ape_mean_m > 3.0 * ape_robust.ape_mean_m


def test_second_pass_uses_the_new_measurements():
    case = sim_case()
    est, first = run_batch(case, BatchEstimatorConfig(graph_config_for(case.noise), BatchConfig(covariance=False)))
    seen = {}

    def remeasure(traj):
        seen["n"] = len(traj)
        # shift every measurement 3 m east: the second solution must follow
        return [PoseMeasurement(m.t_s, m.xy_m + [3.0, 0.0], m.yaw_rad, m.cov) for m in case.measurements]

    second = est.second_pass(remeasure)
    assert seen["n"] == len(first)
    shift = second.trajectory.xy_yaw[:, 0] - first.xy_yaw[:, 0]
    assert np.median(shift[50:]) == pytest.approx(3.0, abs=0.1)
    with pytest.raises(ValueError, match="not at an epoch"):
        est.second_pass(lambda traj: [replace(case.measurements[0], t_s=case.measurements[0].t_s + 0.05)])


@pytest.mark.parametrize("form, passes", [("chord", 0), ("velocity", 2)])
def test_nonholonomic_constraint_reduces_the_lateral_error(form, passes):
    case = sim_case()
    graph = graph_config_for(
        case.noise, nonholonomic=True, nonholonomic_form=form, lateral_sigma_mps=0.05, vertical_sigma_mps=0.05
    )
    plain = graph_config_for(case.noise, nonholonomic=False)
    cfg = BatchEstimatorConfig(graph, BatchConfig(covariance=False, relinearize_passes=passes))
    _, with_nhc = run_batch(case, cfg)
    _, without = run_batch(case, BatchEstimatorConfig(plain, BatchConfig(covariance=False)))
    lat_nhc = evaluate_trajectory(with_nhc, case.ground_truth).lateral_rmse_m
    assert lat_nhc < evaluate_trajectory(without, case.ground_truth).lateral_rmse_m


def test_the_levelled_start_keeps_the_measurements_unmeasured_height_from_leaking():
    """The measurement factors take z, roll and pitch from the initial guess. An IMU-chained guess drifted by
    metres in height over minutes, and through a pitched pose that leaked into x and y (seed 11, 300 s, the
    shipped graph: 0.160 m mean APE without a relinearize pass, 0.059 m with one). The start is levelled at the
    height prior's reference now, so the pass rebuilt around the solution changes nothing."""
    case = sim_case(duration_s=300.0, seed=11)
    ape = {}
    for passes in (0, 1):
        cfg = BatchEstimatorConfig(batch=BatchConfig(covariance=False, relinearize_passes=passes))
        ape[passes] = evaluate_trajectory(run_batch(case, cfg)[1], case.ground_truth).ape_mean_m
    assert ape[0] < 0.1 and abs(ape[0] - ape[1]) < 0.005, ape
