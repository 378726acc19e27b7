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
measurements outside the IMU's time span       dropped, with a warning saying how many (before / after);
                                               ``InputError`` when fewer than ``min_measurement_share`` of
                                               them (or fewer than ``min_measurements``) remain: another
                                               clock, or timestamps in another unit
=============================================  ==========================================================

Plausibility (after parsing, :func:`check_plausibility`; thresholds in :class:`ValidationConfig`):

=============================================  ==========================================================
problem                                        behaviour
=============================================  ==========================================================
IMU sample spacing that looks like ms, us, ns  ``InputError`` with the median spacing and the likely unit
IMU samples beyond a vehicle IMU's range       isolated ones (at most ``max_repaired_share``): replaced by
(``max_accel_mps2``, ``max_gyro_radps``)       their neighbours' median, with a warning naming each;
                                               more: ``InputError`` (raw counts? another unit?)
median specific force far from gravity         ``InputError``: about 1 means g (multiply by 9.80665), about
(``gravity_range_mps2``)                       0 means gravity removed (geoloc needs specific force)
angular rates that look like deg/s             ``InputError`` when the 99th percentile of the rate exceeds
(``max_typical_gyro_radps``)                   what a vehicle turns at
isolated spikes inside the range               a warning naming them (``spike_policy=warn``), or replaced
(``spike_accel_mps2``, ``spike_gyro_radps``)   (``clip``), or ``InputError`` (``error``)
positions that move like degrees, or faster    ``InputError`` (measurements and ground truth): steps of
than ``max_speed_mps``                         micro-units within +-180 look like lat/lon; a median speed
                                               over the limit looks like mm or another unit
measurements far from the ground truth         ``InputError`` when their median distance to it exceeds
(``max_measurement_offset_m``)                 the limit: two frames (UTM and local, or another origin)
coordinates beyond ``max_local_coordinate_m``  a warning: the world frame looks like UTM or another
                                               projected frame, not a local ENU frame around the drive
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
from typing import ClassVar

import numpy as np

from geoloc.types import ImuSamples, PoseMeasurement, PoseSeries

__all__ = [
    "ValidationConfig",
    "ValidatedInputs",
    "InputError",
    "validate_inputs",
    "check_plausibility",
    "imu_from_arrays",
    "find_gaps",
]

log = logging.getLogger(__name__)


class InputError(ValueError):
    """Estimation inputs that cannot be used as they are."""


