"""Driving along a path: the speed profile, the analytic evaluator of position, attitude and their derivatives,
and :func:`motion_along_path`."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from geoloc.geometry import wrap_angle_rad
from geoloc.sim.motion.model import SpeedProfileConfig, VehicleMotion
from geoloc.sim.motion.splines import (
    _convolve_valid,
    _hann_kernel,
    _padded_ctrl,
    _resample_polyline,
    _smooth_odd,
    _UniformBSpline,
)

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
_HEIGHT_STEP_M = 0.05

# ---------------------------------------------------------------- speed profile


def _min_filter(x: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return x.copy()
    xp = np.pad(x, radius, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(xp, 2 * radius + 1)
    return win.min(axis=1)


def _speed_profile(
    q_grid: np.ndarray,
    vlim: np.ndarray,
    stops: Sequence[tuple[float, float]],
    cfg: SpeedProfileConfig,
    dt_s: float,
) -> np.ndarray:
    """Speed dq/dt on a uniform time grid of step ``dt_s`` (starting and ending at rest)."""
    dq = q_grid[1] - q_grid[0]
    v = vlim.copy()
    v[0] = v[-1] = 0.0
    stop_idx: dict[int, float] = {}
    min_sep = max(int(round(5.0 / dq)), 2)  # stops closer than 5 m merge (longest dwell)
    for q_stop, dwell in sorted(stops):
        j = int(np.clip(round(q_stop / dq), 2, len(q_grid) - 3))
        near = [i for i in stop_idx if abs(i - j) < min_sep]
        if near:
            stop_idx[near[0]] = max(stop_idx[near[0]], dwell)
            continue
        v[j] = 0.0
        stop_idx[j] = dwell
    a_acc, a_dec = 0.9 * cfg.max_accel_mps2, 0.9 * cfg.max_decel_mps2
    for i in range(len(v) - 1):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2 * a_acc * dq))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * a_dec * dq))
    vm = np.maximum(v[:-1] + v[1:], 1e-9)
    dt = 2 * dq / vm
    t = np.concatenate([[0.0], np.cumsum(dt)])
    # dwell at stops: the time after each stop index shifts by the dwell. The smoothing window (half-width w)
    # eats w from each side of a standstill, so the schedule holds every standstill 2 w longer.
    w = cfg.accel_smoothing_s
    t_knots, v_knots = [0.0], [0.0]
    shift = cfg.initial_rest_s + w
    for i in range(len(v)):
        t_knots.append(t[i] + shift)
        v_knots.append(v[i])
        if i in stop_idx:
            shift += stop_idx[i] + 2 * w
            t_knots.append(t[i] + shift)
            v_knots.append(0.0)
    t_end = t_knots[-1] + cfg.final_rest_s + w
    tt = np.arange(0.0, t_end + dt_s, dt_s)
    vt = np.interp(tt, np.array(t_knots), np.array(v_knots), left=0.0, right=0.0)
    # a raised-cosine window keeps the distance travelled by every time (no drift between schedule and
    # position) and, having compact support, keeps standstills exactly still
    k = _hann_kernel(w / dt_s)
    vt = _convolve_valid(np.pad(vt, len(k) // 2, mode="constant"), k)
    return np.maximum(vt, 0.0)


# ---------------------------------------------------------------- the motion


class _PathMotion:
    """Analytic evaluator: path spline ``P(q)`` and progress ``q(t)`` (with ``dq/dt`` a cubic B-spline)."""

    def __init__(
        self,
        path: _UniformBSpline,
        qdot: _UniformBSpline,
        t0_s: float,
        q_end: float,
        cfg: SpeedProfileConfig,
        height_fn: HeightFn | None,
    ):
        self.path, self.qdot, self.t0_s, self.q_end, self.cfg, self.height_fn = path, qdot, t0_s, q_end, cfg, height_fn

    def __call__(self, t_s: np.ndarray) -> VehicleMotion:
        t_s = np.asarray(t_s, np.float64).reshape(-1)
        tau = np.clip(t_s - self.t0_s, self.qdot.x0, self.qdot.x_end)
        q = np.clip(self.qdot.integral(tau)[:, 0], 0.0, self.q_end)
        q1 = self.qdot.eval(tau, 0)[:, 0]
        q2 = self.qdot.eval(tau, 1)[:, 0]
        q3 = self.qdot.eval(tau, 2)[:, 0]
        P = self.path.eval(q, 0)
        P1, P2, P3 = self.path.eval(q, 1), self.path.eval(q, 2), self.path.eval(q, 3)

        def dot(a, b):
            return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]

        def cross(a, b):
            return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

        g = np.sqrt(dot(P1, P1))
        g1 = dot(P1, P2) / g
        g2 = (dot(P2, P2) + dot(P1, P3)) / g - dot(P1, P2) ** 2 / g**3
        c = cross(P1, P2) / g**2  # curvature times |P'|: yaw' w.r.t. q
        c1 = cross(P1, P3) / g**2 - 2 * cross(P1, P2) * dot(P1, P2) / g**4

        vel_xy = P1 * q1[:, None]
        acc_xy = P2 * (q1**2)[:, None] + P1 * q2[:, None]
        yaw = np.arctan2(P1[:, 1], P1[:, 0])
        yaw_rate = c * q1
        a_long = g1 * q1**2 + g * q2
        a_long_rate = g2 * q1**3 + 3 * g1 * q1 * q2 + g * q3
        a_lat = g * c * q1**2
        a_lat_rate = (g1 * c + g * c1) * q1**3 + 2 * g * c * q1 * q2

        pitch = -self.cfg.pitch_per_accel_rad_per_mps2 * a_long
        pitch_rate = -self.cfg.pitch_per_accel_rad_per_mps2 * a_long_rate
        roll = self.cfg.roll_per_accel_rad_per_mps2 * a_lat
        roll_rate = self.cfg.roll_per_accel_rad_per_mps2 * a_lat_rate

        n = len(t_s)
        pos, vel, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        pos[:, :2], vel[:, :2], acc[:, :2] = P, vel_xy, acc_xy
        if self.height_fn is not None:
            z, grad, hess = _height_derivatives(self.height_fn, P[:, 0], P[:, 1])
            pos[:, 2] = z
            vel[:, 2] = dot(grad, vel_xy)
            hv = np.einsum("nij,nj->ni", hess, vel_xy)
            acc[:, 2] = dot(vel_xy, hv) + dot(grad, acc_xy)
            fwd = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
            left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
            s_fwd, s_left = dot(grad, fwd), dot(grad, left)
            # d/dt of the slopes: Hessian along the velocity, plus the turning of the axes
            ds_fwd = dot(hv, fwd) + yaw_rate * dot(grad, left)
            ds_left = dot(hv, left) - yaw_rate * dot(grad, fwd)
            pitch = pitch - np.arctan(s_fwd)
            pitch_rate = pitch_rate - ds_fwd / (1 + s_fwd**2)
            roll = roll + np.arctan(s_left)
            roll_rate = roll_rate + ds_left / (1 + s_left**2)
        rpy = np.stack([roll, pitch, wrap_angle_rad(yaw)], axis=1)
        omega = body_rates_from_rpy_rates(rpy, np.stack([roll_rate, pitch_rate, yaw_rate], axis=1))
        return VehicleMotion(t_s, pos, vel, acc, rpy, omega, evaluator=self)


def _height_derivatives(fn: HeightFn, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height, gradient (N, 2) and Hessian (N, 2, 2) of ``fn`` by central differences."""
    h = _HEIGHT_STEP_M

    def f(dx: float, dy: float) -> np.ndarray:
        return np.asarray(fn(x + dx, y + dy), np.float64).reshape(-1)

    z = f(0, 0)
    fxp, fxm, fyp, fym = f(h, 0), f(-h, 0), f(0, h), f(0, -h)
    grad = np.stack([(fxp - fxm) / (2 * h), (fyp - fym) / (2 * h)], axis=1)
    hxx = (fxp - 2 * z + fxm) / h**2
    hyy = (fyp - 2 * z + fym) / h**2
    hxy = (f(h, h) - f(h, -h) - f(-h, h) + f(-h, -h)) / (4 * h**2)
    hess = np.stack([np.stack([hxx, hxy], -1), np.stack([hxy, hyy], -1)], axis=1)
    return z, grad, hess


