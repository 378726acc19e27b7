"""Multi-frame accumulation: the lifted ground points of the last frames moved into the current frame's body frame
and splatted into one grid, a longer footprint along the road than one frame's lidar reaches.

Each frame is lifted once (:meth:`geoloc.model.registration.Registrator.lift`: its points with their features, in
its own body frame) and kept in a :class:`FrameWindow` with its pose in an *odometry frame*: any planar frame in
which the relative motion between frames is right (the ground truth's in a benchmark, the estimator's predicted
motion between registrations in the closed loop, which corrections do not jump). A later frame takes the window's
points moved by ``T_now^-1 T_then`` in that frame. What the relative motion may be off by is the window's
``relative_cov``: the covariance of the points' displacement, weighted by how many points each frame gives, which
the closed loop adds to the registration's R.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from geoloc.geometry import relative_xy_yaw
from geoloc.model.registration import PointSet

__all__ = ["FrameWindow", "noisy_relative_xy_yaw", "window_indices"]


def window_indices(t_s: np.ndarray, i: int, accumulate_s: float, max_frames: int) -> list[int]:
    """The frames accumulated with frame ``i`` of a recording: those before it within ``accumulate_s`` of its time,
    newest first, at most ``max_frames`` (none when either is 0). ``t_s``: frame times, increasing, shape (F,)."""
    out: list[int] = []
    if accumulate_s <= 0:
        return out
    for j in range(i - 1, -1, -1):
        if float(t_s[i] - t_s[j]) > accumulate_s + 1e-6 or len(out) >= max_frames:
            break
        out.append(j)
    return out


def noisy_relative_xy_yaw(
    to_xy_yaw: np.ndarray, from_xy_yaw: np.ndarray, dt_s: float, m_per_s: float, deg_per_s: float, rng
) -> np.ndarray:
    """The relative pose of ``from`` in ``to`` (:func:`geoloc.geometry.relative_xy_yaw`) with a drawn error of an
    estimator's relative motion over ``dt_s``: each axis ``m_per_s * dt_s``, yaw ``deg_per_s * dt_s`` (sigmas)."""
    rel = relative_xy_yaw(to_xy_yaw, from_xy_yaw)
    n = rng.normal(size=3)
    return rel + np.array([n[0] * m_per_s * dt_s, n[1] * m_per_s * dt_s, math.radians(deg_per_s) * dt_s * n[2]])


@dataclass(frozen=True, eq=False)
class _Entry:
    t_s: float
    points: PointSet
    odometry_xy_yaw: np.ndarray
    growth_cov: np.ndarray  # (3, 3): the relative motion's accumulated uncertainty from the window's start


class FrameWindow:
    """The lifted points of the last frames, for accumulation.

    Args:
        accumulate_s: frames up to this many seconds before the current one are accumulated.
        max_frames: at most this many earlier frames.
    """

    def __init__(self, accumulate_s: float, max_frames: int):
        self.accumulate_s = float(accumulate_s)
        self.max_frames = int(max_frames)
        self._frames: deque[_Entry] = deque()

    @property
    def enabled(self) -> bool:
        return self.accumulate_s > 0 and self.max_frames > 0

    def clear(self) -> None:
        self._frames.clear()

    def push(
        self, t_s: float, points: PointSet, odometry_xy_yaw: np.ndarray, growth_cov: np.ndarray | None = None
    ) -> None:
        """Keeps a frame's lifted points (its body frame) with its pose in the odometry frame and, optionally, the
        running sum of the relative motion's covariance up to it (the odometry's own uncertainty growth, (3, 3),
        x, y, yaw in the axes the registration's R is given in)."""
        if not self.enabled:
            return
        g = np.zeros((3, 3)) if growth_cov is None else np.asarray(growth_cov, np.float64)
        self._frames.append(_Entry(float(t_s), points, np.asarray(odometry_xy_yaw, np.float64), g))
        while len(self._frames) > self.max_frames + 1 or (self._frames and t_s - self._frames[0].t_s > 3600.0):
            self._frames.popleft()

    def past(
        self, t_s: float, odometry_xy_yaw: np.ndarray, growth_cov: np.ndarray | None = None, n_current: int = 0
    ) -> tuple[tuple[PointSet, ...], np.ndarray]:
        """The earlier frames' points moved into the body frame of a frame at ``odometry_xy_yaw`` (the odometry
        frame), newest first, and the covariance (x, y, yaw; the growth's axes) a registration on them gains from
        the relative motion's error: each frame's growth since it, weighted by its share of the points (the current
        frame's ``n_current`` points move by nothing).

        Frames newer than ``t_s`` or older than ``accumulate_s`` are left out."""
        if not self.enabled:
            return (), np.zeros((3, 3))
        g_now = np.zeros((3, 3)) if growth_cov is None else np.asarray(growth_cov, np.float64)
        out, covs, counts = [], [], []
        for e in reversed(self._frames):
            if e.t_s >= t_s - 1e-9:
                continue
            if t_s - e.t_s > self.accumulate_s + 1e-6 or len(out) >= self.max_frames:
                break
            out.append(e.points.moved(relative_xy_yaw(odometry_xy_yaw, e.odometry_xy_yaw)))
            d = g_now - e.growth_cov
            w, V = np.linalg.eigh(0.5 * (d + d.T))
            covs.append((V * np.clip(w, 0.0, None)) @ V.T)
            counts.append(len(e.points.xy_m))
        if not out:
            return (), np.zeros((3, 3))
        total = float(n_current + sum(counts))
        cov = sum((n / total) * c for n, c in zip(counts, covs, strict=True))
        return tuple(out), cov
