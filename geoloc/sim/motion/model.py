"""The motion's data: :class:`VehicleMotion` (ground truth sampled at increasing times, with its exact evaluator)
and :class:`SpeedProfileConfig` (how the vehicle drives along a path)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from geoloc.geometry import make_T, rpy_to_R, wrap_angle_rad
from geoloc.types import PoseSeries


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
