"""Trajectory metrics (pure numpy, evo-like): 2-D absolute position error, yaw error, lateral and longitudinal
error, recall, and a "tracked" flag.

Association: the estimate is evaluated at *its own* epochs. Ground truth is interpolated at each epoch time
(:func:`interpolate_poses`: position linear, roll/pitch/yaw linear on the unwrapped angles) when the epoch lies
inside the ground truth's span and the two ground-truth samples around it are at most ``max_gt_gap_s`` apart;
other epochs are left out (their number is reported as ``n_unmatched``). No alignment (Umeyama or otherwise) is
applied: the world frame is geo-referenced, so an estimate must be right in absolute terms.

Errors are in 2-D: ``e = xy_est - xy_gt`` (world frame), ``ape = |e|``; longitudinal and lateral errors are ``e``
in the ground truth's body axes (x forward, y left); yaw error is ``wrap(yaw_est - yaw_gt)``.

Tracked: an estimate is *lost* when its position error stays above ``lost_threshold_m`` for longer than
``lost_duration_s`` (measured from the first to the last epoch of a run of consecutive epochs above the
threshold); ``tracked`` is True when it is never lost. ``lost_at_s`` is the time at which the first such run
began; ``recovered_at_s``, for an estimate that was lost, the first epoch from which its error stays within the
threshold to the end (None when it was never lost or is still off at the end).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from geoloc.estimation.interface import Trajectory
from geoloc.geometry import R_to_rpy, make_T, rpy_to_R, wrap_angle_rad
from geoloc.types import PoseSeries

__all__ = ["MetricsConfig", "TrajectoryMetrics", "interpolate_poses", "evaluate_trajectory", "SUMMARY_KEYS"]

#: the scalar metrics, in table order
SUMMARY_KEYS = (
    "ape_mean_m",
    "ape_rmse_m",
    "ape_median_m",
    "ape_max_m",
    "yaw_mean_deg",
    "lateral_rmse_m",
    "longitudinal_rmse_m",
    "recall_1m",
    "recall_3m",
    "recall_5m",
    "tracked",
)


@dataclass(frozen=True)
class MetricsConfig:
    """Evaluation settings.

    Attributes:
        lost_threshold_m: position error above which an epoch counts as off.
        lost_duration_s: an estimate off for longer than this is lost (not tracked).
        max_gt_gap_s: ground truth is not interpolated across gaps longer than this.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "lost_threshold_m": ">0",
        "lost_duration_s": ">=0",
        "max_gt_gap_s": ">=0",
    }

    lost_threshold_m: float = 5.0
    lost_duration_s: float = 5.0
    max_gt_gap_s: float = 0.5


@dataclass(frozen=True, eq=False)
class TrajectoryMetrics:
    """Metrics of one estimate against ground truth (see the module docstring for the definitions).

    Scalars are in :data:`SUMMARY_KEYS`; the per-epoch series have shape (N,) over the matched epochs.
    """

    label: str
    n_epochs: int
    n_unmatched: int
    ape_mean_m: float
    ape_rmse_m: float
    ape_median_m: float
    ape_max_m: float
    yaw_mean_deg: float
    yaw_rmse_deg: float
    lateral_rmse_m: float
    longitudinal_rmse_m: float
    recall_1m: float
    recall_3m: float
    recall_5m: float
    tracked: bool
    lost_at_s: float | None
    recovered_at_s: float | None
    t_s: np.ndarray = field(repr=False)
    ape_m: np.ndarray = field(repr=False)
    yaw_error_deg: np.ndarray = field(repr=False)
    lateral_error_m: np.ndarray = field(repr=False)
    longitudinal_error_m: np.ndarray = field(repr=False)

    def to_dict(self, include_series: bool = False) -> dict:
        """JSON-ready dict: the :data:`SUMMARY_KEYS` plus counts (and the series when asked)."""
        d: dict = {k: getattr(self, k) for k in SUMMARY_KEYS}
        d["tracked"] = bool(self.tracked)
        d.update(
            label=self.label,
            n_epochs=self.n_epochs,
            n_unmatched=self.n_unmatched,
            yaw_rmse_deg=self.yaw_rmse_deg,
            lost_at_s=self.lost_at_s,
            recovered_at_s=self.recovered_at_s,
        )
        for k, v in d.items():
            if isinstance(v, np.floating):
                d[k] = float(v)
        if include_series:
            for k in ("t_s", "ape_m", "yaw_error_deg", "lateral_error_m", "longitudinal_error_m"):
                d[k] = getattr(self, k).tolist()
        return d


def interpolate_poses(poses: PoseSeries, t_s: np.ndarray | Sequence[float], max_gap_s: float = np.inf) -> PoseSeries:
    """Poses at other times: position linear, roll/pitch/yaw linear on the unwrapped angles.

    Args:
        poses: at least one pose.
        t_s: times inside the span of ``poses``, strictly increasing.
        max_gap_s: refuse to interpolate between samples further apart than this.

    Raises:
        ValueError: for times outside the span or inside a longer gap.
    """
    t = np.asarray(t_s, np.float64).reshape(-1)
    mask = _interpolable(poses.t_s, t, max_gap_s)
    if not np.all(mask):
        k = int(np.argmin(mask))
        raise ValueError(
            f"interpolate_poses: time {t[k]:.3f} s is outside the poses' span "
            f"[{poses.t_s[0]:.3f}, {poses.t_s[-1]:.3f}] s or inside a gap over {max_gap_s} s"
        )
    if len(poses) == 1:
        return PoseSeries(t, np.repeat(poses.T_world_body, len(t), axis=0))
    roll, pitch, yaw = R_to_rpy(poses.T_world_body[:, :3, :3])
    rpy = np.stack([roll, pitch, np.unwrap(yaw)], axis=1)
    pos = poses.T_world_body[:, :3, 3]
    i = np.clip(np.searchsorted(poses.t_s, t, side="right") - 1, 0, len(poses) - 2)
    u = ((t - poses.t_s[i]) / (poses.t_s[i + 1] - poses.t_s[i]))[:, None]
    p = pos[i] * (1 - u) + pos[i + 1] * u
    a = rpy[i] * (1 - u) + rpy[i + 1] * u
    return PoseSeries(t, make_T(rpy_to_R(a[:, 0], a[:, 1], a[:, 2]), p))


