"""Library code of ``geoloc track|smooth|compare`` and the estimator benchmarks: build any estimator by name from
its config, load the profiles and run configs, prepare a drive's inputs, run, evaluate, tabulate, write outputs.
It lives in ``factors`` (not ``geoloc``) because building an estimator by name imports the GTSAM estimators; the
runners (runners/track.py, smooth.py, compare.py, with the argument glue in runners/_estimators.py) parse the
command line and call :func:`run_drive` and :func:`write_outputs`.

Estimators: ``imu_only`` and ``ekf`` (geoloc.estimation.ekf, configs/estimators/ekf.yaml), ``isam2``
(factors.isam2, configs/estimators/isam2.yaml; it yields two rows, ``isam2_online`` (causal) and
``isam2_smoothed`` (final)), ``batch`` (factors.batch, configs/estimators/batch.yaml).

Epochs and evaluation: every estimator is stepped at every measurement time and at every ground-truth time
inside the IMU's span after the start, so the metrics are taken at ground-truth epochs. Where measurements do not
cover every ground-truth epoch (e.g. the KITTI GPS logs with every 10th GPS epoch as a measurement) the metrics
are also reported on the held-out epochs (ground-truth epochs without a measurement).

Initial state: the ground truth's pose at the start (its first epoch inside the IMU's span), with the sigmas of
:class:`StartConfig`; the initial velocity is the ground truth's finite difference or unknown (by config).

Profiles: one YAML file per kind of drive (``configs/profiles/<name>.yaml``, or any file) with the sections
``start``, ``metrics``, ``measurements``, ``validation`` and one per estimator (``imu_only``, ``ekf``, ``isam2``,
``batch``); each section is applied on top of the estimator's file in configs/estimators/, the command line's
overrides last (:func:`load_profile`, :func:`load_run_configs`). ``geoloc compare|track|smooth --profile NAME``
and the benchmarks read the same files.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from geoloc.config import load_config
from geoloc.estimation.interface import Estimator, InitialState, Trajectory, run_estimator
from geoloc.estimation.validate import ValidationConfig, validate_inputs
from geoloc.geometry import T_from_xy_yaw
from geoloc.metrics import MetricsConfig, TrajectoryMetrics, evaluate_trajectory
from geoloc.tracking import TrackingConfig, load_tracking_config
from geoloc.types import Drive, ImuSamples, PoseMeasurement, PoseSeries, RelativeMotion

__all__ = [
    "ESTIMATORS",
    "ROWS",
    "CONFIG_FILES",
    "SHARED_SECTIONS",
    "PROFILE_SECTIONS",
    "TABLE_KEYS",
    "StartConfig",
    "MeasurementConfig",
    "Profile",
    "RunConfigs",
    "load_profile",
    "load_run_configs",
    "RunInputs",
    "EstimatorRun",
    "load_estimator_config",
    "route_overrides",
    "write_outputs",
    "run_drive",
    "run_configs",
    "build_estimator",
    "prepare_inputs",
    "run_named",
    "evaluate_rows",
    "format_table",
    "comparison_dict",
]


log = logging.getLogger(__name__)

ESTIMATORS = ("imu_only", "ekf", "isam2", "batch")
#: comparison rows, in table order
ROWS = ("imu_only", "ekf", "isam2_online", "isam2_smoothed", "batch")
CONFIG_FILES = {
    "imu_only": "estimators/ekf.yaml",
    "ekf": "estimators/ekf.yaml",
    "isam2": "estimators/isam2.yaml",
    "batch": "estimators/batch.yaml",
}
#: files shared by several estimators' configs, loaded as a section before the estimator's own file
SHARED_SECTIONS = {
    "isam2": {"graph": "estimators/graph.yaml"},
    "batch": {"graph": "estimators/graph.yaml"},
}
#: the sections of a profile (configs/profiles/*.yaml)
PROFILE_SECTIONS = ("start", "metrics", "measurements", "validation", "tracking", *ESTIMATORS)
TABLE_KEYS = ("ape_mean_m", "ape_rmse_m", "ape_median_m", "ape_max_m", "yaw_mean_deg", "tracked")


@dataclass
class StartConfig:
    """How the estimators start (override as ``start.KEY=VALUE``).

    Attributes:
        source: ``ground_truth`` (the ground truth's pose at its first epoch inside the IMU's span, with the sigmas
            below) or ``measurements`` (only what the estimators are given: the first measurement's position and
            covariance, its yaw or else the direction of the chord to the first later measurement at least
            ``min_chord_m`` away, with ``sigma_yaw_deg``; it is the start, not also an update).
        sigma_xy_m: sigma of the initial position (``ground_truth``).
        sigma_yaw_deg: sigma of the initial yaw (``ground_truth``, and a chord's yaw).
        min_chord_m: the shortest chord a start yaw is taken from (``measurements``).
        velocity: ``truth`` (finite difference of the ground truth, sigma ``velocity_sigma_mps``) or ``unknown``
            (zero with sigma ``unknown_velocity_sigma_mps``).
        velocity_sigma_mps: sigma of a known initial velocity.
        unknown_velocity_sigma_mps: sigma of an unknown initial velocity.
    """

    source: str = "ground_truth"
    sigma_xy_m: float = 0.5
    sigma_yaw_deg: float = 2.0
    min_chord_m: float = 5.0
    velocity: str = "truth"
    velocity_sigma_mps: float = 0.5
    unknown_velocity_sigma_mps: float = 10.0

    RANGES: ClassVar[dict[str, str]] = {
        "sigma_xy_m": ">0",
        "sigma_yaw_deg": ">0",
        "min_chord_m": ">0",
        "velocity_sigma_mps": ">0",
        "unknown_velocity_sigma_mps": ">0",
    }

    def __post_init__(self):
        if self.source not in ("ground_truth", "measurements"):
            raise ValueError(f"source={self.source!r}: expected 'ground_truth' or 'measurements'")
        if self.velocity not in ("truth", "unknown"):
            raise ValueError(f"velocity={self.velocity!r}: expected 'truth' or 'unknown'")
        if self.source == "measurements" and self.velocity == "truth":
            raise ValueError("velocity='truth' needs source='ground_truth' (set start.velocity=unknown)")


@dataclass
class MeasurementConfig:
    """What the runner changes in a drive's measurements (override as ``measurements.KEY=VALUE``).

    Attributes:
        position_sigma_m: when set, every measurement's position covariance becomes ``position_sigma_m**2 * I``
            (x-y and position-yaw correlations dropped, the yaw variance kept): the sensor's figure where the
            drive's files carry another (e.g. the gtsam KITTI logs converted with GTSAM's example's 0.265 m).
    """

    position_sigma_m: float | None = None

    RANGES: ClassVar[dict[str, str]] = {"position_sigma_m": ">0"}


@dataclass(frozen=True)
class Profile:
    """A profile: per section (:data:`PROFILE_SECTIONS`) the ``key=value`` overrides it applies.

    Attributes:
        path: the YAML file.
        overrides: section -> overrides, in file order (sections absent from the file are empty).
    """

    path: str
    overrides: Mapping[str, tuple[str, ...]]

    def section(self, name: str) -> tuple[str, ...]:
        return self.overrides.get(name, ())


def _dotlist(node, prefix: str = "") -> list[str]:
    """Flattens a nested mapping into ``a.b=value`` overrides (YAML scalars: true/false/null, numbers, text)."""
    if isinstance(node, Mapping):
        out = []
        for key, value in node.items():
            out.extend(_dotlist(value, f"{prefix}{key}."))
        return out
    if isinstance(node, bool):
        text = "true" if node else "false"
    elif node is None:
        text = "null"
    elif isinstance(node, (int, float)):
        text = repr(node)
    elif isinstance(node, str):
        text = node
    else:
        raise ValueError(f"{prefix[:-1]}: expected a mapping or a scalar, got {type(node).__name__}")
    return [f"{prefix[:-1]}={text}"]


def load_profile(name_or_path: str) -> Profile:
    """Loads a profile: a name (``gtsam_kitti`` -> ``configs/profiles/gtsam_kitti.yaml``) or a YAML file path.

    Raises:
        FileNotFoundError: no such profile (the message lists the shipped ones).
        ValueError: unparsable YAML, a section that is not one of :data:`PROFILE_SECTIONS`, or a non-mapping section.
    """
    from pathlib import Path

    from omegaconf import OmegaConf

    from geoloc.config import config_dir

    shipped = config_dir() / "profiles"
    path = Path(name_or_path)
    if not path.is_file() and path.suffix == "" and len(path.parts) == 1:
        path = shipped / f"{name_or_path}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in shipped.glob("*.yaml"))
        raise FileNotFoundError(f"profile {name_or_path!r}: no such file or shipped profile (shipped: {names})")
    from geoloc.io.text import read_text

    read_text(path, "profile")  # UTF-8 (with or without BOM) or an error naming the line and the encoding
    try:
        data = OmegaConf.to_container(OmegaConf.load(path)) or {}
    except Exception as e:  # yaml errors come in several types
        raise ValueError(f"{path}: cannot parse YAML: {e}") from e
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: expected a mapping of sections {list(PROFILE_SECTIONS)}")
    overrides: dict[str, tuple[str, ...]] = {}
    for section, body in data.items():
        if section not in PROFILE_SECTIONS:
            raise ValueError(f"{path}: unknown section {section!r}; expected some of {list(PROFILE_SECTIONS)}")
        if body is not None and not isinstance(body, Mapping):
            raise ValueError(f"{path}: section {section!r} must be a mapping of keys")
        try:
            overrides[section] = tuple(_dotlist(body or {}))
        except ValueError as e:
            raise ValueError(f"{path}: section {section!r}: {e}") from e
    try:  # a shipped profile is named relative to the repository (the JSON outputs record it)
        shown = str(path.resolve().relative_to(config_dir().resolve().parent))
    except ValueError:
        shown = str(path)
    return Profile(shown, overrides)


@dataclass(frozen=True)
class RunConfigs:
    """Every config of a run.

    Attributes:
        estimators: estimator name -> its config object.
        start: the initial state's settings.
        metrics: the evaluation's settings.
        measurements: what is changed in the drive's measurements.
        validation: the input checks' policy (geoloc.estimation.validate).
        profile: the profile's file, or None.
        tracking: the closed loop's config (geoloc.tracking), for drives registered in the loop.
    """

    estimators: Mapping[str, object]
    start: StartConfig
    metrics: MetricsConfig
    measurements: MeasurementConfig
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    profile: str | None = None
    tracking: TrackingConfig = field(default_factory=load_tracking_config)


def load_run_configs(
    names: Sequence[str],
    overrides: Sequence[str] = (),
    profile: str | Profile | None = None,
    files: Mapping[str, str] | None = None,
    default: str | None = None,
) -> RunConfigs:
    """The configs of a run: per estimator its file (``files``, default configs/estimators/), then the profile's
    section, then the command line's overrides (routed by :func:`route_overrides`; ``default`` as there)."""
    if isinstance(profile, str):
        profile = load_profile(profile)
    ov = route_overrides(overrides, names if default is not None else ESTIMATORS, default)
    pre = (lambda section: list(profile.section(section))) if profile is not None else (lambda section: [])
    files = files or {}
    return RunConfigs(
        estimators={n: load_estimator_config(n, files.get(n), [*pre(n), *ov[n]]) for n in names},
        start=load_config(StartConfig, None, [*pre("start"), *ov["start"]], name="start"),
        metrics=load_config(MetricsConfig, None, [*pre("metrics"), *ov["metrics"]], name="metrics"),
        measurements=load_config(
            MeasurementConfig, None, [*pre("measurements"), *ov["measurements"]], name="measurements"
        ),
        validation=load_config(ValidationConfig, None, [*pre("validation"), *ov["validation"]], name="validation"),
        profile=None if profile is None else profile.path,
        tracking=load_tracking_config("tracking.yaml", [*pre("tracking"), *ov["tracking"]]),
    )


def _schema(name: str):
    if name in ("imu_only", "ekf"):
        from geoloc.estimation.ekf import EkfConfig

        return EkfConfig
    if name == "isam2":
        from factors.config import Isam2EstimatorConfig

        return Isam2EstimatorConfig
    if name == "batch":
        from factors.config import BatchEstimatorConfig

        return BatchEstimatorConfig
    raise ValueError(f"unknown estimator {name!r}; expected one of {ESTIMATORS}")


def load_estimator_config(name: str, path: str | None = None, overrides: Sequence[str] = ()):
    """The config of estimator ``name``: its schema, the shared files (:data:`SHARED_SECTIONS`: the graph of iSAM2
    and batch), ``path`` (default: its file in configs/), overrides."""
    return load_config(_schema(name), path or CONFIG_FILES[name], overrides, SHARED_SECTIONS.get(name))


def build_estimator(name: str, cfg=None, T_body_imu: np.ndarray | None = None) -> Estimator:
    """An estimator by name (``imu_only``, ``ekf``, ``isam2``, ``batch``) from its config (default: its file)."""
    cfg = cfg if cfg is not None else load_estimator_config(name)
    if name == "imu_only":
        from geoloc.estimation.ekf import ImuOnlyEkf

        return ImuOnlyEkf(cfg, T_body_imu)
    if name == "ekf":
        from geoloc.estimation.ekf import EkfEstimator

        return EkfEstimator(cfg, T_body_imu)
    if name == "isam2":
        from factors.isam2 import Isam2Estimator

        return Isam2Estimator(cfg, T_body_imu)
    if name == "batch":
        from factors.batch import BatchSmoother

        # the gated EKF that initialises LM runs with the EKF's shipped config
        return BatchSmoother(cfg, T_body_imu, load_estimator_config("ekf"))
    raise ValueError(f"unknown estimator {name!r}; expected one of {ESTIMATORS}")


@dataclass(frozen=True, eq=False)
class RunInputs:
    """The same inputs for every estimator.

    Attributes:
        imu: validated IMU samples.
        measurements: validated measurements after ``t0_s``.
        initial: the initial state at ``t0_s``.
        t0_s: start time.
        epochs_t_s: extra epochs (ground-truth times after ``t0_s`` inside the IMU's span), shape (M,).
        ground_truth: for evaluation, or None.
        held_out_t_s: ground-truth epochs without a measurement, shape (K,); empty when measurements cover all.
        T_body_imu: IMU mounting, shape (4, 4), or None.
        warnings: what input validation reported.
        motions: relative motions (lidar odometry of a closed loop) for the estimators that take them.
    """

    imu: ImuSamples
    measurements: tuple[PoseMeasurement, ...]
    initial: InitialState
    t0_s: float
    epochs_t_s: np.ndarray
    ground_truth: PoseSeries | None
    held_out_t_s: np.ndarray
    T_body_imu: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    motions: tuple[RelativeMotion, ...] = ()


def prepare_inputs(
    drive: Drive,
    start: StartConfig | None = None,
    measurements_cfg: MeasurementConfig | None = None,
    validation: ValidationConfig | None = None,
) -> RunInputs:
    """Validates a drive's IMU and measurements (policy ``validation``), applies ``measurements_cfg`` and sets the
    start (see the module docstring).

    Raises:
        ValueError: no IMU, no ground truth (to start from, or to evaluate against), nothing to start from,
            invalid inputs (geoloc.estimation.validate), or a non-positive ``position_sigma_m``.
    """
    start = start or StartConfig()
    where = str(drive.root or drive.name)
    if drive.imu is None:
        raise ValueError(f"{where}: the drive has no IMU samples")
    if drive.ground_truth is None or len(drive.ground_truth) == 0:
        raise ValueError(f"{where}: the drive has no ground truth to take the initial state from")
    v = validate_inputs(drive.imu, drive.measurements, validation, source=where, ground_truth=drive.ground_truth)
    gt = drive.ground_truth
    inside = np.flatnonzero((gt.t_s >= v.imu.t_s[0]) & (gt.t_s <= v.imu.t_s[-1]))
    if len(inside) < 2:
        raise ValueError(f"{where}: fewer than 2 ground-truth epochs inside the IMU's time span")
    i0 = int(inside[0])
    usable = v.measurements
    sigma = None if measurements_cfg is None else measurements_cfg.position_sigma_m
    if sigma is not None:
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"measurements.position_sigma_m={sigma!r}: must be positive and finite")
        usable = tuple(_with_position_sigma(m, sigma) for m in usable)
    if start.source == "measurements":
        t0, T0, cov0 = _start_from_measurements(usable, start, where)
    else:
        t0 = float(gt.t_s[i0])
        T0 = gt.T_world_body[i0]
        cov0 = np.diag([start.sigma_xy_m**2, start.sigma_xy_m**2, np.deg2rad(start.sigma_yaw_deg) ** 2])
    if start.velocity == "truth":
        i1 = int(inside[1])
        vel = (gt.T_world_body[i1, :3, 3] - T0[:3, 3]) / (gt.t_s[i1] - t0)
        vel_sigma = start.velocity_sigma_mps
    else:
        vel, vel_sigma = None, start.unknown_velocity_sigma_mps
    measurements = tuple(m for m in usable if m.t_s > t0)
    epochs = gt.t_s[inside[gt.t_s[inside] > t0]]
    held_out = np.setdiff1d(epochs, [m.t_s for m in measurements])
    if len(held_out) == len(epochs):  # no measurement at a ground-truth epoch: nothing is "held out"
        held_out = np.zeros(0)
    return RunInputs(
        imu=v.imu,
        measurements=measurements,
        initial=InitialState(T0, cov0, vel, vel_sigma),
        t0_s=t0,
        epochs_t_s=epochs,
        ground_truth=gt,
        held_out_t_s=held_out,
        T_body_imu=None if drive.rig is None else drive.rig.T_body_imu,
        warnings=v.warnings,
    )


