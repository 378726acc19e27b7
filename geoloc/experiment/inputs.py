"""A drive's inputs, prepared once for every estimator of a run: validated IMU and measurements, the start, the
evaluation epochs.

Epochs and evaluation: every estimator is stepped at every measurement time and at every ground-truth time
inside the IMU's span after the start, so the metrics are taken at ground-truth epochs. Where measurements do not
cover every ground-truth epoch (e.g. the KITTI GPS logs with every 10th GPS epoch as a measurement) the metrics
are also reported on the held-out epochs (ground-truth epochs without a measurement).

Initial state: the ground truth's pose at the start (its first epoch inside the IMU's span), with the sigmas of
:class:`~geoloc.experiment.configs.StartConfig`; the initial velocity is the ground truth's finite difference or
unknown (by config). Or, with ``start.source=measurements``, only what the estimators are given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from geoloc.estimation.interface import InitialState
from geoloc.estimation.validate import ValidationConfig, validate_inputs
from geoloc.experiment.configs import MeasurementConfig, StartConfig
from geoloc.geometry import T_from_xy_yaw
from geoloc.types import Drive, ImuSamples, PoseMeasurement, PoseSeries, RelativeMotion

__all__ = ["RunInputs", "prepare_inputs"]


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
