"""Pictures of estimates: trajectories against ground truth, errors over time, estimators side by side.

Every function takes data and an output path, draws with matplotlib's Agg canvas (no pyplot, no display, no
global state), writes the file atomically (format from the suffix: .png, .pdf, .svg) and returns the path.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from geoloc.estimation.interface import Trajectory
from geoloc.io.atomic import atomic_path
from geoloc.metrics import TrajectoryMetrics
from geoloc.types import PoseMeasurement, PoseSeries

__all__ = [
    "plot_trajectories",
    "plot_errors",
    "split_far_off",
    "plot_comparison",
    "plot_on_aerial",
    "plot_registration",
]

_GT_STYLE = {"color": "black", "lw": 2.0, "alpha": 0.6, "label": "ground truth"}


def _save(fig: Figure, path: str | os.PathLike, dpi: int) -> Path:
    path = Path(path)
    FigureCanvasAgg(fig)
    fmt = path.suffix.lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")
    return path


def _draw_trajectories(
    ax,
    ground_truth: PoseSeries | None,
    estimates: Sequence[Trajectory],
    measurements: Sequence[PoseMeasurement] = (),
) -> None:
    if ground_truth is not None:
        xy = ground_truth.T_world_body[:, :2, 3]
        ax.plot(xy[:, 0], xy[:, 1], **_GT_STYLE)
        ax.plot(xy[0, 0], xy[0, 1], "o", color="black", ms=6)
    if measurements:
        z = np.array([m.xy_m for m in measurements])
        ax.scatter(z[:, 0], z[:, 1], s=3, color="0.6", alpha=0.5, label="measurements", zorder=1)
    for est in estimates:
        xy = est.T_world_body[:, :2, 3]
        ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=est.label or "estimate")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def _draw_errors(ax_ape, ax_yaw, metrics: Sequence[TrajectoryMetrics], log_scale: bool, t0_s: float | None = None):
    if t0_s is None:
        t0_s = metrics[0].t_s[0] if metrics and len(metrics[0].t_s) else 0.0
    for m in metrics:
        t = m.t_s - t0_s
        ax_ape.plot(t, m.ape_m, lw=1.0, label=f"{m.label} (mean {m.ape_mean_m:.2f} m)")
        if ax_yaw is not None:
            ax_yaw.plot(t, m.yaw_error_deg, lw=1.0, label=m.label)
    ax_ape.set_ylabel("position error [m]")
    if log_scale:
        ax_ape.set_yscale("log")
    ax_ape.grid(True, alpha=0.3)
    ax_ape.legend(loc="best", fontsize=8)
    last = ax_ape
    if ax_yaw is not None:
        ax_yaw.set_ylabel("yaw error [deg]")
        ax_yaw.grid(True, alpha=0.3)
        last = ax_yaw
    last.set_xlabel("time since start [s]")


def plot_trajectories(
    ground_truth: PoseSeries | None,
    estimates: Sequence[Trajectory],
    path: str | os.PathLike,
    title: str = "",
    measurements: Sequence[PoseMeasurement] = (),
    dpi: int = 120,
) -> Path:
    """Top view of estimates (one line each, labelled by ``Trajectory.label``) over the ground truth.

    Args:
        ground_truth: drawn in black, or None.
        estimates: trajectories to draw.
        path: output image.
        title: figure title.
        measurements: drawn as grey dots when given.
        dpi: resolution of raster formats.
    """
    fig = Figure(figsize=(7, 7))
    ax = fig.add_subplot(1, 1, 1)
    _draw_trajectories(ax, ground_truth, estimates, measurements)
    if title:
        ax.set_title(title)
    return _save(fig, path, dpi)


def split_far_off(metrics: Sequence[TrajectoryMetrics], ratio: float = 20.0):
    """(near, far): the rows whose largest position error exceeds ``ratio`` times the median of the rows' largest
    errors go to ``far`` (e.g. IMU-only dead reckoning, kilometres off), so that they do not flatten the others."""
    peaks = np.array([np.nanmax(m.ape_m) if len(m.ape_m) else 0.0 for m in metrics])
    if len(metrics) < 2:
        return list(metrics), []
    ref = float(np.median(peaks))
    is_far = (peaks > ratio * ref) if ref > 0 else np.zeros(len(peaks), bool)
    if is_far.all():
        return list(metrics), []
    return [m for m, f in zip(metrics, is_far, strict=True) if not f], [
        m for m, f in zip(metrics, is_far, strict=True) if f
    ]


def plot_errors(
    metrics: Sequence[TrajectoryMetrics],
    path: str | os.PathLike,
    title: str = "",
    log_scale: bool = False,
    dpi: int = 120,
) -> Path:
    """Position error (top) and yaw error (bottom) over time, one line per estimator; rows far off the others'
    scale (:func:`split_far_off`) get a panel of their own above, with its own axis."""
    near, far = split_far_off(metrics)
    t0 = metrics[0].t_s[0] if metrics and len(metrics[0].t_s) else 0.0
    fig = Figure(figsize=(9, 8.5 if far else 6))
    if far:
        grid = fig.add_gridspec(3, 1, height_ratios=(0.7, 1.0, 1.0))
        ax0 = fig.add_subplot(grid[0])
        for m in far:
            ax0.plot(m.t_s - t0, m.ape_m, lw=1.0, color="0.35", label=f"{m.label} (mean {m.ape_mean_m:.1f} m)")
        ax0.set_ylabel("position error [m]")
        ax0.set_title("far off the others (own scale)", fontsize=9)
        ax0.grid(True, alpha=0.3)
        ax0.legend(loc="best", fontsize=8)
        ax1 = fig.add_subplot(grid[1], sharex=ax0)
        ax2 = fig.add_subplot(grid[2], sharex=ax0)
    else:
        ax1 = fig.add_subplot(2, 1, 1)
        ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    _draw_errors(ax1, ax2, near, log_scale, t0)
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)


def plot_comparison(
    ground_truth: PoseSeries | None,
    estimates: Sequence[Trajectory],
    metrics: Sequence[TrajectoryMetrics],
    path: str | os.PathLike,
    title: str = "",
    dpi: int = 120,
) -> Path:
    """Estimators side by side: trajectories (left), error over time (top right, log scale) and the mean and
    RMSE position errors as bars (bottom right)."""
    fig = Figure(figsize=(15, 7))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.2))
    _draw_trajectories(fig.add_subplot(grid[:, 0]), ground_truth, estimates)
    _draw_errors(fig.add_subplot(grid[0, 1]), None, metrics, log_scale=True)
    ax = fig.add_subplot(grid[1, 1])
    x = np.arange(len(metrics))
    ax.bar(x - 0.2, [m.ape_mean_m for m in metrics], 0.4, label="APE mean")
    ax.bar(x + 0.2, [m.ape_rmse_m for m in metrics], 0.4, label="APE RMSE")
    ax.set_xticks(x, [m.label + ("" if m.tracked else "\n(lost)") for m in metrics])
    ax.set_ylabel("position error [m]")
    ax.set_yscale("log")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)


def plot_on_aerial(
    image: np.ndarray,
    extent_m: tuple[float, float, float, float],
    ground_truth: PoseSeries | None,
    estimates: Sequence[Trajectory],
    path: str | os.PathLike,
    title: str = "",
    dpi: int = 150,
) -> Path:
    """Trajectories over an aerial image of the drive.

    Args:
        image: shape (H, W, 3) uint8, north up (an aerial crop taken at yaw pi/2).
        extent_m: (west, east, south, north) of the image in the world frame, metres.
        ground_truth, estimates, path, title, dpi: as :func:`plot_trajectories`.
    """
    fig = Figure(figsize=(8, 8))
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(image, extent=extent_m, origin="upper", interpolation="bilinear")
    _draw_trajectories(ax, ground_truth, estimates)
    ax.set_aspect("equal", adjustable="box")  # fixed limits: the box adapts (datalim would fight the limits)
    ax.set_xlim(extent_m[0], extent_m[1])
    ax.set_ylim(extent_m[2], extent_m[3])
    if title:
        ax.set_title(title)
    return _save(fig, path, dpi)


def _pca_rgb(features: np.ndarray, valid: np.ndarray, basis: np.ndarray | None = None):
    """Features (c, H, W) to RGB (H, W, 3) in [0, 1] by their first three principal components (of ``basis``'
    pixels when given, so two maps share one colouring); black where not valid. Returns (rgb, basis)."""
    c, h, w = features.shape
    x = features.reshape(c, -1).T
    v = valid.reshape(-1)
    if basis is None:
        mean = x[v].mean(axis=0)
        _, _, vt = np.linalg.svd(x[v] - mean, full_matrices=False)
        proj = (x[v] - mean) @ vt[:3].T
        lo, hi = np.percentile(proj, 2, axis=0), np.percentile(proj, 98, axis=0)
        basis = (mean, vt[:3], lo, hi)
    mean, comps, lo, hi = basis
    rgb = np.clip(((x - mean) @ comps.T - lo) / np.maximum(hi - lo, 1e-9), 0, 1)
    rgb[~v] = 0
    return rgb.reshape(h, w, -1), basis


def plot_registration(
    aerial_rgb: np.ndarray,
    aerial_features: np.ndarray,
    aerial_valid: np.ndarray,
    ground_grid: np.ndarray,
    grid_valid: np.ndarray,
    scores: np.ndarray,
    valid: np.ndarray,
    mpp: float,
    path: str | os.PathLike,
    title: str = "",
    truth_offset_m: tuple[float, float] | None = None,
    estimate_offset_m: tuple[float, float] | None = None,
    dpi: int = 130,
) -> Path:
    """One registration: the aerial crop (heading up), its features, the lifted ground features and the scores.

    Args:
        aerial_rgb: shape (A, A, 3) uint8; aerial_features: shape (c, A, A); aerial_valid: shape (A, A) bool.
        ground_grid: shape (c, G, G), the lifted ground features at the prior's heading; grid_valid: (G, G).
        scores: shape (R, 2D+1, 2D+1), S per hypothesis; valid: same shape.
        mpp: metres per pixel.
        path: output image.
        title: figure title.
        truth_offset_m: (forward, left) of the true pose from the crop centre (the prior), marked on the score map.
        estimate_offset_m: (forward, left) of the registration's estimate, marked too.
        dpi: resolution.
    """
    fa_rgb, basis = _pca_rgb(aerial_features, aerial_valid)
    fg_rgb, _ = _pca_rgb(ground_grid, grid_valid, basis)
    best = np.where(valid, scores, -1.0).max(axis=0)
    D = (scores.shape[1] - 1) // 2
    A, G = aerial_rgb.shape[0] * mpp / 2, ground_grid.shape[1] * mpp / 2
    fig = Figure(figsize=(16, 4.4))
    fig.subplots_adjust(wspace=0.3)  # room for the score map's axis label
    axes = [fig.add_subplot(1, 4, i + 1) for i in range(4)]
    axes[0].imshow(aerial_rgb, extent=(-A, A, -A, A))
    axes[0].set_title("aerial crop (heading up)")
    axes[1].imshow(fa_rgb, extent=(-A, A, -A, A))
    axes[1].set_title("aerial features (PCA)")
    axes[2].imshow(fg_rgb, extent=(-G, G, -G, G))
    axes[2].set_title("lifted ground features (PCA)")
    # the score map in metres: row i is forward (D - i) * mpp, column j is left (D - j) * mpp
    im = axes[3].imshow(best, extent=(D * mpp, -D * mpp, -D * mpp, D * mpp), cmap="viridis")
    axes[3].set_title("best score over rotations")
    axes[3].set_xlabel("left [m]")
    axes[3].set_ylabel("forward [m]")
    axes[3].plot(0.0, 0.0, "o", ms=7, mfc="none", mec="white", mew=1.5, label="prior (crop centre)")
    if truth_offset_m is not None:
        axes[3].plot(truth_offset_m[1], truth_offset_m[0], "r+", ms=14, mew=2, label="truth")
    if estimate_offset_m is not None:
        axes[3].plot(estimate_offset_m[1], estimate_offset_m[0], "x", color="orange", ms=10, mew=2,
                     label="registration")  # fmt: skip
    axes[3].legend(loc="lower right", fontsize=8)
    fig.colorbar(im, ax=axes[3], fraction=0.046)
    for ax in axes[:3]:
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)