def _start_from_measurements(
    measurements: Sequence[PoseMeasurement], start: StartConfig, where: str
) -> tuple[float, np.ndarray, np.ndarray]:
    """(t0_s, T_world_body (4, 4), cov_xy_yaw (3, 3)) from the first measurement (see :class:`StartConfig`)."""
    if not measurements:
        raise ValueError(f"{where}: start.source=measurements, but there are no measurements to start from")
    m0 = measurements[0]
    cov = np.zeros((3, 3))
    cov[:2, :2] = m0.cov[:2, :2]
    if m0.has_yaw:
        yaw, cov[2, 2] = float(m0.yaw_rad), float(m0.cov[2, 2])
    else:
        far = [m for m in measurements[1:] if np.linalg.norm(m.xy_m - m0.xy_m) >= start.min_chord_m]
        if not far:
            raise ValueError(
                f"{where}: start.source=measurements: no measurement lies {start.min_chord_m:g} m from the first "
                f"(start.min_chord_m) to take the start yaw from"
            )
        d = far[0].xy_m - m0.xy_m
        yaw, cov[2, 2] = float(np.arctan2(d[1], d[0])), np.deg2rad(start.sigma_yaw_deg) ** 2
    return float(m0.t_s), T_from_xy_yaw(m0.xy_m[0], m0.xy_m[1], yaw, 0.0), cov


