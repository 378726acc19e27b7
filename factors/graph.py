"""The factor graph shared by online iSAM2 and batch smoothing.

States at epoch k: ``X(k)`` (Pose3, ``T_world_body``), ``V(k)`` (world velocity, m/s), ``B(k)`` (IMU bias).
Factors:

- epoch 0: priors on pose (x, y, yaw from ``InitialState``; z, roll, pitch from config), velocity and bias;
- between k-1 and k: ``CombinedImuFactor`` (preintegrated IMU, bias random walk inside);
- at k: the measurement factor (:mod:`factors.registration`) when there is one, the weak height and attitude
  priors and the optional non-holonomic constraint (:mod:`factors.constraints`; by default a chord factor
  between k-1 and k);
- between an earlier epoch j and k: a relative motion (lidar odometry) as a ``BetweenFactorPose3`` on ``X(j)``,
  ``X(k)`` (its covariance over Pose3's tangent, as GTSAM's).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from factors.config import GraphConfig
from factors.constraints import attitude_prior, height_prior, nonholonomic_chord, nonholonomic_prior
from factors.imu import preintegration_params
from factors.noise import diagonal_sigmas, pose_information_xy_yaw, robustify, xy_yaw_cov_of_pose_cov
from factors.registration import pose_measurement_factor
from geoloc.estimation.interface import InitialState, StateEstimate
from geoloc.types import PoseMeasurement, RelativeMotion

__all__ = ["NavEstimate", "GraphBuilder", "insert_state", "state_from_values", "X", "V", "B"]


@dataclass(frozen=True, eq=False)
class NavEstimate:
    """A full navigation state of the graph.

    Attributes:
        t_s: time, seconds.
        pose_world_body: ``T_world_body`` as gtsam.Pose3.
        velocity_world_mps: shape (3,).
        bias: gtsam.imuBias.ConstantBias.
    """

    t_s: float
    pose_world_body: gtsam.Pose3
    velocity_world_mps: np.ndarray
    bias: gtsam.imuBias.ConstantBias

    def predict(self, pim, t_s: float) -> NavEstimate:
        """Propagates through a preintegrated measurement (``NavState.predict``) to ``t_s``; the bias is kept."""
        nav = pim.predict(gtsam.NavState(self.pose_world_body, self.velocity_world_mps), self.bias)
        return NavEstimate(t_s, nav.pose(), np.asarray(nav.velocity()), self.bias)

    def to_state(self, cov_pose: np.ndarray | None, fallback_cov_xy_yaw: np.ndarray | None = None) -> StateEstimate:
        """As the interface's StateEstimate; ``cov_pose`` is the Pose3 tangent covariance (6, 6) or None."""
        T = self.pose_world_body.matrix()
        if cov_pose is not None:
            cov = xy_yaw_cov_of_pose_cov(cov_pose, T[:3, :3])
        elif fallback_cov_xy_yaw is not None:
            cov = np.asarray(fallback_cov_xy_yaw)
        else:
            cov = np.full((3, 3), np.nan)
        return StateEstimate(self.t_s, T, cov, np.asarray(self.velocity_world_mps, np.float64).copy())


