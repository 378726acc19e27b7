"""Lidar odometry: the body's motion between two scans, with its covariance, from scan-to-scan GICP (small_gicp).

The closed loop aids its estimator with it where the aerial registrations cannot see: along a uniform road a frame
measures the position across the road only, and the estimator's along-road position then rests on its speed,
which the IMU alone lets drift (its accelerometer bias integrates twice). Where consecutive lidar scans see
structure above the ground (posts, hedges, trees, buildings), their relative pose pins the speed to centimetres
per second; where they see none (an open field), there is no motion to give.

The relative pose ``T_a_b`` is the body at scan b in the body frame at scan a. Its covariance is over GTSAM's
Pose3 tangent ``(rot_x, rot_y, rot_z, t_x, t_y, t_z)`` at ``T_a_b`` (a right perturbation, ``T_a_b @ Exp(d)``),
so it becomes a ``gtsam.BetweenFactorPose3`` as it is. small_gicp's Gauss-Newton Hessian ``H`` is over the same
tangent of the lidar (it perturbs the source scan on the right, rotation first), moved to the body by the adjoint:
``cov = Ad (inflation * H^-1) Ad^T + floor``.

What the measurements on simulated rural drives showed (``benchmarks/bench_odometry.py``): ``H`` does not flag
the weak direction. Along a road between flat fields GICP may slide by up to 2 m while ``H`` states 2.5 cm; the
lidar's rings on flat ground move with the sensor and pull towards no motion. So the ground is removed
(``ground_clearance_m``), both scans are de-skewed by the predicted motion, and GICP runs from two starts
``consistency_offset_m`` behind and ahead of the prediction: a motion is given only when both end within
``consistency_m`` of each other, and its covariance is then ``H``'s plus a floor fitted by NEES.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoloc.geometry import inv_T
from geoloc.types import RelativeMotion

__all__ = ["LidarOdometryConfig", "scan_odometry", "deskew"]


@dataclass
class LidarOdometryConfig:
    """Scan-to-scan lidar odometry (``configs/tracking.yaml``, section ``odometry``).

    Attributes:
        enabled: aid the estimator with the relative motion between consecutive registered frames' scans.
        max_range_m: points farther from the lidar are dropped (sparse, and the ground's normals are poor there).
        min_range_m: points nearer are dropped (the vehicle's own body).
        ground_clearance_m: points less than this above the ground are dropped (0: kept): a lidar's rings on flat
            ground move with the sensor, which pulls scan-to-scan ICP towards no motion.
        downsampling_m: voxel size the scans are downsampled to.
        max_correspondence_m: GICP's correspondence distance.
        max_iterations: GICP's iteration limit.
        inflation: the Hessian's inverse times this is the covariance (its errors are normalised by regularised
            point covariances, not by the lidar's noise).
        floor_sigma_m: added to every translation sigma (as a variance) ...
        floor_sigma_deg: ... and to every rotation sigma.
        min_inlier_fraction: a result with fewer of the source's points matched is discarded.
        consistency_offset_m: GICP runs twice, from the predicted motion shifted this far back and forth along
            it; ...
        consistency_m: ... the result is discarded when the two end farther apart than this. Along a road
            between flat fields the scans' structure may not fix the motion along the road, and GICP's Hessian
            does not say so (measured: its along-road sigma of 2.5 cm against errors up to 2 m); two starts that
            converge to one motion do (docs/tracking.md, "Lidar odometry").
        max_speed_mps: a result implying a faster motion is discarded.
        sweep_period_s: one revolution of the lidar; each point is moved from its firing time to the scan's time
            by the predicted motion (de-skewing; 0: the points are taken as they are). The column facing forward
            fires at the scan's time and the sensor spins clockwise seen from above (KITTI's HDL-64E, the
            simulator).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "max_range_m": ">0",
        "min_range_m": ">=0",
        "ground_clearance_m": ">=0",
        "downsampling_m": ">0",
        "max_correspondence_m": ">0",
        "max_iterations": ">=1",
        "inflation": ">0",
        "floor_sigma_m": ">0",
        "floor_sigma_deg": ">0",
        "min_inlier_fraction": "[0, 1]",
        "consistency_offset_m": ">0",
        "consistency_m": ">0",
        "max_speed_mps": ">0",
        "sweep_period_s": ">=0",
    }

    enabled: bool = True
    max_range_m: float = 50.0
    min_range_m: float = 3.0
    ground_clearance_m: float = 0.3
    downsampling_m: float = 0.4
    max_correspondence_m: float = 1.5
    max_iterations: int = 60
    inflation: float = 1.0
    floor_sigma_m: float = 0.03
    floor_sigma_deg: float = 0.15
    min_inlier_fraction: float = 0.3
    consistency_offset_m: float = 0.75
    consistency_m: float = 0.05
    max_speed_mps: float = 60.0
    sweep_period_s: float = 0.1


