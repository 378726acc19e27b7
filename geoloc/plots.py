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

__all__ = ["plot_trajectories", "plot_errors", "plot_comparison"]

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


def _draw_errors(ax_ape, ax_yaw, metrics: Sequence[TrajectoryMetrics], log_scale: bool) -> None:
    for m in metrics:
        t = m.t_s - (metrics[0].t_s[0] if len(metrics[0].t_s) else 0.0)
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


def plot_errors(
    metrics: Sequence[TrajectoryMetrics],
    path: str | os.PathLike,
    title: str = "",
    log_scale: bool = False,
    dpi: int = 120,
) -> Path:
    """Position error (top) and yaw error (bottom) over time, one line per estimator."""
    fig = Figure(figsize=(9, 6))
    ax1 = fig.add_subplot(2, 1, 1)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    _draw_errors(ax1, ax2, metrics, log_scale)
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
