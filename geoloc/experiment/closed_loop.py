"""Geo-tracking a drive from its cameras, lidar and IMU: every estimator in the closed loop, side by side.

What each estimator does follows from what its spec (geoloc.estimation.registry) says it can do:

- one that takes no measurements (``imu_only``) runs on the IMU alone;
- a causal one (``ekf``, ``isam2``: its prediction carries a covariance) runs its own closed loop
  (:func:`geoloc.tracking.track`): its prediction centres the search, its accepted registrations update it;
  iSAM2 gives two rows, online (causal) and smoothed;
- a smoother that cannot predict (``batch``) smooths the full drive with the registrations (and lidar odometry)
  of the loop that held best (fewest losses of track, then most registrations accepted;
  ``tracking.source_loop`` on a tie, and the loop run for it when the run has no causal estimator): the
  networks are not run again;
- then ``<row>_2nd_pass`` (``batch_2nd_pass``): every frame re-registered around its trajectory (its marginal
  covariance plus the loop's prior floor, ``TrackingConfig.prior_floor_sigma_m`` and ``_deg``, as the prior),
  then smoothed again.

The registrations of each loop are kept in the result (and written by :func:`write_registrations`) so that
smoothing again reuses them.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from geoloc.aerial import TileSource
from geoloc.estimation.registry import estimator_names, get_spec
from geoloc.experiment.configs import RunConfigs
from geoloc.experiment.inputs import RunInputs, prepare_inputs
from geoloc.experiment.runs import EstimatorRun, build_estimator, estimator_rows, evaluate_rows, run_named
from geoloc.io.atomic import write_text_atomic
from geoloc.io.generic_csv import write_measurements_csv
from geoloc.io.odometry_csv import write_motions_csv
from geoloc.model.registration import RegistrationModel
from geoloc.tracking import (
    FrameRegistrar,
    RegistrationRecord,
    TrackingResult,
    registration_frames,
    track,
)
from geoloc.types import Drive, RelativeMotion

__all__ = [
    "ClosedLoopResult",
    "run_closed_loop",
    "closed_loop_rows",
    "reregister",
    "write_registrations",
    "write_motions",
    "SECOND_PASS_SUFFIX",
]

log = logging.getLogger(__name__)

#: the rows of a smoother's second pass are its rows' labels with this suffix
SECOND_PASS_SUFFIX = "_2nd_pass"


def _smooths_a_loop(name: str) -> bool:
    """A smoother that takes measurements but cannot centre a search: it smooths a loop's registrations."""
    spec = get_spec(name)
    return spec.takes_measurements and not spec.causal


def closed_loop_rows(names: Sequence[str] | None = None, second_pass: bool = True) -> tuple[str, ...]:
    """The rows :func:`run_closed_loop` gives for the estimators ``names`` (default: every registered one), in
    table order (``imu_only, ekf, isam2_online, isam2_smoothed, batch, batch_2nd_pass``)."""
    rows = estimator_rows(names)
    if not second_pass:
        return rows
    smoothers = [n for n in estimator_names() if _smooths_a_loop(n) and (names is None or n in names)]
    return rows + tuple(r + SECOND_PASS_SUFFIX for r in estimator_rows(smoothers))


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """What :func:`run_closed_loop` produced.

    Attributes:
        inputs: the prepared inputs (IMU, start, evaluation epochs) shared by every estimator.
        runs: the comparison rows (:func:`closed_loop_rows`).
        loops: estimator name -> its closed loop (``ekf``, ``isam2``).
        second_pass: second-pass row (``batch_2nd_pass``) -> the re-registrations around its smoother's
            trajectory (empty without a second pass).
    """

    inputs: RunInputs
    runs: tuple[EstimatorRun, ...]
    loops: dict[str, TrackingResult]
    second_pass: dict[str, tuple[RegistrationRecord, ...]] = field(default_factory=dict)


