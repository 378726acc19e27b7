"""Runs of registered estimators (geoloc.estimation.registry) on a drive's prepared inputs, evaluated against its
ground truth: the library of ``geoloc track|smooth|compare`` and the estimator benchmarks.

    cfg = load_run_configs(["ekf", "isam2"], overrides, profile="gtsam_kitti")
    drive, inputs, runs = run_drive("DRIVE", None, cfg, progress=True)   # one EstimatorRun per comparison row
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from geoloc.estimation.interface import Estimator, Trajectory, run_estimator
from geoloc.estimation.registry import estimator_names, get_spec
from geoloc.experiment.configs import RunConfigs
from geoloc.experiment.inputs import RunInputs, prepare_inputs
from geoloc.metrics import MetricsConfig, TrajectoryMetrics, evaluate_trajectory
from geoloc.types import Drive, RelativeMotion

__all__ = [
    "EstimatorRun",
    "build_estimator",
    "run_named",
    "evaluate_rows",
    "run_drive",
    "run_configs",
    "estimator_rows",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class EstimatorRun:
    """One comparison row.

    Attributes:
        label: the row (an ``EstimatorSpec.rows`` label).
        trajectory: its trajectory.
        runtime_s: wall time of the estimator that made it (both iSAM2 rows share one run).
        metrics: at every ground-truth epoch after the start, or None without ground truth.
        metrics_held_out: at the held-out epochs, or None when there are none.
        estimator: the estimator object (for its statistics).
        extra: JSON-ready statistics (update times, fallbacks, LM iterations).
    """

    label: str
    trajectory: Trajectory
    runtime_s: float
    metrics: TrajectoryMetrics | None
    metrics_held_out: TrajectoryMetrics | None
    estimator: Estimator
    extra: dict = field(default_factory=dict)


def build_estimator(name: str, cfg, inputs: RunInputs, run: RunConfigs | None = None) -> Estimator:
    """Estimator ``name`` built from ``cfg`` for ``inputs`` (its IMU mounting); an estimator built on another
    (batch's initialising EKF) takes that one's config from ``run`` (else its defaults)."""
    configs = run.build_configs() if run is not None else {}
    return get_spec(name).build(cfg, inputs.T_body_imu, configs)


def run_named(
    name: str,
    inputs: RunInputs,
    cfg,
    metrics_cfg: MetricsConfig | None = None,
    progress: bool = False,
    run: RunConfigs | None = None,
) -> list[EstimatorRun]:
    """Runs estimator ``name`` (config ``cfg``; ``run``: the other configs of the run, for builders that build on
    another) on ``inputs`` and evaluates it: one row per row of its spec (``isam2``: online and smoothed)."""
    est = build_estimator(name, cfg, inputs, run)
    t = time.perf_counter()
    causal, final = run_estimator(
        est, inputs.imu, inputs.measurements, inputs.initial, inputs.t0_s, inputs.epochs_t_s, progress, inputs.motions
    )
    runtime = time.perf_counter() - t
    extra = est.statistics()
    n_rejected, n_resets, n_down = (extra.get(k, 0) for k in ("rejected", "resets", "downweighted"))
    if n_rejected or n_resets or n_down:
        log.info(
            "%s: of %d measurements, %d rejected by the gate, %d down-weighted by the kernel, %d resets",
            name,
            len(inputs.measurements),
            n_rejected,
            n_down,
            n_resets,
        )
    return evaluate_rows(name, est, causal, final, runtime, inputs, metrics_cfg, extra)


def evaluate_rows(
    name: str,
    est: Estimator,
    causal: Trajectory,
    final: Trajectory,
    runtime_s: float,
    inputs: RunInputs,
    metrics_cfg: MetricsConfig | None = None,
    extra: dict | None = None,
) -> list[EstimatorRun]:
    """The comparison rows of one estimator's run (its spec's rows: the causal or the final trajectory, e.g.
    ``isam2``: online and smoothed), evaluated against the ground truth at the inputs' epochs."""
    rows = [(label, causal if which == "causal" else final) for label, which in get_spec(name).rows]
    out = []
    for label, traj in rows:
        traj = Trajectory(traj.t_s, traj.T_world_body, traj.cov_xy_yaw, label)
        m_all = m_held = None
        if inputs.ground_truth is not None:
            m_all = evaluate_trajectory(traj, inputs.ground_truth, metrics_cfg, t_eval_s=inputs.epochs_t_s)
            if len(inputs.held_out_t_s):
                m_held = evaluate_trajectory(traj, inputs.ground_truth, metrics_cfg, t_eval_s=inputs.held_out_t_s)
        out.append(EstimatorRun(label, traj, runtime_s, m_all, m_held, est, dict(extra or {})))
    return out


def run_drive(
    drive_path: str, sequence: str | None, cfg: RunConfigs, progress: bool
) -> tuple[Drive, RunInputs, list[EstimatorRun]]:
    """Opens a drive, prepares the inputs once and runs every estimator of ``cfg`` on them (in its order)."""
    from geoloc.io.drive import open_drive

    drive = open_drive(drive_path, sequence)
    inputs, runs = run_configs(drive, cfg, progress)
    return drive, inputs, runs


def run_configs(
    drive: Drive, cfg: RunConfigs, progress: bool, motions: Sequence[RelativeMotion] = ()
) -> tuple[RunInputs, list[EstimatorRun]]:
    """Prepares a drive's inputs once and runs every estimator of ``cfg`` on them (in its order); ``motions``
    (an earlier loop's lidar odometry) go to the estimators that take them."""
    inputs = replace(prepare_inputs(drive, cfg.start, cfg.measurements, cfg.validation), motions=tuple(motions))
    log.info(
        "%s: %d IMU samples, %d measurements, %d epochs from t=%.3f s",
        drive.name,
        len(inputs.imu),
        len(inputs.measurements),
        len(inputs.epochs_t_s),
        inputs.t0_s,
    )
    runs: list[EstimatorRun] = []
    for name, est_cfg in cfg.estimators.items():
        runs.extend(run_named(name, inputs, est_cfg, cfg.metrics, progress, cfg))
    return inputs, runs


def estimator_rows(names: Sequence[str] | None = None) -> tuple[str, ...]:
    """The comparison rows of the estimators ``names`` (default: every registered one), in table order."""
    return tuple(label for n in estimator_names() if names is None or n in names for label, _ in get_spec(n).rows)