class GraphBuilder:
    """Makes the factors of each epoch from config (no solver state; see the module docstring for the graph).

    Args:
        cfg: the graph config.
        T_body_imu: the IMU's pose in the body frame, shape (4, 4), or None for identity.
    """

    def __init__(self, cfg: GraphConfig, T_body_imu: np.ndarray | None = None):
        if cfg.constraints.nonholonomic_form not in ("chord", "velocity"):
            raise ValueError(
                f"constraints.nonholonomic_form={cfg.constraints.nonholonomic_form!r}: expected 'chord' or 'velocity'"
            )
        self.cfg = cfg
        self._plain_measurement = replace(cfg.measurement, robust="none")
        self.params = preintegration_params(cfg.imu, T_body_imu)
        self.z_ref_m = 0.0

    def new_pim(self, bias: gtsam.imuBias.ConstantBias) -> gtsam.PreintegratedCombinedMeasurements:
        """An empty preintegration around ``bias``."""
        return gtsam.PreintegratedCombinedMeasurements(self.params, bias)

    def initial(
        self, t0_s: float, initial: InitialState
    ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, NavEstimate]:
        """Priors and values of epoch 0 (the height reference of the weak height prior is the initial height)."""
        T0 = np.asarray(initial.T_world_body, np.float64)
        self.z_ref_m = float(T0[2, 3])
        pose = gtsam.Pose3(T0)
        pcfg = self.cfg.prior
        info = pose_information_xy_yaw(initial.cov_xy_yaw, T0[:3, :3], pcfg.roll_pitch_sigma_rad, pcfg.z_sigma_m)
        v0 = np.zeros(3) if initial.velocity_world_mps is None else np.asarray(initial.velocity_world_mps, float)
        bias = gtsam.imuBias.ConstantBias()
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Gaussian.Information(info)))
        graph.add(gtsam.PriorFactorVector(V(0), v0, diagonal_sigmas([initial.velocity_sigma_mps] * 3)))
        bias_sigmas = [pcfg.accel_bias_sigma_mps2] * 3 + [pcfg.gyro_bias_sigma_radps] * 3
        graph.add(gtsam.PriorFactorConstantBias(B(0), bias, diagonal_sigmas(bias_sigmas)))
        values = gtsam.Values()
        state = NavEstimate(float(t0_s), pose, v0, bias)
        insert_state(values, 0, state)
        return graph, values, state

    def epoch(
        self,
        k: int,
        pim: gtsam.PreintegratedCombinedMeasurements,
        measurement: PoseMeasurement | None,
        predicted: NavEstimate,
        previous: NavEstimate,
        robust: bool = True,
        graph: gtsam.NonlinearFactorGraph | None = None,
    ) -> gtsam.NonlinearFactorGraph:
        """Factors of epoch k >= 1: IMU from k-1, measurement (index 1 when given), constraints (linearised
        around ``predicted``, state k, and ``previous``, state k-1); ``robust=False`` leaves the measurement
        factor without the config's kernel. Added to ``graph`` when given (and returned), else to a new one."""
        graph = gtsam.NonlinearFactorGraph() if graph is None else graph
        graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        if measurement is not None:
            graph.add(self.measurement_factor(k, measurement, predicted.pose_world_body.z(), robust))
        for f in self.constraint_factors(k, pim, predicted, previous):
            graph.add(f)
        return graph

    def measurement_factor(
        self, k: int, measurement: PoseMeasurement, z_m: float, robust: bool = True
    ) -> gtsam.NoiseModelFactor:
        """The measurement factor on ``X(k)``, with the config's kernel unless ``robust`` is False."""
        mcfg = self.cfg.measurement if robust else self._plain_measurement
        return pose_measurement_factor(X(k), measurement, z_m, mcfg)

    def motion_factor(self, j: int, k: int, motion: RelativeMotion) -> gtsam.NoiseModelFactor:
        """The relative motion from epoch ``j`` to ``k`` as a between factor of the body poses (the config's
        kernel around its covariance)."""
        c = self.cfg.motion
        gaussian = gtsam.noiseModel.Gaussian.Covariance(np.asarray(motion.cov, np.float64))
        noise = robustify(gaussian, c.robust, c.robust_k)
        return gtsam.BetweenFactorPose3(X(j), X(k), gtsam.Pose3(np.asarray(motion.T_a_b, np.float64)), noise)

    def constraint_factors(
        self, k: int, pim: gtsam.PreintegratedCombinedMeasurements, predicted: NavEstimate, previous: NavEstimate
    ) -> list[gtsam.NonlinearFactor]:
        """Weak height and attitude priors and, when enabled, the non-holonomic constraint at epoch k."""
        c = self.cfg.constraints
        out = [f for f in (height_prior(X(k), self.z_ref_m, c), attitude_prior(X(k), c)) if f is not None]
        if c.nonholonomic and c.nonholonomic_form == "velocity":
            out.append(nonholonomic_prior(V(k), predicted.pose_world_body.rotation().matrix(), c))
        elif c.nonholonomic:
            # the IMU's relative rotation (the states' own may jump where the initial guess was snapped)
            R_prev_cur = pim.predict(gtsam.NavState(), previous.bias).pose().rotation().matrix()
            step_m = predicted.pose_world_body.translation() - previous.pose_world_body.translation()
            dt_s = predicted.t_s - previous.t_s
            out.append(nonholonomic_chord(X(k - 1), X(k), R_prev_cur, float(np.linalg.norm(step_m)), dt_s, c))
        return out


def insert_state(values: gtsam.Values, k: int, state: NavEstimate) -> None:
    """Inserts X(k), V(k), B(k)."""
    values.insert(X(k), state.pose_world_body)
    values.insert(V(k), np.asarray(state.velocity_world_mps, np.float64))
    values.insert(B(k), state.bias)


def state_from_values(values: gtsam.Values, k: int, t_s: float) -> NavEstimate:
    """Reads X(k), V(k), B(k) back."""
    return NavEstimate(t_s, values.atPose3(X(k)), np.asarray(values.atVector(V(k))), values.atConstantBias(B(k)))