def _interpolable(t_ref: np.ndarray, t: np.ndarray, max_gap_s: float) -> np.ndarray:
    tol = 1e-9
    inside = (t >= t_ref[0] - tol) & (t <= t_ref[-1] + tol)
    if len(t_ref) < 2:
        return inside & (np.abs(t - t_ref[0]) <= tol)
    i = np.clip(np.searchsorted(t_ref, t, side="right") - 1, 0, len(t_ref) - 2)
    exact = np.isclose(t, t_ref[i], rtol=0, atol=tol) | np.isclose(t, t_ref[i + 1], rtol=0, atol=tol)
    return inside & (exact | (t_ref[i + 1] - t_ref[i] <= max_gap_s))


def _lost_at(t: np.ndarray, off: np.ndarray, duration_s: float) -> float | None:
    if not np.any(off):
        return None
    edges = np.diff(np.concatenate([[0], off.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    for s, e in zip(starts, ends, strict=True):
        if t[e] - t[s] > duration_s:
            return float(t[s])
    return None


def _recovered_at(t: np.ndarray, off: np.ndarray, lost_at_s: float | None) -> float | None:
    """The first epoch after the last off one, when the estimate was lost and that epoch exists."""
    if lost_at_s is None:
        return None
    last_off = int(np.flatnonzero(off)[-1])
    return float(t[last_off + 1]) if last_off + 1 < len(t) else None


def evaluate_trajectory(
    estimate: Trajectory,
    ground_truth: PoseSeries,
    cfg: MetricsConfig | None = None,
    t_eval_s: np.ndarray | None = None,
) -> TrajectoryMetrics:
    """Evaluates an estimate against ground truth (see the module docstring).

    Args:
        estimate: the trajectory (its epochs are the evaluation times).
        ground_truth: ``T_world_body`` over time.
        cfg: settings; defaults when None.
        t_eval_s: evaluate only the estimate's epochs at these times (within 1 us), e.g. held-out epochs.

    Raises:
        ValueError: when no epoch can be matched with ground truth.
    """
    cfg = cfg or MetricsConfig()
    t = np.asarray(estimate.t_s, np.float64)
    keep = np.ones(len(t), bool)
    if t_eval_s is not None:
        te = np.sort(np.asarray(t_eval_s, np.float64).reshape(-1))
        if len(te) == 0:
            keep[:] = False
        else:
            j = np.searchsorted(te, t)
            lo, hi = te[np.clip(j - 1, 0, len(te) - 1)], te[np.clip(j, 0, len(te) - 1)]
            keep &= np.minimum(np.abs(t - lo), np.abs(t - hi)) <= 1e-6
    n_asked = int(keep.sum())
    keep &= _interpolable(ground_truth.t_s, t, cfg.max_gt_gap_s)
    if not np.any(keep):
        raise ValueError(
            f"evaluate_trajectory({estimate.label!r}): no epoch matches the ground truth "
            f"(estimate {t[0] if len(t) else float('nan'):.3f}..{t[-1] if len(t) else float('nan'):.3f} s, "
            f"ground truth {ground_truth.t_s[0]:.3f}..{ground_truth.t_s[-1]:.3f} s)"
        )
    t = t[keep]
    est = estimate.xy_yaw[keep]
    gt = interpolate_poses(ground_truth, t, cfg.max_gt_gap_s).xy_yaw
    e = est[:, :2] - gt[:, :2]
    ape = np.linalg.norm(e, axis=1)
    c, s = np.cos(gt[:, 2]), np.sin(gt[:, 2])
    lon = e[:, 0] * c + e[:, 1] * s
    lat = -e[:, 0] * s + e[:, 1] * c
    yaw_err = np.degrees(wrap_angle_rad(est[:, 2] - gt[:, 2]))
    off = ape > cfg.lost_threshold_m
    lost_at = _lost_at(t, off, cfg.lost_duration_s)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2)))

    return TrajectoryMetrics(
        label=estimate.label,
        n_epochs=len(t),
        n_unmatched=n_asked - len(t),
        ape_mean_m=float(np.mean(ape)),
        ape_rmse_m=rms(ape),
        ape_median_m=float(np.median(ape)),
        ape_max_m=float(np.max(ape)),
        yaw_mean_deg=float(np.mean(np.abs(yaw_err))),
        yaw_rmse_deg=rms(yaw_err),
        lateral_rmse_m=rms(lat),
        longitudinal_rmse_m=rms(lon),
        recall_1m=float(np.mean(ape <= 1.0)),
        recall_3m=float(np.mean(ape <= 3.0)),
        recall_5m=float(np.mean(ape <= 5.0)),
        tracked=lost_at is None,
        lost_at_s=lost_at,
        recovered_at_s=_recovered_at(t, off, lost_at),
        t_s=t,
        ape_m=ape,
        yaw_error_deg=yaw_err,
        lateral_error_m=lat,
        longitudinal_error_m=lon,
    )
