"""Faults injected into clean simulated measurements: gross outliers, bursts of consistent wrong matches, outages.

Each function takes the clean measurements of a drive (e.g. from
:func:`geoloc.sim.measurements.simulate_pose_measurements`) and returns a new tuple with the fault in it, so a
faulty drive and its clean counterpart differ only in the fault. Faulty measurements keep the nominal covariance
(as a wrong registration would claim it) and carry a ``source`` that names the fault (for analysis only;
estimators must not look at it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from geoloc.geometry import wrap_angle_rad
from geoloc.types import PoseMeasurement

__all__ = ["FaultInterval", "with_outliers", "with_bursts", "with_outage"]


@dataclass(frozen=True)
class FaultInterval:
    """A stretch of time with a fault.

    Attributes:
        t_start_s: first affected time.
        t_end_s: last affected time (the fault is over after it).
        kind: ``burst`` or ``outage``.
    """

    t_start_s: float
    t_end_s: float
    kind: str


def _moved(m: PoseMeasurement, dxy_m: np.ndarray, dyaw_rad: float, source: str) -> PoseMeasurement:
    yaw = None if not m.has_yaw else float(wrap_angle_rad(float(m.yaw_rad) + dyaw_rad))
    return PoseMeasurement(m.t_s, np.asarray(m.xy_m) + dxy_m, yaw, m.cov, source)


def _offset(rng: np.random.Generator, range_m: tuple[float, float], yaw_range_rad: tuple[float, float]):
    r = rng.uniform(*range_m)
    a = rng.uniform(-math.pi, math.pi)
    dyaw = rng.uniform(*yaw_range_rad) * rng.choice((-1.0, 1.0))
    return r * np.array([math.cos(a), math.sin(a)]), dyaw


def with_outliers(
    measurements: Sequence[PoseMeasurement],
    rng: np.random.Generator,
    fraction: float = 0.2,
    range_m: tuple[float, float] = (5.0, 50.0),
    yaw_range_rad: tuple[float, float] = (math.radians(5.0), math.radians(30.0)),
) -> tuple[PoseMeasurement, ...]:
    """Replaces a random ``fraction`` of the measurements by gross outliers (independent of each other).

    Args:
        measurements: the clean measurements, in time order.
        rng: random generator.
        fraction: share of outliers in [0, 1].
        range_m: (min, max) position offset; the direction is uniform.
        yaw_range_rad: (min, max) magnitude of the yaw offset; the sign is random.

    Returns:
        The measurements with outliers (``source="sim_outlier"``).
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"with_outliers: fraction {fraction} not in [0, 1]")
    out = []
    for m, bad in zip(measurements, rng.random(len(measurements)) < fraction, strict=True):
        out.append(_moved(m, *_offset(rng, range_m, yaw_range_rad), "sim_outlier") if bad else m)
    return tuple(out)


def with_bursts(
    measurements: Sequence[PoseMeasurement],
    rng: np.random.Generator,
    duration_s: float = 2.0,
    time_fraction: float = 0.1,
    range_m: tuple[float, float] = (5.0, 30.0),
    yaw_range_rad: tuple[float, float] = (0.0, math.radians(10.0)),
    margin_s: float = 20.0,
) -> tuple[tuple[PoseMeasurement, ...], tuple[FaultInterval, ...]]:
    """Bursts of consecutive wrong measurements, all off by the same offset (a registration locked on a wrong road).

    Bursts of ``duration_s`` cover ``time_fraction`` of the span (after ``margin_s``, and ``margin_s / 2`` before
    the end), evenly spaced with a random jitter of 15 % of the spacing (so good stretches stay long).

    Returns:
        (measurements with bursts, ``source="sim_burst"``; the bursts' intervals).
    """
    if not measurements:
        return (), ()
    t = np.array([m.t_s for m in measurements])
    t0, t1 = t[0] + margin_s, t[-1] - margin_s / 2 - duration_s
    n = max(int(round(time_fraction * (t[-1] - t[0]) / duration_s)), 1)
    if t1 <= t0:
        raise ValueError(f"with_bursts: a {t[-1] - t[0]:.1f} s drive is too short for bursts with {margin_s} s margins")
    spacing = (t1 - t0) / n
    starts = t0 + spacing * (np.arange(n) + 0.5) + rng.uniform(-0.15, 0.15, n) * spacing
    out = list(measurements)
    intervals = []
    for s in starts:
        dxy, dyaw = _offset(rng, range_m, yaw_range_rad)
        idx = np.flatnonzero((t >= s) & (t < s + duration_s))
        for i in idx:
            out[i] = _moved(out[i], dxy, dyaw, "sim_burst")
        if len(idx):
            intervals.append(FaultInterval(float(t[idx[0]]), float(t[idx[-1]]), "burst"))
    return tuple(out), tuple(intervals)


def with_outage(
    measurements: Sequence[PoseMeasurement], t_start_s: float, duration_s: float = 30.0
) -> tuple[tuple[PoseMeasurement, ...], FaultInterval]:
    """Drops every measurement in ``[t_start_s, t_start_s + duration_s)``.

    Returns:
        (the remaining measurements, the outage's interval).
    """
    t_end = t_start_s + duration_s
    kept = tuple(m for m in measurements if not (t_start_s <= m.t_s < t_end))
    return kept, FaultInterval(float(t_start_s), float(t_end), "outage")