def reregister(frames: Sequence, trajectory, registrar: FrameRegistrar) -> tuple[RegistrationRecord, ...]:
    """Registers every frame again with the search centred on ``trajectory`` (its nearest epoch within
    ``tracking.second_pass.match_s``) and its covariance plus the loop's prior floor (``registrar.cfg``) as the
    prior; where the smoother has no covariance, the floor but at least ``second_pass.min_sigma_m`` and
    ``_deg``."""
    floor = registrar.cfg.prior_floor_cov()
    c = registrar.cfg.second_pass
    unknown = np.maximum(floor, np.diag([c.min_sigma_m**2] * 2 + [math.radians(c.min_sigma_deg) ** 2]))
    xy_yaw = trajectory.xy_yaw
    out = []
    for f in frames:
        k = int(np.argmin(np.abs(trajectory.t_s - f.t_s)))
        if abs(trajectory.t_s[k] - f.t_s) > c.match_s:
            continue
        cov = np.asarray(trajectory.cov_xy_yaw[k], np.float64)
        cov = unknown if not np.isfinite(cov).all() else cov + floor
        out.append(registrar.register(f, xy_yaw[k], cov))
    return tuple(out)


def _steadiest_loop(loops: dict[str, TrackingResult], preferred: str) -> str:
    """The loop whose registrations a smoother smooths: fewest losses, then most accepted; ``preferred`` first on
    a tie."""
    counts = {n: loop.counts() for n, loop in loops.items()}
    return min(counts, key=lambda n: (counts[n]["losses"], -counts[n]["accepted"], n != preferred))


def run_closed_loop(
    drive: Drive,
    model: RegistrationModel | None,
    tiles: TileSource,
    cfg: RunConfigs,
    second_pass: bool = True,
    method: str = "learned",
    progress: bool = False,
) -> ClosedLoopResult:
    """Runs the estimators of ``cfg`` (in table order) on a drive with images, lidar and aerial tiles,
    registering in the loop (see the module docstring).

    Args:
        drive: the drive (frames, IMU, rig, geo anchor; ground truth for the start and the evaluation).
        model: the registration model (None with ``method='ncc'``).
        tiles: the drive's aerial imagery.
        cfg: the estimators' configs, start, metrics, validation, the loop's config
            (:func:`geoloc.experiment.configs.load_run_configs`).
        second_pass: re-register around each smoother's trajectory and smooth again.
        method: ``learned`` or ``ncc``.
        progress: progress bars.
    """
    tracking = cfg.tracking
    validation = replace(cfg.validation, min_measurements=0)  # the drive's own measurements are not used
    inputs = prepare_inputs(drive, cfg.start, cfg.measurements, validation)
    inputs = replace(inputs, measurements=(), held_out_t_s=np.zeros(0))  # the loop makes its own
    model_cfg = model.cfg if model is not None else None
    if model_cfg is None:
        from geoloc.model.config import ModelConfig

        model_cfg = ModelConfig()
    registrar = FrameRegistrar(model, model_cfg, drive, tiles, tracking, method=method)
    frames = registration_frames(drive, inputs.t0_s, tracking.register_every_n)
    log.info("%s: %d frames to register, %d epochs", drive.name, len(frames), len(inputs.epochs_t_s))
    runs: list[EstimatorRun] = []
    loops: dict[str, TrackingResult] = {}
    names = [n for n in estimator_names() if n in cfg.estimators]

    def loop_of(name: str, est_cfg):
        est = build_estimator(name, est_cfg, inputs, cfg)
        return est, track(est, inputs.imu, frames, registrar, inputs.initial, inputs.t0_s, inputs.epochs_t_s,
                          progress)  # fmt: skip

    for name in names:
        spec, est_cfg = get_spec(name), cfg.estimators[name]
        if not spec.takes_measurements:
            runs += run_named(name, inputs, est_cfg, cfg.metrics, progress, cfg)
        elif spec.causal:
            est, res = loop_of(name, est_cfg)
            loops[name] = res
            extra = {**est.statistics(), "registration": res.counts(), "events": [asdict(e) for e in res.events]}
            runs += evaluate_rows(name, est, res.causal, res.final, res.wall_s, inputs, cfg.metrics, extra)
    second: dict[str, tuple[RegistrationRecord, ...]] = {}
    smoothers = [n for n in names if _smooths_a_loop(n)]
    if smoothers and not loops:  # a smoother alone (geoloc smooth): the registrations of a loop that is no row
        source = tracking.source_loop
        if not get_spec(source).causal:
            raise ValueError(f"tracking.source_loop={source!r}: not an estimator that can run a closed loop")
        loops[source] = loop_of(source, cfg.config_of(source))[1]
    for name in smoothers:
        source_name = _steadiest_loop(loops, tracking.source_loop)
        source = loops[source_name]
        inputs = replace(inputs, motions=source.motions)  # the lidar odometry of that loop
        first = run_named(name, replace(inputs, measurements=source.measurements), cfg.estimators[name],
                          cfg.metrics, progress, cfg)  # fmt: skip
        for r in first:
            r.extra["registrations_from"] = source_name
        runs += first
        if second_pass:
            t0 = time.perf_counter()
            records = second[first[0].label + SECOND_PASS_SUFFIX] = reregister(frames, first[0].trajectory, registrar)
            meas = tuple(m for m in (r.measurement for r in records) if m is not None)
            again = run_named(name, replace(inputs, measurements=meas), cfg.estimators[name], cfg.metrics,
                              progress, cfg)  # fmt: skip
            elapsed = time.perf_counter() - t0
            for r in again:
                counts = {"registrations": len(records), "accepted": len(meas)}
                relabel = {"label": r.label + SECOND_PASS_SUFFIX}  # one name per row: in tables, files and legends
                runs.append(replace(r, **relabel, runtime_s=elapsed, trajectory=replace(r.trajectory, **relabel),
                                    metrics=None if r.metrics is None else replace(r.metrics, **relabel),
                                    metrics_held_out=None if r.metrics_held_out is None
                                    else replace(r.metrics_held_out, **relabel),
                                    extra={**r.extra, "registration": counts}))  # fmt: skip
    return ClosedLoopResult(inputs, tuple(runs), loops, second)


