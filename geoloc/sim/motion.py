"""Vehicle motion: smooth, kinematically exact trajectories along a path, the ground truth every sensor is made from.

A motion is built in two analytic layers, so that every derivative is exact for the representation (no finite
differences of samples), and integrating the noise-free IMU made from it reproduces it:

1. The path: the input polyline is resampled by arc length, smoothed by a Gaussian of ``path_smoothing_m``
   (end points kept), and represented as a uniform cubic B-spline ``P(q)`` (C2: continuous curvature), with
   ``q`` close to arc length (``|dP/dq|`` is about 1).
2. The progress ``q(t)``: a speed profile along the path (cruise speed with a smooth random modulation, at most
   ``max_speed_mps``, slower in turns so that the lateral acceleration stays below ``max_lateral_accel_mps2``,
   stops with dwell times, acceleration and deceleration limits), turned into a function of time, smoothed in
   time (``accel_smoothing_s``) and represented as a non-negative uniform cubic B-spline ``dq/dt``; ``q(t)`` is
   its exact integral.

Position, velocity and acceleration follow by the chain rule (``v = P' q'``, ``a = P'' q'^2 + P' q''``), yaw is the
heading of ``P'`` (no side slip), and the body's small roll and pitch come from a documented suspension model::

    pitch = -pitch_per_accel * a_long  (+ road grade)    braking (a_long < 0) dips the nose: pitch > 0 is nose down
    roll  =  roll_per_accel  * a_lat   (+ road cross slope)    a left turn (a_lat > 0) leans the body outwards

with ``R_world_body = Rz(yaw) Ry(pitch) Rx(roll)`` (:func:`geoloc.geometry.rpy_to_R`). Their rates come
analytically from the jerk. Height is ``z = 0`` or an optional ``height_fn(x, y)``; its gradient and Hessian are
taken by central differences of that function (step ``_HEIGHT_STEP_M``), accurate to ~1e-8 for smooth terrain.

The resulting :class:`VehicleMotion` keeps the analytic evaluator, so :meth:`VehicleMotion.at` evaluates the
motion exactly at any time (e.g. 10 Hz camera frames and 100 Hz IMU from the same motion).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from geoloc.geometry import make_T, rpy_to_R, wrap_angle_rad
from geoloc.sim.town import polyline_lengths_m
from geoloc.types import PoseSeries

__all__ = [
    "VehicleMotion",
    "SpeedProfileConfig",
    "motion_along_path",
    "random_path",
    "random_drive_motion",
    "body_rates_from_rpy_rates",
]

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
_HEIGHT_STEP_M = 0.05


# ---------------------------------------------------------------- data


@dataclass(frozen=True, eq=False)
class VehicleMotion:
    """Ground-truth motion of the body frame, sampled at increasing times.

    Attributes:
        t_s: shape (N,), seconds, strictly increasing.
        position_world_m: body origin in the world frame, shape (N, 3).
        velocity_world_mps: its time derivative, shape (N, 3).
        accel_world_mps2: its second time derivative (no gravity), shape (N, 3).
        rpy_rad: (roll, pitch, yaw) of ``R_world_body = Rz(yaw) Ry(pitch) Rx(roll)``, shape (N, 3); yaw wrapped
            to [-pi, pi).
        angular_velocity_body_radps: angular velocity of body w.r.t. world, in the body frame, shape (N, 3).
        evaluator: exact evaluator of the underlying continuous motion (used by :meth:`at`), or None, in which
            case :meth:`at` interpolates between samples.
    """

    t_s: np.ndarray
    position_world_m: np.ndarray
    velocity_world_mps: np.ndarray
    accel_world_mps2: np.ndarray
    rpy_rad: np.ndarray
    angular_velocity_body_radps: np.ndarray
    evaluator: Callable[[np.ndarray], VehicleMotion] | None = field(default=None, repr=False)

    def __post_init__(self):
        t = np.array(self.t_s, dtype=np.float64).reshape(-1)
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"VehicleMotion.t_s: not strictly increasing at sample {i + 1}")
        t.setflags(write=False)
        object.__setattr__(self, "t_s", t)
        for name in ("position_world_m", "velocity_world_mps", "accel_world_mps2", "rpy_rad"):
            self._freeze(name, len(t))
        self._freeze("angular_velocity_body_radps", len(t))

    def _freeze(self, name: str, n: int) -> None:
        arr = np.array(getattr(self, name), dtype=np.float64)
        if arr.shape != (n, 3):
            raise ValueError(f"VehicleMotion.{name}: expected shape ({n}, 3), got {arr.shape}")
        arr.setflags(write=False)
        object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0

    @property
    def speed_mps(self) -> np.ndarray:
        """Speed (norm of the world velocity), shape (N,)."""
        return np.linalg.norm(self.velocity_world_mps, axis=1)

    @property
    def R_world_body(self) -> np.ndarray:
        """Rotations, shape (N, 3, 3)."""
        return rpy_to_R(self.rpy_rad[:, 0], self.rpy_rad[:, 1], self.rpy_rad[:, 2])

    @property
    def T_world_body(self) -> np.ndarray:
        """Poses, shape (N, 4, 4)."""
        return make_T(self.R_world_body, self.position_world_m)

    def poses(self) -> PoseSeries:
        """The poses ``T_world_body`` as a :class:`~geoloc.types.PoseSeries`."""
        return PoseSeries(self.t_s, self.T_world_body)

    def at(self, t_s: np.ndarray | Sequence[float]) -> VehicleMotion:
        """The motion at other times, exactly when an evaluator is attached, else interpolated.

        Interpolation (no evaluator): cubic Hermite for position (from position and velocity), linear for
        velocity, acceleration, angular velocity and the (unwrapped) angles.

        Args:
            t_s: times inside [t_s[0], t_s[-1]], shape (K,), strictly increasing.

        Raises:
            ValueError: for times outside the motion's span.
        """
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        tol = 1e-9
        if len(t) and (t.min() < self.t_s[0] - tol or t.max() > self.t_s[-1] + tol):
            raise ValueError(
                f"VehicleMotion.at: times [{t.min():.3f}, {t.max():.3f}] s outside the motion's span "
                f"[{self.t_s[0]:.3f}, {self.t_s[-1]:.3f}] s"
            )
        if self.evaluator is not None:
            return self.evaluator(t)
        return self._interpolate(np.clip(t, self.t_s[0], self.t_s[-1]))

    resample = at

    def _interpolate(self, t: np.ndarray) -> VehicleMotion:
        i = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, max(len(self.t_s) - 2, 0))
        h = self.t_s[i + 1] - self.t_s[i]
        u = ((t - self.t_s[i]) / h)[:, None]
        p0, p1 = self.position_world_m[i], self.position_world_m[i + 1]
        v0, v1 = self.velocity_world_mps[i] * h[:, None], self.velocity_world_mps[i + 1] * h[:, None]
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
        pos = h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1

        def lerp(a: np.ndarray) -> np.ndarray:
            return a[i] * (1 - u) + a[i + 1] * u

        rpy = self.rpy_rad.copy()
        rpy[:, 2] = np.unwrap(rpy[:, 2])
        rpy_t = lerp(rpy)
        rpy_t[:, 2] = wrap_angle_rad(rpy_t[:, 2])
        return VehicleMotion(
            t,
            pos,
            lerp(self.velocity_world_mps),
            lerp(self.accel_world_mps2),
            rpy_t,
            lerp(self.angular_velocity_body_radps),
        )

    def angular_accel_body_radps2(self) -> np.ndarray:
        """Angular acceleration in the body frame, shape (N, 3).

        Central differences (step 1 ms) of the exact evaluator when attached, else of the samples.
        """
        if self.evaluator is None or len(self.t_s) < 2:
            if len(self.t_s) < 2:
                return np.zeros_like(self.angular_velocity_body_radps)
            return np.gradient(self.angular_velocity_body_radps, self.t_s, axis=0)
        d = 1e-3
        lo = np.clip(self.t_s - d, self.t_s[0], self.t_s[-1])
        hi = np.clip(self.t_s + d, self.t_s[0], self.t_s[-1])
        w_lo = self.evaluator(lo).angular_velocity_body_radps
        w_hi = self.evaluator(hi).angular_velocity_body_radps
        return (w_hi - w_lo) / (hi - lo)[:, None]


@dataclass(frozen=True)
class SpeedProfileConfig:
    """How the vehicle drives along a path.

    Attributes:
        max_speed_mps: hard speed cap (the profile never exceeds it).
        cruise_speed_mps: speed on straight road before the random modulation.
        speed_variation: relative amplitude (1 sigma) of a smooth random modulation of the cruise speed.
        speed_variation_length_m: correlation length of that modulation along the path.
        max_lateral_accel_mps2: lateral acceleration limit in turns.
        max_accel_mps2: longitudinal acceleration limit.
        max_decel_mps2: longitudinal deceleration limit (positive number).
        stop_spacing_m: mean distance between random stops (exponential spacing); 0 disables random stops.
        stop_min_s: shortest dwell at a stop.
        stop_max_s: longest dwell at a stop.
        initial_rest_s: standing still at the start.
        final_rest_s: standing still at the end.
        accel_smoothing_s: half-width of the raised-cosine window that smooths the speed over time (the
            acceleration is smooth); standstills keep their configured durations.
        path_smoothing_m: Gaussian smoothing (sigma) of the polyline along its length (rounds corners).
        pitch_per_accel_rad_per_mps2: suspension pitch per longitudinal acceleration (``pitch = -k a_long``).
        roll_per_accel_rad_per_mps2: suspension roll per lateral acceleration (``roll = k a_lat``).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "max_speed_mps": ">0",
        "cruise_speed_mps": ">0",
        "speed_variation": ">=0",
        "speed_variation_length_m": ">0",
        "max_lateral_accel_mps2": ">0",
        "max_accel_mps2": ">0",
        "max_decel_mps2": ">0",
        "stop_spacing_m": ">=0",
        "stop_min_s": ">=0",
        "stop_max_s": ">=0",
        "initial_rest_s": ">=0",
        "final_rest_s": ">=0",
        "accel_smoothing_s": ">=0",
        "path_smoothing_m": ">=0",
    }

    max_speed_mps: float = 15.0
    cruise_speed_mps: float = 12.0
    speed_variation: float = 0.15
    speed_variation_length_m: float = 300.0
    max_lateral_accel_mps2: float = 2.0
    max_accel_mps2: float = 1.5
    max_decel_mps2: float = 2.5
    stop_spacing_m: float = 600.0
    stop_min_s: float = 2.0
    stop_max_s: float = 8.0
    initial_rest_s: float = 2.0
    final_rest_s: float = 2.0
    accel_smoothing_s: float = 1.5
    path_smoothing_m: float = 3.0
    pitch_per_accel_rad_per_mps2: float = 0.005
    roll_per_accel_rad_per_mps2: float = 0.008