def _points(points_lidar: np.ndarray, cfg: LidarOdometryConfig, twist_lidar: np.ndarray) -> np.ndarray:
    p = np.asarray(points_lidar, np.float64)
    r = np.linalg.norm(p[:, :2], axis=1)
    p = p[(r >= cfg.min_range_m) & (r <= cfg.max_range_m)]
    if cfg.sweep_period_s > 0:
        p = deskew(p, twist_lidar, cfg.sweep_period_s)
    if cfg.ground_clearance_m > 0:
        p = p[~_ground(p, cfg.ground_clearance_m)]
    return np.ascontiguousarray(p)


def deskew(points_lidar: np.ndarray, twist_lidar: np.ndarray, sweep_period_s: float) -> np.ndarray:
    """Moves each point from the lidar frame of its firing time into the lidar frame at the scan's time.

    Args:
        points_lidar: (N, 3), each in the lidar frame at its firing time ``-azimuth / (2 pi) * sweep_period_s``
            (the forward column at the scan's time, spinning clockwise seen from above).
        twist_lidar: the lidar's velocity in its own frame, (omega_x, omega_y, omega_z, v_x, v_y, v_z) in rad/s
            and m/s, constant over the sweep; first order in the rotation.
        sweep_period_s: one revolution.

    Returns:
        (N, 3), lidar frame at the scan's time.
    """
    t = -np.arctan2(points_lidar[:, 1], points_lidar[:, 0]) / (2 * math.pi) * sweep_period_s
    w, v = twist_lidar[:3], twist_lidar[3:]
    return points_lidar + np.cross(t[:, None] * w, points_lidar) + t[:, None] * v


def _ground(points: np.ndarray, clearance_m: float, cell_m: float = 4.0) -> np.ndarray:
    """Points within ``clearance_m`` above the ground, (N,) bool: the ground height of each ``cell_m`` cell is
    its points' 10th height percentile (a lidar sees the ground first), which follows slopes and camber."""
    ij = np.floor(points[:, :2] / cell_m).astype(np.int64)
    cell = (ij[:, 0] + 100000) * 200003 + ij[:, 1]
    order = np.lexsort((points[:, 2], cell))
    c, z = cell[order], points[order, 2]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
    counts = np.diff(np.r_[starts, len(c)])
    ground_z = z[starts + (counts * 0.1).astype(np.int64)]
    out = np.empty(len(points), bool)
    out[order] = z < np.repeat(ground_z, counts) + clearance_m
    return out