def _with_position_sigma(m: PoseMeasurement, sigma_m: float) -> PoseMeasurement:
    cov = np.zeros_like(m.cov)
    cov[0, 0] = cov[1, 1] = sigma_m**2
    if m.has_yaw:
        cov[2, 2] = m.cov[2, 2]
    return PoseMeasurement(m.t_s, m.xy_m, m.yaw_rad, cov, m.source)


@dataclass(frozen=True, eq=False)
class EstimatorRun:
    """One comparison row.

    Attributes:
        label: the row (see :data:`ROWS`).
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


def run_named(
    name: str,
    inputs: RunInputs,
    cfg=None,
    metrics_cfg: MetricsConfig | None = None,
    progress: bool = False,
) -> list[EstimatorRun]:
    """Runs one estimator on ``inputs`` and evaluates it: one row, two for ``isam2`` (online and smoothed)."""
    est = build_estimator(name, cfg, inputs.T_body_imu)
    t = time.perf_counter()
    causal, final = run_estimator(
        est, inputs.imu, inputs.measurements, inputs.initial, inputs.t0_s, inputs.epochs_t_s, progress, inputs.motions
    )
    runtime = time.perf_counter() - t
    extra = _statistics(name, est)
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
    """The comparison rows of one estimator's run (``isam2``: online and smoothed; ``batch``: the final
    trajectory; others: the causal one), evaluated against the ground truth at the inputs' epochs."""
    if name == "isam2":
        rows = [("isam2_online", causal), ("isam2_smoothed", final)]
    elif name == "batch":
        rows = [("batch", final)]
    else:
        rows = [(name, causal)]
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