# ---------------------------------------------------------------- splines


class _UniformBSpline:
    """Uniform B-spline ``f(x)`` of degree ``p`` over [x0, x0 + (K - p) h] with control points of shape (K, D).

    Control point ``k`` weighs the cardinal B-spline ``N_p((x - x0) / h + p - k)``, with
    ``N_p(y) = 1/p! sum_j (-1)^j C(p+1, j) (y - j)_+^p``; derivatives and the integral follow term by term.
    """

    def __init__(self, ctrl: np.ndarray, x0: float, h: float, degree: int = 3):
        self.ctrl = np.asarray(ctrl, np.float64)
        if self.ctrl.ndim == 1:
            self.ctrl = self.ctrl[:, None]
        self.p = int(degree)
        if len(self.ctrl) < self.p + 1:
            raise ValueError(f"a degree-{self.p} B-spline needs at least {self.p + 1} control points")
        self.x0, self.h = float(x0), float(h)
        self.n_seg = len(self.ctrl) - self.p
        j = np.arange(self.p + 2)
        self._coef = (-1.0) ** j * np.array([math.comb(self.p + 1, int(i)) for i in j])
        # 1 - Phi(p - k) for the control points whose support starts before x0 (Phi: integral of N_p)
        k = np.arange(len(self.ctrl))
        self._before = self._cardinal(np.maximum(self.p - k, 0).astype(np.float64)[:, None], -1)[:, 0]
        full = self.ctrl * (1.0 - self._before)[:, None]
        self._cum_full = np.vstack([np.zeros((1, self.ctrl.shape[1])), np.cumsum(full, axis=0)])

    @property
    def x_end(self) -> float:
        return self.x0 + self.n_seg * self.h

    def _cardinal(self, y: np.ndarray, order: int) -> np.ndarray:
        """``d^order N_p / dy^order`` at ``y`` (order -1: the integral from -inf)."""
        e = self.p - order
        out = np.zeros_like(y)
        for j, c in enumerate(self._coef):
            out += c * np.maximum(y - j, 0.0) ** e
        return out / math.factorial(e)

    def _locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = (np.asarray(x, np.float64) - self.x0) / self.h
        i = np.clip(np.floor(r).astype(np.int64), 0, self.n_seg - 1)
        return i, r - i

    def eval(self, x: np.ndarray, order: int = 0) -> np.ndarray:
        """Value (order 0) or derivative of order 1..p at ``x``, shape (len(x), D)."""
        if not 0 <= order <= self.p:
            raise ValueError(f"derivative order {order} not supported by a degree-{self.p} spline")
        i, u = self._locate(x)
        m = np.arange(self.p + 1)
        w = self._cardinal(u[:, None] + self.p - m[None, :], order)  # (n, p+1)
        out = np.einsum("nm,nmd->nd", w, self.ctrl[i[:, None] + m[None, :]])
        return out / self.h**order

    def integral(self, x: np.ndarray) -> np.ndarray:
        """``int_{x0}^{x} f``, exact, shape (len(x), D)."""
        i, u = self._locate(x)
        m = np.arange(self.p + 1)
        idx = i[:, None] + m[None, :]
        w = self._cardinal(u[:, None] + self.p - m[None, :], -1) - self._before[idx]
        return self.h * (self._cum_full[i] + np.einsum("nm,nmd->nd", w, self.ctrl[idx]))