@dataclass(frozen=True)
class ValidationConfig:
    """Validation policy.

    Attributes:
        max_imu_gap_s: IMU sample intervals longer than this are gaps (the EKF's ``max_gap_s`` should match).
        imu_gap_policy: ``bridge`` (warn, the estimator bridges) or ``error``.
        min_measurements: fewer usable measurements than this is an error (0: IMU-only runs allowed).
        min_measurement_share: fewer than this share of the measurements inside the IMU's span is an error.
        imu_rate_range_hz: (min, max) IMU rate, from the median sample spacing; outside it the timestamps are
            taken to be in another unit.
        max_accel_mps2: largest specific force a vehicle IMU reports (16 g, the widest common MEMS range).
        max_gyro_radps: largest angular rate a vehicle IMU reports (2000 deg/s).
        max_repaired_share: at most this share of the IMU samples may be out of range (each replaced by its
            neighbours' median); more is an error.
        gravity_range_mps2: (min, max) of the median specific-force magnitude over the drive (gravity).
        max_typical_gyro_radps: the 99th percentile of the angular rate's magnitude above this looks like deg/s.
        spike_accel_mps2: a sample further than this from its neighbours' median (any axis) is a spike.
        spike_gyro_radps: the same for the angular rate.
        spike_policy: ``warn`` (flag spikes), ``clip`` (replace them by their neighbours' median) or ``error``.
        max_speed_mps: median speed between consecutive positions (measurements, ground truth) above this is an
            error (positions in another unit).
        max_measurement_offset_m: median distance of the measurements from the ground truth above this is an
            error (two frames).
        max_local_coordinate_m: coordinates beyond this give a warning (not a local frame around the drive).
    """

    max_imu_gap_s: float = 0.5
    imu_gap_policy: str = "bridge"
    min_measurements: int = 1
    min_measurement_share: float = 0.5
    imu_rate_range_hz: tuple[float, float] = (5.0, 5000.0)
    max_accel_mps2: float = 160.0
    max_gyro_radps: float = 35.0
    max_repaired_share: float = 1e-3
    gravity_range_mps2: tuple[float, float] = (8.0, 11.8)
    max_typical_gyro_radps: float = 3.0
    spike_accel_mps2: float = 50.0
    spike_gyro_radps: float = 5.0
    spike_policy: str = "warn"
    max_speed_mps: float = 90.0
    max_measurement_offset_m: float = 1000.0
    max_local_coordinate_m: float = 1.0e5

    RANGES: ClassVar[dict[str, str]] = {
        "max_imu_gap_s": ">0",
        "min_measurements": ">=0",
        "min_measurement_share": "[0,1]",
        "imu_rate_range_hz": ">0",
        "max_accel_mps2": ">0",
        "max_gyro_radps": ">0",
        "max_repaired_share": "[0,1]",
        "gravity_range_mps2": ">=0",
        "max_typical_gyro_radps": ">0",
        "spike_accel_mps2": ">0",
        "spike_gyro_radps": ">0",
        "max_speed_mps": ">0",
        "max_measurement_offset_m": ">0",
        "max_local_coordinate_m": ">0",
    }

    def __post_init__(self):
        for name, allowed in (("imu_gap_policy", ("bridge", "error")), ("spike_policy", ("warn", "clip", "error"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}: expected one of {list(allowed)}")
        for name in ("imu_rate_range_hz", "gravity_range_mps2"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}={[lo, hi]}: expected [min, max] with min < max")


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
        repaired_imu_t_s: times of the IMU samples replaced by their neighbours' median.
    """

    imu: ImuSamples
    measurements: tuple[PoseMeasurement, ...]
    imu_gaps_s: tuple[tuple[float, float], ...]
    dropped_before: int
    dropped_after: int
    warnings: tuple[str, ...]
    repaired_imu_t_s: tuple[float, ...] = ()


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
    ground_truth: PoseSeries | None = None,
) -> ValidatedInputs:
    """Checks IMU and measurements against the policy of the module docstring (:func:`check_plausibility` too).

    Args:
        imu: IMU samples.
        measurements: pose measurements (any source).
        cfg: policy; defaults when None.
        source: named in messages (e.g. the drive's folder).
        ground_truth: the drive's ground truth, when it has one (its positions are checked too, and the
            measurements against it).

    Returns:
        The validated inputs (IMU samples out of range, and spikes with ``spike_policy=clip``, replaced).

    Raises:
        InputError: for a problem the policy does not repair.
    """
    cfg = cfg or ValidationConfig()
    if len(imu) < 2:
        raise InputError(f"{source}: {len(imu)} IMU sample(s); at least 2 are needed")
    imu = imu_from_arrays(imu.t_s, imu.accel_mps2, imu.gyro_radps, f"{source} (IMU)")
    t_m = np.array([m.t_s for m in measurements], np.float64)
    _check_times(t_m, "measurement", f"{source} (measurements)")
    warnings: list[str] = []
    imu, repaired_t_s, imu_warnings = _check_imu(imu, cfg, f"{source} (IMU)")
    warnings += imu_warnings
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
    span = f"[{imu.t_s[0]:.3f}, {imu.t_s[-1]:.3f}] s"
    if before or after:
        warnings.append(
            f"{source} (measurements): dropped {before + after} of {len(t_m)} measurement(s) outside the IMU's time "
            f"span {span} ({before} before, {after} after)"
        )
    _check_measurement_overlap(t_m, len(kept), imu.t_s, cfg, f"{source} (measurements)")
    kept_xy_m = np.array([m.xy_m for m in kept]).reshape(-1, 2)
    warnings += _check_positions(np.array([m.t_s for m in kept]), kept_xy_m, cfg, f"{source} (measurements)")
    if ground_truth is not None and len(ground_truth):
        gt_xy = ground_truth.T_world_body[:, :2, 3]
        warnings += _check_positions(ground_truth.t_s, gt_xy, cfg, f"{source} (ground truth)")
        _check_against_ground_truth(kept, ground_truth, cfg, source)
    for w in warnings:
        log.warning(w)
    return ValidatedInputs(imu, kept, gaps, before, after, tuple(warnings), repaired_t_s)


def check_plausibility(imu: ImuSamples, cfg: ValidationConfig | None = None, source: str = "imu") -> ImuSamples:
    """The IMU checks of :func:`validate_inputs` alone (units, range, gravity, spikes); warnings are logged.

    Returns:
        The samples, repaired where the policy repairs.

    Raises:
        InputError: naming ``source``, the sample, the value and the likely cause.
    """
    out, _, warnings = _check_imu(imu, cfg or ValidationConfig(), source)
    for w in warnings:
        log.warning(w)
    return out


def _rolling_median(x: np.ndarray, half: int = 3) -> np.ndarray:
    """Median of each sample's neighbours (``half`` on each side, itself excluded), shape like ``x`` (N, 3)."""
    pad = np.pad(x, ((half, half), (0, 0)), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1, axis=0)  # (N, 3, 2 half + 1)
    return np.median(np.delete(win, half, axis=-1), axis=-1)


def _describe(imu: ImuSamples, rows: np.ndarray, what: str, limit: int = 3) -> str:
    arr = imu.accel_mps2 if what == "accel" else imu.gyro_radps
    unit = "m/s^2" if what == "accel" else "rad/s"
    parts = [
        f"sample {int(i)} at t={imu.t_s[i]:.3f} s {what}={np.round(arr[i], 3).tolist()} {unit}" for i in rows[:limit]
    ]
    return "; ".join(parts) + (f"; and {len(rows) - limit} more" if len(rows) > limit else "")


def _check_imu(imu: ImuSamples, cfg: ValidationConfig, source: str) -> tuple[ImuSamples, tuple[float, ...], list[str]]:
    warnings: list[str] = []
    t, acc, gyr = imu.t_s, imu.accel_mps2, imu.gyro_radps
    # timestamps in another unit: the median spacing against the rates vehicle IMUs have
    dt_s = float(np.median(np.diff(t)))
    lo_hz, hi_hz = cfg.imu_rate_range_hz
    if not lo_hz <= 1.0 / dt_s <= hi_hz:
        unit = ""
        for name, factor in (("milliseconds", 1e-3), ("microseconds", 1e-6), ("nanoseconds", 1e-9)):
            if lo_hz <= 1.0 / (dt_s * factor) <= hi_hz:
                unit = f"; timestamps in {name}? (at {1.0 / (dt_s * factor):.0f} Hz they would be)"
                break
        raise InputError(
            f"{source}: median sample spacing {dt_s:.6g} s ({1.0 / dt_s:.4g} Hz) is outside the IMU rates "
            f"{lo_hz:g}-{hi_hz:g} Hz (validation.imu_rate_range_hz){unit}; geoloc expects seconds"
        )
    # values no vehicle IMU reports: isolated ones repaired, many an error
    bad_acc = np.abs(acc).max(axis=1) > cfg.max_accel_mps2
    bad_gyr = np.abs(gyr).max(axis=1) > cfg.max_gyro_radps
    bad = bad_acc | bad_gyr
    repaired: np.ndarray = np.zeros(0, int)
    if bad.any():
        n_bad = int(bad.sum())
        what = "accel" if bad_acc.any() else "gyro"
        rows = np.flatnonzero(bad_acc if bad_acc.any() else bad_gyr)
        limit = f"|accel| <= {cfg.max_accel_mps2:g} m/s^2, |gyro| <= {cfg.max_gyro_radps:g} rad/s"
        if n_bad > cfg.max_repaired_share * len(t):
            raise InputError(
                f"{source}: {n_bad} of {len(t)} IMU samples beyond what a vehicle IMU reports ({limit}, "
                f"validation.max_accel_mps2 / max_gyro_radps): {_describe(imu, rows, what)}; raw sensor counts, "
                f"or another unit?"
            )
        warnings.append(
            f"{source}: {n_bad} IMU sample(s) beyond what a vehicle IMU reports ({limit}) replaced by their "
            f"neighbours' median: {_describe(imu, rows, what)}"
        )
        acc, gyr = _replace(acc, gyr, bad)
        repaired = np.flatnonzero(bad)
    # gravity: the median magnitude of the specific force over the drive
    g_med_mps2 = float(np.median(np.linalg.norm(acc, axis=1)))
    g_lo, g_hi = cfg.gravity_range_mps2
    if not g_lo <= g_med_mps2 <= g_hi:
        if 0.8 <= g_med_mps2 <= 1.2:
            cause = "the accelerometer looks like it is in g: multiply by 9.80665"
        elif g_med_mps2 < 2.0:
            cause = "gravity looks removed: geoloc needs the specific force, about +9.81 m/s^2 up at rest"
        else:
            cause = "another unit (ft/s^2: multiply by 0.3048), or a scale error"
        raise InputError(
            f"{source}: median |accel| over the drive is {g_med_mps2:.3f} m/s^2, expected gravity, "
            f"{g_lo:g}-{g_hi:g} m/s^2 (validation.gravity_range_mps2); {cause}"
        )
    # deg/s: a vehicle's angular rate stays far below a few rad/s nearly all the time
    w99_radps = float(np.percentile(np.linalg.norm(gyr, axis=1), 99))
    if w99_radps > cfg.max_typical_gyro_radps:
        raise InputError(
            f"{source}: 99th percentile of |gyro| is {w99_radps:.3f} rad/s, above the {cfg.max_typical_gyro_radps:g} "
            f"rad/s a vehicle turns at (validation.max_typical_gyro_radps); the angular rate looks like deg/s: "
            f"multiply by pi/180 ({np.deg2rad(w99_radps):.3f} rad/s)"
        )
    # isolated spikes inside the range
    spike = (np.abs(acc - _rolling_median(acc)).max(axis=1) > cfg.spike_accel_mps2) | (
        np.abs(gyr - _rolling_median(gyr)).max(axis=1) > cfg.spike_gyro_radps
    )
    if spike.any():
        rows = np.flatnonzero(spike)
        moved = ImuSamples(t, acc, gyr)
        what = f"{len(rows)} IMU spike(s) (validation.spike_accel_mps2 / spike_gyro_radps from the neighbours' median)"
        detail = f"{_describe(moved, rows, 'accel', 2)} (gyro {[np.round(gyr[i], 3).tolist() for i in rows[:2]]})"
        if cfg.spike_policy == "error":
            raise InputError(f"{source}: {what}: {detail}")
        if cfg.spike_policy == "clip":
            acc, gyr = _replace(acc, gyr, spike)
            repaired = np.union1d(repaired, rows)
            warnings.append(f"{source}: {what} replaced by their neighbours' median: {detail}")
        else:
            warnings.append(f"{source}: {what}: {detail}; validation.spike_policy=clip replaces them")
    if len(repaired):
        imu = ImuSamples(t, acc, gyr)
    return imu, tuple(float(t[i]) for i in repaired), warnings


def _replace(acc: np.ndarray, gyr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples with ``rows`` (boolean, (N,)) replaced by the median of their good neighbours."""
    acc, gyr = acc.copy(), gyr.copy()
    good = np.flatnonzero(~rows)
    for i in np.flatnonzero(rows):
        k = np.searchsorted(good, i)
        near = good[max(k - 3, 0) : k + 3]
        acc[i] = np.median(acc[near], axis=0)
        gyr[i] = np.median(gyr[near], axis=0)
    return acc, gyr


def _check_measurement_overlap(
    t_all_s: np.ndarray, n_kept: int, imu_t_s: np.ndarray, cfg: ValidationConfig, source: str
) -> None:
    n = len(t_all_s)
    span = f"[{imu_t_s[0]:.3f}, {imu_t_s[-1]:.3f}] s"
    if n == 0:
        if cfg.min_measurements > 0:
            raise InputError(
                f"{source}: no measurements; the estimators need pose measurements to track "
                f"(validation.min_measurements=0 allows an IMU-only run)"
            )
        return
    share = n_kept / n
    if n_kept < cfg.min_measurements or share < cfg.min_measurement_share:
        offset = float(np.median(t_all_s) - np.median(imu_t_s))
        raise InputError(
            f"{source}: only {n_kept} of {n} measurements lie inside the IMU's time span {span} (at least "
            f"{cfg.min_measurement_share:.0%} and {cfg.min_measurements} needed: validation.min_measurement_share, "
            f"min_measurements); measurements span [{t_all_s[0]:.3f}, {t_all_s[-1]:.3f}] s, their median "
            f"{offset:+.3f} s from the IMU's: another clock, or timestamps in another unit?"
        )


def _check_positions(t_s: np.ndarray, xy_m: np.ndarray, cfg: ValidationConfig, source: str) -> list[str]:
    """Positions in another unit (degrees, mm) or another frame (UTM); returns warnings."""
    if len(t_s) < 3:
        return []
    step_m = np.linalg.norm(np.diff(xy_m, axis=0), axis=1)
    dt_s = np.diff(t_s)
    if np.all(np.abs(xy_m) <= 180.0) and float(np.median(step_m)) < 1e-4 and float(np.ptp(xy_m, axis=0).max()) > 0:
        raise InputError(
            f"{source}: positions move by a median {float(np.median(step_m)):.2e} per step and stay within "
            f"+-180: they look like degrees (latitude/longitude); geoloc needs metres in a local east-north-up "
            f"frame (geoloc convert, or geoloc.geo's projection)"
        )
    speed_mps = float(np.median(step_m / dt_s))
    if speed_mps > cfg.max_speed_mps:
        raise InputError(
            f"{source}: median speed between consecutive positions is {speed_mps:.4g} m/s, above "
            f"{cfg.max_speed_mps:g} m/s (validation.max_speed_mps); positions in another unit (mm, cm, feet) "
            f"or timestamps in another unit?"
        )
    far_m = float(np.abs(xy_m).max())
    if far_m > cfg.max_local_coordinate_m:
        return [
            f"{source}: coordinates up to {far_m:.4g} m from the world frame's origin: this looks like UTM or another "
            f"projected frame, not a local frame around the drive (validation.max_local_coordinate_m); float32 "
            f"stages (aerial crops, the networks) lose precision there; a local origin near the drive avoids it"
        ]
    return []


def _check_against_ground_truth(
    measurements: Sequence[PoseMeasurement], gt: PoseSeries, cfg: ValidationConfig, source: str
) -> None:
    t = np.array([m.t_s for m in measurements])
    inside = (t >= gt.t_s[0]) & (t <= gt.t_s[-1])
    if inside.sum() < 1 or len(gt) < 2:
        return
    xy = np.array([m.xy_m for m in measurements])[inside]
    gt_xy = np.stack([np.interp(t[inside], gt.t_s, gt.T_world_body[:, i, 3]) for i in (0, 1)], axis=1)
    offset_m = float(np.median(np.linalg.norm(xy - gt_xy, axis=1)))
    if offset_m > cfg.max_measurement_offset_m:
        d_m = np.median(xy - gt_xy, axis=0)
        raise InputError(
            f"{source}: the measurements lie a median {offset_m:.4g} m from the ground truth at the same times "
            f"(offset east {d_m[0]:+.4g} m, north {d_m[1]:+.4g} m; validation.max_measurement_offset_m): they and the "
            f"ground truth are in different frames (UTM and local, or another origin)"
        )