def _statistics(name: str, est: Estimator) -> dict:
    if name == "isam2":
        ut = np.asarray(est.update_times_s[1:])  # type: ignore[attr-defined]
        return {
            "update_ms_median": float(np.median(ut) * 1e3) if len(ut) else None,
            "update_ms_p95": float(np.percentile(ut, 95) * 1e3) if len(ut) else None,
            "fallbacks": [{"t_s": t, "reason": r} for t, r in est.fallbacks],  # type: ignore[attr-defined]
            "rejected": len(est.rejected_t_s),  # type: ignore[attr-defined]
            "resets": len(est.resets_t_s),  # type: ignore[attr-defined]
            "rejected_t_s": list(est.rejected_t_s),  # type: ignore[attr-defined]
            "resets_t_s": list(est.resets_t_s),  # type: ignore[attr-defined]
        }
    if name == "batch":
        r = est.result  # type: ignore[attr-defined]
        return {
            "lm_iterations": r.iterations,
            "lm_iterations_per_pass": list(r.iterations_per_pass),
            "build_s": r.build_s,
            "optimize_s": r.optimize_s,
            "covariance_s": r.covariance_s,
            "downweighted": len(est.downweighted_t_s),  # type: ignore[attr-defined]
            "downweighted_t_s": list(est.downweighted_t_s),  # type: ignore[attr-defined]
        }
    stats = getattr(est, "stats", None)
    if not stats:
        return {}
    return {
        "stats": dict(stats),
        "rejected": stats["rejected"],  # the same keys as iSAM2's
        "resets": stats["resets"],
        "rejected_t_s": list(getattr(est, "rejected_t_s", [])),
    }