def _padded_ctrl(points: np.ndarray, n_pad: int) -> np.ndarray:
    """Control points extended by linear extrapolation (an odd-degree spline then starts and ends on the ends)."""
    k = np.arange(n_pad, 0, -1)[:, None]
    d0, d1 = points[1] - points[0], points[-1] - points[-2]
    return np.vstack([points[0] - k * d0, points, points[-1] + k[::-1] * d1])


def _gaussian_kernel(sigma_samples: float) -> np.ndarray:
    if sigma_samples <= 0:
        return np.ones(1)
    r = int(math.ceil(3 * sigma_samples))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_samples) ** 2)
    return k / k.sum()


def _hann_kernel(half_width_samples: float) -> np.ndarray:
    r = int(math.ceil(half_width_samples))
    if r <= 0:
        return np.ones(1)
    k = 0.5 + 0.5 * np.cos(np.pi * np.arange(-r, r + 1) / (r + 1))
    return k / k.sum()


def _convolve_valid(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``np.convolve(x, k, mode="valid")`` along axis 0, summed tap by tap in a fixed order.

    np.convolve sums through BLAS's ``ddot``, whose summation order depends on the CPU's kernel; this gives the
    same bits on every CPU (docs/CONVENTIONS.md, "Reproducible across machines").
    """
    n = len(x) - len(k) + 1
    out = np.zeros((n,) + x.shape[1:])
    for j, kj in enumerate(k[::-1]):
        out += kj * x[j : j + n]
    return out


def _smooth_odd(x: np.ndarray, sigma_samples: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with point reflection at the ends (keeps end points and end slopes)."""
    k = _gaussian_kernel(sigma_samples)
    r = len(k) // 2
    if r == 0 or len(x) < 2:
        return x.copy()
    r = min(r, len(x) - 1)
    k = _gaussian_kernel(min(sigma_samples, r / 3))
    r = len(k) // 2
    pre = 2 * x[0] - x[r:0:-1]
    post = 2 * x[-1] - x[-2 : -r - 2 : -1]
    xp = np.concatenate([pre, x, post])
    return _convolve_valid(xp, k)


def _resample_polyline(path_xy_m: np.ndarray, ds_m: float) -> tuple[np.ndarray, float]:
    """Points at equal arc-length spacing (about ``ds_m``) and that spacing."""
    seg = np.linalg.norm(np.diff(path_xy_m, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    p = path_xy_m[keep]
    s = polyline_lengths_m(p)
    n = max(int(math.ceil(s[-1] / ds_m)), 3)
    s_new = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(s_new, s, p[:, 0]), np.interp(s_new, s, p[:, 1])], axis=1), float(s[-1] / n)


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
