"""Online smoothing by iSAM2 over a fixed lag (``gtsam.IncrementalFixedLagSmoother``).

At each epoch the IMU since the previous epoch is preintegrated into a ``CombinedImuFactor``; it, the
measurement factor and the weak constraints (:mod:`factors.graph`) are added with the IMU-predicted state as the
initial value, iSAM2 updates, and the new state (with its x, y, yaw marginal) is the causal estimate.

Bounded cost: states older than ``lag_s`` are marginalised out (their last estimate and covariance are kept as
the smoothed result), so the per-update cost depends on the window, not on the length of the drive.

Fallback: when an update throws (``IndeterminantLinearSystemException``, raised as RuntimeError by gtsam 4.3's
stricter conditioning checks), the smoother is re-seeded: a fresh one starts from the last good state, with
priors from its marginal covariance (inflated by ``fallback_cov_inflation``), and the failed epoch is added
again; if that fails, the same with QR factorization (kept from then on), and last without its measurement.
Every fallback is logged (warning) and
listed in :attr:`Isam2Estimator.fallbacks`; the drive is never lost.
"""

from __future__ import annotations

import logging
from collections import deque

import gtsam
import numpy as np

from factors.config import Isam2EstimatorConfig
from factors.graph import B, GraphBuilder, NavEstimate, V, X, insert_state
from factors.imu import ImuBuffer
from factors.noise import diagonal_sigmas, pose_information_xy_yaw, xy_yaw_cov_of_pose_cov
from geoloc.estimation.gating import chi2_quantile, mahalanobis2
from geoloc.estimation.interface import Estimator, InitialState, PendingMotion, StateEstimate, Trajectory
from geoloc.geometry import with_xy_yaw, xy_yaw_of_T
from geoloc.types import ImuSamples, PoseMeasurement, RelativeMotion

__all__ = ["Isam2Estimator"]

log = logging.getLogger(__name__)

_INFINITE_LAG_S = 1e15


