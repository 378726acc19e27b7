"""Input checks before estimation, with one documented policy.

=============================================  ==========================================================
problem                                        behaviour
=============================================  ==========================================================
IMU or measurement timestamps out of order     ``InputError`` naming the source, the index and both times
duplicate timestamps (IMU or measurements)     ``InputError`` (same); merge simultaneous measurements first
NaN / inf in an IMU row                        ``InputError`` naming the source, the row(s) and the column
fewer than 2 IMU samples                       ``InputError``
IMU gaps longer than ``max_imu_gap_s``         ``imu_gap_policy="bridge"`` (default): a warning listing them,
                                               and the estimators bridge them (the EKF holds speed and
                                               heading with inflated noise, docs/ekf.md "Gaps"; GTSAM
                                               preintegrates across them). ``"error"``: ``InputError``.
measurements outside the IMU's time span       dropped, with a warning saying how many (before / after)
=============================================  ==========================================================

Warnings go to the ``geoloc.estimation.validate`` logger and into :attr:`ValidatedInputs.warnings`.
:class:`~geoloc.types.PoseMeasurement` already refuses non-finite values and non-positive-definite covariances
on construction; :func:`imu_from_arrays` gives raw IMU arrays (as a reader has them) the same checks as
:func:`validate_inputs`, with messages naming the file.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from geoloc.types import ImuSamples, PoseMeasurement

__all__ = ["ValidationConfig", "ValidatedInputs", "InputError", "validate_inputs", "imu_from_arrays", "find_gaps"]

log = logging.getLogger(__name__)


class InputError(ValueError):
    """Estimation inputs that cannot be used as they are."""


@dataclass(frozen=True)
class ValidationConfig:
    """Validation policy.

    Attributes:
        max_imu_gap_s: IMU sample intervals longer than this are gaps (the EKF's ``max_gap_s`` should match).
        imu_gap_policy: ``bridge`` (warn, the estimator bridges) or ``error``.
    """

    max_imu_gap_s: float = 0.5
    imu_gap_policy: str = "bridge"


@dataclass(frozen=True, eq=False)
class ValidatedInputs:
    """Inputs ready for an estimator.

    Attributes:
        imu: the IMU samples (unchanged).
        measurements: time-ordered, inside the IMU's span.
        imu_gaps_s: (start_s, end_s) of every IMU gap longer than the limit.
        dropped_before: measurements dropped for lying before the first IMU sample.
        dropped_after: measurements dropped for lying after the last IMU sample.
        warnings: the warnings issued.
    """

    imu: ImuSamples
    measurements: tuple[PoseMeasurement, ...]
    imu_gaps_s: tuple[tuple[float, float], ...]
    dropped_before: int
    dropped_after: int
    warnings: tuple[str, ...]


def _check_times(t: np.ndarray, what: str, source: str) -> None:
    if len(t) and not np.all(np.isfinite(t)):
        i = int(np.argmax(~np.isfinite(t)))
        raise InputError(f"{source}: {what} {i} has a non-finite timestamp ({t[i]})")
    d = np.diff(t)
    if np.any(d < 0):
        i = int(np.argmax(d < 0)) + 1
        raise InputError(
            f"{source}: {what} timestamps not sorted: {what} {i} at {t[i]:.6f} s comes after {what} {i - 1} at "
            f"{t[i - 1]:.6f} s"
        )
    if np.any(d == 0):
        i = int(np.argmax(d == 0)) + 1
        raise InputError(f"{source}: {what} {i} repeats the timestamp {t[i]:.6f} s of {what} {i - 1}")


def imu_from_arrays(t_s: np.ndarray, accel_mps2: np.ndarray, gyro_radps: np.ndarray, source: str = "imu") -> ImuSamples:
    """Checked construction of :class:`ImuSamples` from raw arrays (shapes (N,), (N, 3), (N, 3)).

    Raises:
        InputError: naming ``source`` (e.g. the file), the row and the problem.
    """
    t = np.asarray(t_s, np.float64).reshape(-1)
    acc = np.asarray(accel_mps2, np.float64)
    gyr = np.asarray(gyro_radps, np.float64)
    for name, a in (("accel", acc), ("gyro", gyr)):
        if a.ndim != 2 or a.shape != (len(t), 3):
            raise InputError(f"{source}: {name} has shape {a.shape}, expected ({len(t)}, 3)")
    bad = ~(np.isfinite(acc).all(axis=1) & np.isfinite(gyr).all(axis=1) & np.isfinite(t))
    if np.any(bad):
        rows = np.flatnonzero(bad)
        r = rows[0]
        cols = "t" if not np.isfinite(t[r]) else "accel" if not np.isfinite(acc[r]).all() else "gyro"
        raise InputError(
            f"{source}: {len(rows)} IMU row(s) with NaN/inf, first at row {r} (t={t[r]}, {cols}); "
            f"rows {rows[:5].tolist()}{'...' if len(rows) > 5 else ''}"
        )
    _check_times(t, "IMU sample", source)
    return ImuSamples(t, acc, gyr)


def find_gaps(t_s: np.ndarray, max_gap_s: float) -> tuple[tuple[float, float], ...]:
    """(start_s, end_s) of the intervals between consecutive times longer than ``max_gap_s``."""
    t = np.asarray(t_s, np.float64)
    i = np.flatnonzero(np.diff(t) > max_gap_s)
    return tuple((float(t[k]), float(t[k + 1])) for k in i)


def validate_inputs(
    imu: ImuSamples,
    measurements: Sequence[PoseMeasurement],
    cfg: ValidationConfig | None = None,
    source: str = "inputs",
) -> ValidatedInputs:
    """Checks IMU and measurements against the policy of the module docstring.

    Args:
        imu: IMU samples.
        measurements: pose measurements (any source).
        cfg: policy; defaults when None.
        source: named in messages (e.g. the drive's folder).

    Returns:
        The validated inputs.

    Raises:
        InputError: for a problem the policy does not repair.
    """
    cfg = cfg or ValidationConfig()
    if cfg.imu_gap_policy not in ("bridge", "error"):
        raise InputError(f"ValidationConfig.imu_gap_policy: {cfg.imu_gap_policy!r} is not 'bridge' or 'error'")
    if len(imu) < 2:
        raise InputError(f"{source}: {len(imu)} IMU sample(s); at least 2 are needed")
    imu = imu_from_arrays(imu.t_s, imu.accel_mps2, imu.gyro_radps, f"{source} (IMU)")
    t_m = np.array([m.t_s for m in measurements], np.float64)
    _check_times(t_m, "measurement", f"{source} (measurements)")
    warnings: list[str] = []
    gaps = find_gaps(imu.t_s, cfg.max_imu_gap_s)
    if gaps:
        longest = max(gaps, key=lambda g: g[1] - g[0])
        msg = (
            f"{source} (IMU): {len(gaps)} IMU gap(s) over {cfg.max_imu_gap_s} s, the longest "
            f"{longest[1] - longest[0]:.3f} s from {longest[0]:.3f} s"
        )
        if cfg.imu_gap_policy == "error":
            raise InputError(msg)
        warnings.append(msg + "; the estimator bridges them")
    before = int(np.count_nonzero(t_m < imu.t_s[0]))
    after = int(np.count_nonzero(t_m > imu.t_s[-1]))
    kept = tuple(m for m in measurements if imu.t_s[0] <= m.t_s <= imu.t_s[-1])
    if before or after:
        warnings.append(
            f"{source} (measurements): dropped {before + after} of {len(t_m)} measurement(s) outside the IMU's time "
            f"span [{imu.t_s[0]:.3f}, {imu.t_s[-1]:.3f}] s ({before} before, {after} after)"
        )
    for w in warnings:
        log.warning(w)
    return ValidatedInputs(imu, kept, gaps, before, after, tuple(warnings))