def format_table(runs: Sequence[EstimatorRun], held_out: bool = False) -> str:
    """A fixed-width table of the runs' metrics (all epochs, or the held-out ones)."""
    head = f"{'estimator':<16}" + "".join(f"{k:>14}" for k in (*TABLE_KEYS, "runtime_s"))
    lines = [head, "-" * len(head)]
    for r in runs:
        m = r.metrics_held_out if held_out else r.metrics
        if m is None:
            continue
        cells = []
        for k in TABLE_KEYS:
            val = getattr(m, k)
            cells.append(f"{str(bool(val)):>14}" if k == "tracked" else f"{val:>14.3f}")
        lines.append(f"{r.label:<16}" + "".join(cells) + f"{r.runtime_s:>14.2f}")
    return "\n".join(lines)


def comparison_dict(runs: Sequence[EstimatorRun], context: Mapping | None = None) -> dict:
    """JSON-ready comparison: per row the required keys, runtime, held-out metrics and statistics."""
    out: dict = {"estimators": {}}
    if context:
        out.update(context)
    for r in runs:
        row: dict = {"runtime_s": r.runtime_s, "n_states": len(r.trajectory)}
        if r.metrics is not None:
            row.update(r.metrics.to_dict())
        if r.metrics_held_out is not None:
            row["held_out"] = r.metrics_held_out.to_dict()
        row.update(r.extra)
        out["estimators"][r.label] = row
    return out


