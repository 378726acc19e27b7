"""Drives without a town, for estimator tests and benchmarks: a curvy synthetic road (:func:`random_path`) and a
random drive of an exact duration on it (:func:`random_drive_motion`)."""

from __future__ import annotations

import math

import numpy as np

from geoloc.sim.motion.model import SpeedProfileConfig, VehicleMotion
from geoloc.sim.motion.path import motion_along_path


def random_path(
    rng: np.random.Generator,
    length_m: float,
    straight_m: tuple[float, float] = (40.0, 250.0),
    turn_deg: tuple[float, float] = (20.0, 110.0),
    turn_radius_m: tuple[float, float] = (12.0, 80.0),
    step_m: float = 1.0,
) -> np.ndarray:
    """A curvy synthetic road without a town: straights and circular turns of random lengths, angles and radii.

    Args:
        rng: random generator.
        length_m: total length.
        straight_m: range of straight lengths.
        turn_deg: range of turn angles (left or right at random).
        turn_radius_m: range of turn radii.
        step_m: point spacing.

    Returns:
        The polyline, shape (M, 2), starting at the origin heading east.
    """
    if length_m <= 0:
        raise ValueError(f"random_path: length_m must be positive, got {length_m}")
    pts = [np.zeros(2)]
    heading = 0.0
    total = 0.0
    straight = True
    while total < length_m:
        if straight:
            n = max(int(rng.uniform(*straight_m) / step_m), 1)
            d = np.array([math.cos(heading), math.sin(heading)]) * step_m
            start = pts[-1]
            pts.extend(start + d * (i + 1) for i in range(n))
            total += n * step_m
        else:
            radius = rng.uniform(*turn_radius_m)
            angle = math.radians(rng.uniform(*turn_deg)) * rng.choice([-1.0, 1.0])
            n = max(int(abs(angle) * radius / step_m), 1)
            for _ in range(n):
                heading += angle / n
                pts.append(pts[-1] + np.array([math.cos(heading), math.sin(heading)]) * abs(angle) * radius / n)
            total += abs(angle) * radius
        straight = not straight
    return np.array(pts)


def random_drive_motion(
    seed: int,
    duration_s: float,
    cfg: SpeedProfileConfig | None = None,
    rate_hz: float = 100.0,
    t0_s: float = 0.0,
) -> VehicleMotion:
    """A random drive of exactly ``duration_s`` on a :func:`random_path` (for estimator tests and benchmarks).

    Args:
        seed: random seed (path, stops, speeds).
        duration_s: duration, seconds (> 0).
        cfg: speed profile; defaults when None.
        rate_hz: sampling rate.
        t0_s: time of the first sample.

    Returns:
        The motion over [t0_s, t0_s + duration_s]; it starts at rest and is usually moving at the end.
    """
    if duration_s <= 0:
        raise ValueError(f"random_drive_motion: duration_s must be positive, got {duration_s}")
    cfg = cfg or SpeedProfileConfig()
    rng = np.random.default_rng(seed)
    length = max(duration_s * cfg.cruise_speed_mps * 1.1, 100.0)
    for _ in range(8):
        path = random_path(rng, length)
        motion = motion_along_path(path, cfg, rng, rate_hz=rate_hz, t0_s=t0_s)
        if motion.duration_s >= duration_s:
            n = int(math.floor(duration_s * rate_hz + 1e-9)) + 1
            return motion.at(t0_s + np.arange(n) / rate_hz)
        length *= 1.5 * duration_s / max(motion.duration_s, 1.0)
    raise RuntimeError(f"random_drive_motion: could not make a {duration_s} s drive")