def scan_odometry(
    points_a_lidar: np.ndarray,
    points_b_lidar: np.ndarray,
    t_a_s: float,
    t_b_s: float,
    T_body_lidar: np.ndarray,
    init_T_a_b: np.ndarray,
    cfg: LidarOdometryConfig | None = None,
) -> RelativeMotion | str:
    """Registers scan b onto scan a by GICP.

    Args:
        points_a_lidar: scan a, (N, 3), lidar frame; points_b_lidar: scan b, (M, 3).
        t_a_s: scan a's time; t_b_s: scan b's (later).
        T_body_lidar: the lidar in the body frame, (4, 4).
        init_T_a_b: the predicted body motion (the estimator's), (4, 4).
        cfg: settings.

    Returns:
        The relative motion, or why there is none (too few points, no convergence, too few matches, two starts
        that end apart, a motion faster than ``max_speed_mps``).
    """
    import small_gicp

    cfg = cfg or LidarOdometryConfig()
    T_lidar_body = inv_T(T_body_lidar)
    init = T_lidar_body @ np.asarray(init_T_a_b, np.float64) @ T_body_lidar  # lidar a <- lidar b
    # the predicted mean velocity of the lidar over the interval (first order), for de-skewing both scans
    R = init[:3, :3]
    rot = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    twist = np.concatenate([rot, init[:3, 3]]) / (t_b_s - t_a_s)
    a, b = _points(points_a_lidar, cfg, twist), _points(points_b_lidar, cfg, twist)
    if min(len(a), len(b)) < 100:
        return f"too few lidar points within {cfg.min_range_m}-{cfg.max_range_m} m ({len(a)}, {len(b)})"
    target, target_tree = small_gicp.preprocess_points(a, cfg.downsampling_m, num_threads=1)
    source, _ = small_gicp.preprocess_points(b, cfg.downsampling_m, num_threads=1)
    t = init[:3, 3]
    along = t / np.linalg.norm(t) if np.linalg.norm(t) > 0.1 else T_lidar_body[:3, 0]  # the motion, or body x
    results = []
    for sign in (-1.0, 1.0):
        start = init.copy()
        start[:3, 3] += sign * cfg.consistency_offset_m * along
        res = small_gicp.align(
            target, source, target_tree, start, registration_type="GICP",
            max_correspondence_distance=cfg.max_correspondence_m, max_iterations=cfg.max_iterations,
            num_threads=1,
        )  # fmt: skip
        if not res.converged:
            return f"lidar odometry did not converge in {res.iterations} iterations"
        inliers = res.num_inliers / max(source.size(), 1)
        if inliers < cfg.min_inlier_fraction:
            return f"lidar odometry matched {100 * inliers:.0f} % of the points"
        results.append(res)
    gap_m = float(np.linalg.norm(results[0].T_target_source[:3, 3] - results[1].T_target_source[:3, 3]))
    if gap_m > cfg.consistency_m:
        return f"lidar odometry inconsistent: starts {2 * cfg.consistency_offset_m:.1f} m apart end {gap_m:.2f} m apart"
    res = results[0]
    T_la_lb = np.asarray(res.T_target_source)
    T_a_b = T_body_lidar @ T_la_lb @ T_lidar_body
    speed = float(np.linalg.norm(T_a_b[:3, 3])) / (t_b_s - t_a_s)
    if speed > cfg.max_speed_mps:
        return f"lidar odometry implies {speed:.0f} m/s"
    # H is over lidar b's tangent; the body's tangent is its adjoint: d_body = Ad(T_body_lidar) d_lidar
    H = 0.5 * (np.asarray(res.H) + np.asarray(res.H).T)
    w, V = np.linalg.eigh(H)
    cov_lidar = (V / np.maximum(w, 1e-9)) @ V.T * cfg.inflation
    Ad = _adjoint(T_body_lidar)
    cov = Ad @ cov_lidar @ Ad.T
    cov += np.diag([math.radians(cfg.floor_sigma_deg) ** 2] * 3 + [cfg.floor_sigma_m**2] * 3)
    return RelativeMotion(float(t_a_s), float(t_b_s), T_a_b, cov, "lidar")


def _adjoint(T: np.ndarray) -> np.ndarray:
    """The adjoint of an SE(3) pose over the (rot, trans) tangent, (6, 6)."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, :3] = tx @ R
    Ad[3:, 3:] = R
    return Ad