def route_overrides(overrides: Sequence[str], names: Sequence[str], default: str | None = None) -> dict[str, list[str]]:
    """Routes ``key=value`` overrides by their first key: ``start.``, ``metrics.``, ``measurements.``,
    ``validation.``, ``tracking.`` and, with several estimators
    (``default`` None, as in ``compare``), the estimator names (``isam2.isam2.lag_s=10``). With one estimator
    (``default``, as in ``track``/``smooth``) every other override is that estimator's (``isam2.lag_s=10``).

    Returns:
        prefix -> overrides without the prefix (keys ``start``, ``metrics``, ``measurements``, ``validation``,
        ``tracking`` and ``names``).

    Raises:
        ValueError: an override that fits no prefix (``compare``).
    """
    common = ("start", "metrics", "measurements", "validation", "tracking")
    prefixes = common if default is not None else (*common, *names)
    out: dict[str, list[str]] = {p: [] for p in (*common, *names)}
    for item in overrides:
        head, _, rest = item.partition(".")
        if head in prefixes and rest:
            out[head].append(rest)
        elif default is not None:
            out[default].append(item)
        else:
            raise ValueError(f"override {item!r}: expected PREFIX.key=value with PREFIX one of {list(prefixes)}")
    return out


def write_outputs(
    out_dir, runs: Sequence[EstimatorRun], inputs: RunInputs, json_name: str, context: Mapping, anchor=None
) -> dict:
    """Writes OUT/<row>.tum and OUT/<row>.cov.csv for every run; with the drive's geo ``anchor`` also
    OUT/<row>.geo.csv and OUT/trajectories.geojson (geoloc.io.geo_outputs); OUT/<json_name>
    (:func:`comparison_dict`) and the pictures (trajectories.png, errors.png, and comparison.png when there are
    several rows). Returns the JSON dict."""
    from pathlib import Path

    from geoloc.io.atomic import write_json_atomic
    from geoloc.io.geo_outputs import write_cov_csv, write_geo_csv, write_geojson
    from geoloc.io.tum import write_tum
    from geoloc.plots import plot_comparison, plot_errors, plot_trajectories

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for r in runs:
        tr = r.trajectory
        write_tum(out / f"{r.label}.tum", tr.t_s, tr.T_world_body, comment=f"geoloc {r.label}")
        write_cov_csv(out / f"{r.label}.cov.csv", tr.t_s, tr.cov_xy_yaw)
        if anchor is not None:
            write_geo_csv(out / f"{r.label}.geo.csv", anchor, tr.t_s, tr.T_world_body, tr.cov_xy_yaw)
    if anchor is not None:
        lines = [(r.label, "estimate", r.trajectory.t_s, r.trajectory.T_world_body) for r in runs]
        if inputs.ground_truth is not None:
            lines.append(("ground_truth", "ground_truth", inputs.ground_truth.t_s, inputs.ground_truth.T_world_body))
        write_geojson(out / "trajectories.geojson", anchor, lines)
    else:
        log.warning("%s: the drive has no geo anchor: no <row>.geo.csv or trajectories.geojson (local frame only)",
                    context.get("drive", out))  # fmt: skip
    context = {**context, "geo_outputs": anchor is not None}
    result = comparison_dict(runs, context)
    write_json_atomic(out / json_name, result)
    title = str(context.get("drive", ""))
    plot_trajectories(inputs.ground_truth, [r.trajectory for r in runs], out / "trajectories.png", title)
    metrics = [r.metrics for r in runs if r.metrics is not None]
    if metrics:
        plot_errors(metrics, out / "errors.png", title)
        if len(runs) > 1:
            plot_comparison(inputs.ground_truth, [r.trajectory for r in runs], metrics, out / "comparison.png", title)
    return result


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
        runs.extend(run_named(name, inputs, est_cfg, cfg.metrics, progress))
    return inputs, runs