RECORD_COLUMNS = (
    "frame", "t_s", "status", "wide", "prior_x_m", "prior_y_m", "prior_yaw_rad", "prior_sigma_x_m", "prior_sigma_y_m",
    "prior_sigma_yaw_rad", "x_m", "y_m", "yaw_rad", "sigma_x_m", "sigma_y_m", "sigma_yaw_rad", "score",
    "translation_sigma_m", "prominence", "unmeasured", "rival_ratio", "mahalanobis_sq", "elapsed_s", "reason",
)  # fmt: skip


def write_registrations(out_dir: str | Path, name: str, records: Sequence[RegistrationRecord]) -> None:
    """Writes ``OUT/registrations_<name>.csv`` (every attempt with a summary of its score volume) and
    ``OUT/measurements_<name>.csv`` (the accepted ones in the generic CSV drive's format), atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [",".join(RECORD_COLUMNS)]
    for r in records:
        c = r.calibrated
        ps = np.sqrt(np.diag(r.prior_cov))
        if c is not None:
            sig = np.sqrt(np.diag(c.cov))
            vals = [*c.xy_yaw, *sig, c.score, c.translation_sigma_m, c.prominence, c.unmeasured, c.rival_ratio,
                    c.mahalanobis_sq]  # fmt: skip
        else:
            vals = [float("nan")] * 12
        row = [str(r.frame), repr(r.t_s), r.status, str(int(r.wide)), *map(repr, map(float, r.prior_xy_yaw)),
               *map(repr, map(float, ps)), *map(repr, map(float, vals)), repr(r.elapsed_s),
               '"' + r.reason.replace('"', "'") + '"']  # fmt: skip
        lines.append(",".join(row))
    write_text_atomic(out / f"registrations_{name}.csv", "\n".join(lines) + "\n")
    meas = [m for m in (r.measurement for r in records) if m is not None]
    write_measurements_csv(out / f"measurements_{name}.csv", meas)


def write_motions(out_dir: str | Path, name: str, motions: Sequence[RelativeMotion]) -> None:
    """Writes ``OUT/odometry_<name>.csv`` (geoloc.io.odometry_csv): every relative motion (lidar odometry) a loop
    gave its estimator, atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_motions_csv(out / f"odometry_{name}.csv", motions)
