"""Weak constraints for what planar measurements do not observe, and the optional non-holonomic constraint.

Documented choice (docs/estimators.md):

- Height: a ``GPSFactor`` at every epoch whose noise is loose in x and y and ``z_sigma_m`` in z, anchored at the
  initial height. It bounds the vertical channel, which the IMU alone lets drift quadratically, while leaving
  metres of real slope to the IMU.
- Roll and pitch: an ``AttitudeFactorPose3`` at every epoch (body z axis near world up, 2-D error in rad). Gravity
  already makes them observable; the prior only bounds them when the vehicle is at rest or the IMU is poor.
- Non-holonomic (default on), two forms:

  - ``chord`` (default): a ``BetweenFactorPose3`` between consecutive poses whose information lies only across
    the chord that bisects their relative rotation (the path of constant curvature), in the poses' own frames.
    Nothing is frozen in the world, so a heading error of the prediction costs nothing (on the KITTI logs with a
    fix every 10 s the prediction's heading is degrees off, and the velocity form then pulls the track sideways).
  - ``velocity``: a ``PriorFactorVector`` of zero on the world velocity with information only along the body's
    lateral and vertical axes of the predicted pose (frozen when the factor is made, since no built-in factor
    couples a Pose3 and a velocity this way). Batch smoothing refreezes the directions around its solution.
"""

from __future__ import annotations

from functools import lru_cache

import gtsam
import numpy as np

from factors.config import ConstraintConfig
from factors.noise import diagonal_sigmas

__all__ = ["height_prior", "attitude_prior", "nonholonomic_prior", "nonholonomic_chord", "LOOSE_SIGMA"]

#: sigma of the unconstrained directions (m for positions, m/s for velocities)
LOOSE_SIGMA = 1e3


_UP = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))


@lru_cache(maxsize=32)
def _diagonal(sigmas: tuple[float, ...]) -> gtsam.noiseModel.Diagonal:
    """One noise model per sigmas, shared by the factors of every epoch (GTSAM's models are immutable)."""
    return diagonal_sigmas(sigmas)


def height_prior(key: int, z_ref_m: float, cfg: ConstraintConfig) -> gtsam.GPSFactor | None:
    """Height near ``z_ref_m`` (sigma ``cfg.z_sigma_m``), or None when disabled."""
    if cfg.z_sigma_m <= 0:
        return None
    model = _diagonal((LOOSE_SIGMA, LOOSE_SIGMA, float(cfg.z_sigma_m)))
    return gtsam.GPSFactor(key, np.array([0.0, 0.0, z_ref_m]), model)


def attitude_prior(key: int, cfg: ConstraintConfig) -> gtsam.AttitudeFactorPose3 | None:
    """Body z axis near world up (sigma ``cfg.roll_pitch_sigma_rad``), or None when disabled."""
    if cfg.roll_pitch_sigma_rad <= 0:
        return None
    return gtsam.AttitudeFactorPose3(key, _UP, _diagonal((float(cfg.roll_pitch_sigma_rad),) * 2), _UP)


def nonholonomic_prior(velocity_key: int, R_world_body: np.ndarray, cfg: ConstraintConfig) -> gtsam.PriorFactorVector:
    """No sideways or vertical body velocity, along the axes of ``R_world_body`` (shape (3, 3))."""
    lateral, vertical = R_world_body[:, 1], R_world_body[:, 2]
    info = (
        np.outer(lateral, lateral) / cfg.lateral_sigma_mps**2
        + np.outer(vertical, vertical) / cfg.vertical_sigma_mps**2
        + np.eye(3) / LOOSE_SIGMA**2
    )
    return gtsam.PriorFactorVector(velocity_key, np.zeros(3), gtsam.noiseModel.Gaussian.Information(info))


def nonholonomic_chord(
    key_prev: int, key: int, R_prev_cur: np.ndarray, chord_m: float, dt_s: float, cfg: ConstraintConfig
) -> gtsam.BetweenFactorPose3:
    """No sideways or vertical motion between two poses, in their own frames (no world direction is frozen).

    A vehicle on an arc of constant curvature moves along the chord that bisects its relative rotation: in the
    frame of the earlier pose, the translation to the later one is ``chord_m * H @ e_x`` with ``H`` the half of
    ``R_prev_cur``. The factor is a ``BetweenFactorPose3`` on that relative pose whose information is only across
    the chord (sideways ``lateral_sigma_mps``, vertical ``vertical_sigma_mps``, each times ``dt_s``, or with
    ``correlation_s`` set times ``sqrt(2 * correlation_s * dt_s)``); along it and in rotation it is loose (the
    IMU factor decides those).

    With ``correlation_s``, the square root, not ``dt_s`` itself: a vehicle's violations last (the body pitches
    for the seconds it brakes, slips sideways through a bend), so successive chords are not independent. For
    ``dt_s`` well under the correlation time, ``n = 2 * correlation_s / dt_s`` chords share one violation of
    displacement ``sigma * dt_s`` each, and stating them as independent needs each variance times ``n``; for
    ``dt_s`` well over it the displacement is a random walk of variance ``2 * sigma**2 * correlation_s * dt_s``.
    Both give the formula, so the constraint carries the same information per second at 1 Hz or 10 Hz epochs.

    Args:
        key_prev, key: the two Pose3 keys (``T_world_body`` at k-1 and k).
        R_prev_cur: relative rotation from the IMU, body k-1 to body k, shape (3, 3).
        chord_m: predicted distance travelled (only sets the loose along-chord value).
        dt_s: time between the poses.
    """
    R_rel = gtsam.Rot3(R_prev_cur)
    H = gtsam.Rot3.Expmap(0.5 * gtsam.Rot3.Logmap(R_rel)).matrix()
    measured = gtsam.Pose3(R_rel, chord_m * H[:, 0])
    # the error's translation is R_rel^T (t - t_measured); there the chord's axes are H^T e_i
    axes = H.T
    dt_s = max(dt_s, 0.0)
    root_s = dt_s if cfg.correlation_s is None else np.sqrt(2.0 * cfg.correlation_s * dt_s)
    sigma_lateral_m = max(cfg.lateral_sigma_mps * root_s, 1e-4)
    sigma_vertical_m = max(cfg.vertical_sigma_mps * root_s, 1e-4)
    info = np.eye(6) / LOOSE_SIGMA**2
    info[3:, 3:] += (
        np.outer(axes[:, 1], axes[:, 1]) / sigma_lateral_m**2 + np.outer(axes[:, 2], axes[:, 2]) / sigma_vertical_m**2
    )
    return gtsam.BetweenFactorPose3(key_prev, key, measured, gtsam.noiseModel.Gaussian.Information(info))