class Isam2Estimator(Estimator):
    """Online fixed-lag iSAM2 (implements geoloc.estimation.interface.Estimator).

    Args:
        cfg: graph and smoother config.
        T_body_imu: the IMU's pose in the body frame, shape (4, 4), or None for identity.
    """

    name = "isam2"
    measures_motion = True

    def __init__(self, cfg: Isam2EstimatorConfig | None = None, T_body_imu: np.ndarray | None = None):
        self.cfg = cfg or Isam2EstimatorConfig()
        self.T_body_imu = T_body_imu
        self.fallbacks: list[tuple[float, str]] = []
        self.update_times_s: list[float] = []  # wall time of each smoother update
        self.update_cpu_times_s: list[float] = []  # CPU time of the process during each update (load-independent)
        self.rejected_t_s: list[float] = []  # measurements the gate left out
        self.resets_t_s: list[float] = []  # measurements the smoother was re-seeded at
        self.relocalized_t_s: list[float] = []  # ... of those, the ones that ended the caller's loss of track

    # ------------------------------------------------------------------ interface

    def statistics(self) -> dict:
        ut = np.asarray(self.update_times_s[1:])  # the first update holds the prior
        return {
            "update_ms_median": float(np.median(ut) * 1e3) if len(ut) else None,
            "update_ms_p95": float(np.percentile(ut, 95) * 1e3) if len(ut) else None,
            "fallbacks": [{"t_s": t, "reason": r} for t, r in self.fallbacks],
            "rejected": len(self.rejected_t_s),
            "resets": len(self.resets_t_s),
            "rejected_t_s": list(self.rejected_t_s),
            "resets_t_s": list(self.resets_t_s),
            "relocalized_t_s": list(self.relocalized_t_s),
        }

    def initialize(self, t0_s: float, initial: InitialState) -> None:
        self._builder = GraphBuilder(self.cfg.graph, self.T_body_imu)
        self._gate_d2 = {d: chi2_quantile(self.cfg.isam2.gate_probability, d) for d in (2, 3)}
        self._recovering = False
        self._t_passing_since_s: float | None = None
        self._widen_cov: np.ndarray | None = None  # (relocalize) widens the next gate's prior
        self._factorization = self.cfg.isam2.factorization
        graph, values, state = self._builder.initial(t0_s, initial)
        self._imu = ImuBuffer(self._builder.params, t0_s, self.cfg.graph.imu.max_gap_s)
        self._smoother = self._new_smoother()
        self._k = 0
        self._t_s = [float(t0_s)]
        self._window: deque[int] = deque()
        self._frozen: dict[int, StateEstimate] = {}
        self._causal: list[StateEstimate] = []
        self._t_accepted_s = float(t0_s)
        self.rejected_t_s, self.resets_t_s, self.relocalized_t_s = [], [], []
        self._pending = PendingMotion()  # anchor: the state index a relative motion may start at
        self.motions_added = 0
        self._update(graph, values, self._stamps(0, t0_s))
        self._window.append(0)
        self._last = state
        self._last_cov_vel = np.eye(3) * initial.velocity_sigma_mps**2
        self._read_current(0, np.asarray(initial.cov_xy_yaw, np.float64))

    def add_imu(self, samples: ImuSamples) -> None:
        self._imu.add(samples)

    def predict(self, t_s: float) -> StateEstimate:
        """IMU-propagated state at ``t_s`` (nothing changes). The covariance adds the preintegration noise and
        the velocity uncertainty times the elapsed time to the last state's (cross terms neglected)."""
        pim = self._builder.new_pim(self._last.bias)
        self._imu.integrate_to(pim, t_s, consume=False)
        pred = self._last.predict(pim, t_s)
        dt = t_s - self._last.t_s
        R = self._last.pose_world_body.rotation().matrix()
        Q = np.asarray(pim.preintMeasCov())[:6, :6]  # [rot, pos] in the last body frame
        cov = self._last_cov_xy_yaw + xy_yaw_cov_of_pose_cov(Q, R)
        cov[:2, :2] += dt**2 * self._last_cov_vel[:2, :2]
        return pred.to_state(None, cov)

    def relocalize(self, cov_xy_yaw: np.ndarray) -> None:
        """The next step's gate judges its measurement with the prediction's covariance widened by ``cov_xy_yaw``
        (shape (3, 3)); a measurement that wider gate passes re-seeds the smoother at it (as a reset does).
        Without the gate (``isam2.gate`` off) the graph's kernel decides, as for any measurement."""
        self._widen_cov = np.asarray(cov_xy_yaw, np.float64).reshape(3, 3)

    def mark_motion_anchor(self) -> None:
        self._pending.mark(self._t_s[self._k], self._k)

    def add_motion(self, motion: RelativeMotion) -> None:
        self._pending.offer(motion)

    def step(self, t_s: float, measurement: PoseMeasurement | None = None) -> StateEstimate:
        t_s = float(t_s)
        if t_s <= self._t_s[-1]:
            raise ValueError(f"iSAM2 epoch at t={t_s:.6f} s is not after the previous one ({self._t_s[-1]:.6f} s)")
        pim = self._builder.new_pim(self._last.bias)
        self._imu.integrate_to(pim, t_s)
        k = self._k + 1
        predicted = self._last.predict(pim, t_s)
        gated = measurement is not None and self.cfg.isam2.gate and self.cfg.isam2.causal_covariance
        first = None if gated else measurement
        graph = self._builder.epoch(k, pim, first, predicted, self._last)
        values = gtsam.Values()
        insert_state(values, k, predicted)
        self._freeze_leaving(t_s)
        motion, anchor = self._pending.take(t_s), self._pending.anchor
        if motion is not None and anchor in self._window:
            graph.add(self._builder.motion_factor(anchor, k, motion))
            self.motions_added += 1
        try:
            self._update(graph, values, self._stamps(k, t_s))
        except RuntimeError as e:
            self._fallback(k, t_s, pim, first, predicted, e)
        self._k = k
        self._t_s.append(t_s)
        self._window.append(k)
        if measurement is not None and not gated:
            self._t_accepted_s = measurement.t_s
        widen, self._widen_cov = self._widen_cov, None
        if gated:
            assert measurement is not None
            self._gated_update(k, measurement, predicted.pose_world_body.z(), widen)
        return self._read_current(k, None)

    # ------------------------------------------------------------------ gate

    def _gated_update(self, k: int, m: PoseMeasurement, z_m: float, widen_cov: np.ndarray | None = None) -> None:
        """The gate, as the EKF's: measurement ``m`` against state ``k`` as predicted by everything before it (its
        marginal, cross terms included). Accepted, it is added as a Gaussian factor (the gate is the outlier test:
        a kernel whitened by the measurement's own covariance would also discount good measurements whenever the
        prediction is much less certain than they are; docs/estimators.md, "Robustness"). Rejected, it is left
        out, unless nothing was accepted for ``reset_after_s``: then measurements are accepted until they have
        passed the gate for ``recovered_after_s`` (recovery). With ``widen_cov`` (:meth:`relocalize`), one that
        passes the gate with the prediction's covariance widened by ``widen_cov`` re-seeds the smoother at it,
        even where it passes the plain gate too: fused as a factor, a jump of metres against the window's small
        marginals is explained by the velocity (a start 15 m off, found again: 5 m off a second later, 24 m
        after four), while the re-seed cuts the IMU chain that led the estimate astray and keeps the velocity
        and bias estimates under loose priors."""
        c = self.cfg.isam2
        d = 3 if m.has_yaw else 2
        pred = self._estimate_at(k)
        T = pred.pose_world_body.matrix()
        cov_pose = np.asarray(self._smoother.marginalCovariance(X(k)))
        P = xy_yaw_cov_of_pose_cov(cov_pose, T[:3, :3])[:d, :d]
        xy_yaw, R = xy_yaw_of_T(T), np.asarray(m.cov) * self.cfg.graph.measurement.cov_scale
        d2 = mahalanobis2(m, xy_yaw, P + R)
        passed = d2 <= self._gate_d2[d]
        if widen_cov is not None and mahalanobis2(m, xy_yaw, P + widen_cov[:d, :d] + R) <= self._gate_d2[d]:
            log.info("iSAM2: re-seeded at the measurement at t=%.3f s that ended the loss of track", m.t_s)
            self.resets_t_s.append(m.t_s)
            self.relocalized_t_s.append(m.t_s)
            self._t_accepted_s, self._t_passing_since_s, self._recovering = m.t_s, m.t_s, False
            self._reseed_at(k, m, pred)
            return
        if not passed:
            self._t_passing_since_s = None
        elif self._t_passing_since_s is None:
            self._t_passing_since_s = m.t_s
        if self._recovering and passed and m.t_s - self._t_passing_since_s >= c.recovered_after_s:
            log.info("iSAM2: measurements pass the gate again since t=%.3f s: recovered", self._t_passing_since_s)
            self._recovering = False
        if not passed:
            self.rejected_t_s.append(m.t_s)
            if not self._recovering and 0 < c.reset_after_s < m.t_s - self._t_accepted_s:
                log.warning(
                    "iSAM2: no measurement accepted for %.1f s; accepting measurements from t=%.3f s until they "
                    "pass the gate again",
                    m.t_s - self._t_accepted_s,
                    m.t_s,
                )
                self.resets_t_s.append(m.t_s)
                self._recovering = True
                self._reseed_at(k, m, pred)
                return
            if not self._recovering:
                log.debug("iSAM2: measurement at t=%.3f s rejected (Mahalanobis^2 %.1f)", m.t_s, d2)
                return
        self._t_accepted_s = m.t_s
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._builder.measurement_factor(k, m, z_m, robust=False))
        try:
            self._update(graph, gtsam.Values(), {})
        except RuntimeError as e:  # re-seed at the predicted state k, then add the measurement again
            reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            log.warning("iSAM2 update at t=%.3f s failed (%s): re-seeding from the last good state", m.t_s, reason)
            self.fallbacks.append((m.t_s, reason))
            self._restart_window(k)
            self._last, self._last_cov_pose = pred, cov_pose
            self._smoother = self._new_smoother("QR")
            seed, values = self._seed_factors()
            self._update(seed, values, self._stamps(k, pred.t_s))
            try:
                self._update(graph, gtsam.Values(), {})
            except RuntimeError:
                log.warning("iSAM2: measurement at t=%.3f s left out after re-seeding", m.t_s)

    def _reseed_at(self, k: int, m: PoseMeasurement, state: NavEstimate) -> None:
        """Restarts the smoother at state ``k`` moved onto measurement ``m``: the IMU chain that led the estimate
        astray is cut, the pose prior is the measurement's covariance, velocity and bias keep their estimates
        with loose priors (the velocity at least 1 m/s sigma)."""
        T = with_xy_yaw(state.pose_world_body.matrix(), *m.xy_m, m.yaw_rad)
        if m.has_yaw:
            cov = np.asarray(m.cov, np.float64)
        else:
            cov = np.diag([1.0, 1.0, np.deg2rad(self.cfg.isam2.reseed_yaw_sigma_deg) ** 2])  # yaw not measured
            cov[:2, :2] = np.asarray(m.cov)[:2, :2]
        pcfg = self.cfg.graph.prior
        info = pose_information_xy_yaw(cov, T[:3, :3], pcfg.roll_pitch_sigma_rad, pcfg.z_sigma_m)
        self._restart_window(k)
        self._last = NavEstimate(state.t_s, gtsam.Pose3(T), state.velocity_world_mps, state.bias)
        self._last_cov_pose = np.linalg.inv(info) / self.cfg.isam2.fallback_cov_inflation  # not inflated
        self._last_cov_vel = np.asarray(self._smoother.marginalCovariance(V(k))) + np.eye(3)
        self._smoother = self._new_smoother()
        graph, values = self._seed_factors()
        self._update(graph, values, self._stamps(k, state.t_s))

    def causal_trajectory(self) -> Trajectory:
        return Trajectory.from_states(self._causal, "isam2_online")

    def final_trajectory(self) -> Trajectory:
        """Smoothed states: those marginalised out as last estimated, the window as estimated now."""
        states = dict(self._frozen)
        for k in self._window:
            states[k] = self._window_state(k)
        return Trajectory.from_states([states[k] for k in sorted(states)], "isam2_smoothed")

    # ------------------------------------------------------------------ internals

    def _new_smoother(self, factorization: str | None = None) -> gtsam.IncrementalFixedLagSmoother:
        c = self.cfg.isam2
        self._factorization = factorization or getattr(self, "_factorization", c.factorization)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(c.relinearize_threshold)
        params.relinearizeSkip = c.relinearize_skip
        params.setFactorization(self._factorization)
        params.findUnusedFactorSlots = True  # reuse the slots of marginalised factors: the graph stays small
        lag = c.lag_s if c.lag_s > 0 else _INFINITE_LAG_S
        return gtsam.IncrementalFixedLagSmoother(lag, params)

    @staticmethod
    def _stamps(k: int, t_s: float) -> dict[int, float]:
        return {X(k): t_s, V(k): t_s, B(k): t_s}

    def _update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict[int, float]) -> None:
        import time

        c0 = time.process_time()  # outside the wall clock's bracket: the CPU clock is read from the kernel
        t0 = time.perf_counter()
        self._smoother.update(graph, values, stamps)
        for _ in range(self.cfg.isam2.extra_updates):
            self._smoother.update()
        self.update_times_s.append(time.perf_counter() - t0)
        self.update_cpu_times_s.append(time.process_time() - c0)

    def _estimate_at(self, k: int) -> NavEstimate:
        """The smoother's current estimate of state ``k``."""
        s = self._smoother
        return NavEstimate(
            self._t_s[k],
            s.calculateEstimatePose3(X(k)),
            np.asarray(s.calculateEstimateVector(V(k))),
            s.calculateEstimateConstantBias(B(k)),
        )

    def _read_current(self, k: int, cov_fallback: np.ndarray | None) -> StateEstimate:
        s = self._smoother
        state = self._estimate_at(k)
        cov_pose = None
        if self.cfg.isam2.causal_covariance:
            cov_pose = np.asarray(s.marginalCovariance(X(k)))
            self._last_cov_pose = cov_pose
            self._last_cov_vel = np.asarray(s.marginalCovariance(V(k)))
        est = state.to_state(cov_pose, cov_fallback)
        self._last_cov_xy_yaw = est.cov_xy_yaw
        self._last = state
        self._causal.append(est)
        return est

    def _window_state(self, k: int, covariance: bool = True) -> StateEstimate:
        s = self._smoother
        state = self._estimate_at(k)
        cov = np.asarray(s.marginalCovariance(X(k))) if covariance else None
        return state.to_state(cov, self._causal[k].cov_xy_yaw)  # no marginal: the causal covariance

    def _freeze_leaving(self, t_new_s: float) -> None:
        """Keeps the last estimate of the states the next update marginalises out."""
        lag = self.cfg.isam2.lag_s if self.cfg.isam2.lag_s > 0 else _INFINITE_LAG_S
        while self._window and self._t_s[self._window[0]] < t_new_s - lag:
            k = self._window.popleft()
            self._frozen[k] = self._window_state(k, self.cfg.isam2.smoothed_covariance)

    def _fallback(
        self,
        k: int,
        t_s: float,
        pim,
        measurement: PoseMeasurement | None,
        predicted: NavEstimate,
        error: RuntimeError,
    ) -> None:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        log.warning("iSAM2 update at t=%.3f s failed (%s): re-seeding from the last good state", t_s, reason)
        self.fallbacks.append((t_s, reason))
        self._restart_window(self._k)
        # same settings; then QR (kept for the rest of the drive: it tolerates worse conditioning); then QR
        # without the epoch's measurement
        for with_measurement, factorization in ((True, None), (True, "QR"), (False, "QR")):
            if factorization is not None and factorization != self._factorization:
                log.warning("iSAM2: switching to QR factorization from t=%.3f s", t_s)
            self._smoother = self._new_smoother(factorization)
            graph, values = self._seed_factors()
            graph.push_back(
                self._builder.epoch(k, pim, measurement if with_measurement else None, predicted, self._last)
            )
            insert_state(values, k, predicted)
            stamps = {**self._stamps(self._k, self._last.t_s), **self._stamps(k, t_s)}
            try:
                self._update(graph, values, stamps)
                return
            except RuntimeError as e2:
                log.warning("iSAM2 re-seed at t=%.3f s failed (%s)", t_s, str(e2).strip().splitlines()[0])
        raise RuntimeError(f"iSAM2: epoch at t={t_s:.3f} s cannot be added even after re-seeding") from error

    def _restart_window(self, k: int) -> None:
        """Before a new smoother starts at state ``k``: the window's other states keep their causal estimates."""
        self._pending.clear()  # a motion from an earlier state would reach outside the new smoother
        for j in self._window:
            if j not in self._frozen and j != k:
                self._frozen[j] = self._causal[j]
        self._window.clear()
        self._window.append(k)

    def _seed_factors(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Priors that restart the smoother at the last good state (epoch ``self._k``)."""
        k, last = self._k, self._last
        inflation = self.cfg.isam2.fallback_cov_inflation
        cov_pose = getattr(self, "_last_cov_pose", None)
        if cov_pose is None:
            cov_pose = np.diag([1e-2, 1e-2, 1e-2, 1.0, 1.0, 1.0])
        cov_pose = inflation * 0.5 * (cov_pose + cov_pose.T) + 1e-9 * np.eye(6)
        cov_vel = inflation * getattr(self, "_last_cov_vel", np.eye(3)) + 1e-6 * np.eye(3)
        pcfg = self.cfg.graph.prior
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(k), last.pose_world_body, gtsam.noiseModel.Gaussian.Covariance(cov_pose)))
        graph.add(gtsam.PriorFactorVector(V(k), last.velocity_world_mps, gtsam.noiseModel.Gaussian.Covariance(cov_vel)))
        bias_sigmas = [pcfg.accel_bias_sigma_mps2] * 3 + [pcfg.gyro_bias_sigma_radps] * 3
        graph.add(gtsam.PriorFactorConstantBias(B(k), last.bias, diagonal_sigmas(bias_sigmas)))
        values = gtsam.Values()
        insert_state(values, k, last)
        return graph, values