def body_rates_from_rpy_rates(rpy_rad: np.ndarray, rpy_rate_radps: np.ndarray) -> np.ndarray:
    """Body-frame angular velocity of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` from the angle rates, shape (N, 3)."""
    roll, pitch = rpy_rad[:, 0], rpy_rad[:, 1]
    dr, dp, dy = rpy_rate_radps.T
    return np.stack(
        [
            dr - dy * np.sin(pitch),
            dp * np.cos(roll) + dy * np.cos(pitch) * np.sin(roll),
            -dp * np.sin(roll) + dy * np.cos(pitch) * np.cos(roll),
        ],
        axis=1,
    )


def motion_along_path(
    path_xy_m: np.ndarray,
    cfg: SpeedProfileConfig | None = None,
    rng: np.random.Generator | None = None,
    rate_hz: float = 100.0,
    t0_s: float = 0.0,
    stops_m: Sequence[float] = (),
    height_fn: HeightFn | None = None,
) -> VehicleMotion:
    """Drives along a polyline: smooth path, speed profile with turns and stops, suspension roll and pitch.

    Args:
        path_xy_m: the route in the world frame (x east, y north), shape (M, 2), M >= 2, at least ~20 m long.
        cfg: speed profile and smoothing; defaults when None.
        rng: random stops and speed modulation; ``np.random.default_rng(0)`` when None.
        rate_hz: sampling rate of the returned motion (its :meth:`VehicleMotion.at` evaluates any other time).
        t0_s: time of the first sample.
        stops_m: extra stops at these distances along the path (e.g. intersections), metres.
        height_fn: terrain height ``z = height_fn(x_m, y_m)`` (vectorised, smooth), or None for z = 0.

    Returns:
        The motion from ``t0_s`` (at rest) to the end of the path (at rest).

    Raises:
        ValueError: for a malformed or too short path, or a non-positive rate.
    """
    cfg = cfg or SpeedProfileConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    path = np.asarray(path_xy_m, np.float64)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2:
        raise ValueError(f"motion_along_path: path_xy_m must have shape (M, 2) with M >= 2, got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError("motion_along_path: path_xy_m has non-finite values")
    if rate_hz <= 0:
        raise ValueError(f"motion_along_path: rate_hz must be positive, got {rate_hz}")
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    if length < 20.0:
        raise ValueError(f"motion_along_path: path is {length:.1f} m long, at least 20 m needed")

    pts, ds = _resample_polyline(path, 1.0)
    pts = _smooth_odd(pts, cfg.path_smoothing_m / ds)
    spline = _UniformBSpline(_padded_ctrl(pts, 2), 0.0, ds, degree=5)  # C4: continuous jerk
    q_end = spline.x_end

    # speed limit along the path (in dq/dt units)
    dq = 0.5
    q_grid = np.linspace(0.0, q_end, max(int(q_end / dq), 2) + 1)
    P1, P2 = spline.eval(q_grid, 1), spline.eval(q_grid, 2)
    g = np.linalg.norm(P1, axis=1)
    kappa = np.abs(P1[:, 0] * P2[:, 1] - P1[:, 1] * P2[:, 0]) / g**3
    # the sharpest curvature within 10 m: slow before a turn, accelerate after it (survives the time smoothing)
    kappa = -_min_filter(-kappa, int(round(10.0 / (q_grid[1] - q_grid[0]))))
    n_mod = int(q_end / cfg.speed_variation_length_m) + 3
    mod_ctrl = rng.normal(0.0, cfg.speed_variation, n_mod)
    mod = np.interp(q_grid, np.linspace(0.0, q_end, n_mod), mod_ctrl)
    cruise = np.clip(cfg.cruise_speed_mps * (1 + mod), 0.3 * cfg.cruise_speed_mps, 0.97 * cfg.max_speed_mps)
    v_turn = np.sqrt(0.9 * cfg.max_lateral_accel_mps2 / np.maximum(kappa, 1e-9))
    vlim = np.minimum(cruise, v_turn) / g

    stops: list[tuple[float, float]] = [(float(s), float(rng.uniform(cfg.stop_min_s, cfg.stop_max_s))) for s in stops_m]
    if cfg.stop_spacing_m > 0:
        s = float(rng.exponential(cfg.stop_spacing_m))
        while s < q_end - 30.0:
            if s > 30.0:
                stops.append((s, float(rng.uniform(cfg.stop_min_s, cfg.stop_max_s))))
            s += float(rng.exponential(cfg.stop_spacing_m))
    stops = [(s, d) for s, d in stops if 0.0 < s < q_end]

    dt_ctrl = 0.1
    v_t = _speed_profile(q_grid, vlim, sorted(stops), cfg, dt_ctrl)
    ctrl = np.concatenate([[0.0, 0.0], v_t, [0.0, 0.0]])
    qdot = _UniformBSpline(ctrl, -dt_ctrl, dt_ctrl)  # domain [-dt, (len(v_t)) dt]
    # scale to arrive exactly at the end of the path (the smoothing keeps distance up to rounding), within the cap
    dist = float(qdot.integral(np.array([qdot.x_end]))[0, 0])
    scale = q_end / dist
    v_peak = float(np.max(qdot.eval(np.linspace(qdot.x0, qdot.x_end, 20 * len(ctrl)))[:, 0] * np.max(g)))
    scale = min(scale, cfg.max_speed_mps / max(v_peak, 1e-9))
    qdot = _UniformBSpline(ctrl * scale, -dt_ctrl, dt_ctrl)
    evaluator = _PathMotion(spline, qdot, t0_s + dt_ctrl, q_end, cfg, height_fn)
    duration = qdot.x_end - qdot.x0
    t = t0_s + np.arange(int(math.floor(duration * rate_hz)) + 1) / rate_hz
    return evaluator(t)
