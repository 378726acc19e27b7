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

Modules:

- :mod:`~geoloc.sim.motion.model`: :class:`VehicleMotion` and :class:`SpeedProfileConfig`;
- :mod:`~geoloc.sim.motion.splines`: uniform B-splines, smoothing kernels, arc-length resampling;
- :mod:`~geoloc.sim.motion.path`: the speed profile, the analytic evaluator, :func:`motion_along_path` and
  :func:`body_rates_from_rpy_rates`;
- :mod:`~geoloc.sim.motion.synthetic`: :func:`random_path` and :func:`random_drive_motion`.
"""

from geoloc.sim.motion.model import SpeedProfileConfig, VehicleMotion
from geoloc.sim.motion.path import HeightFn, body_rates_from_rpy_rates, motion_along_path
from geoloc.sim.motion.synthetic import random_drive_motion, random_path

__all__ = [
    "VehicleMotion",
    "SpeedProfileConfig",
    "motion_along_path",
    "random_path",
    "random_drive_motion",
    "body_rates_from_rpy_rates",
    "HeightFn",
]
