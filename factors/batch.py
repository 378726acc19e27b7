"""Batch smoothing of a full drive: Levenberg-Marquardt over the same graph as online iSAM2, built once in bulk.

As an Estimator, :class:`BatchSmoother` records epochs while it is stepped (IMU preintegrated between epochs,
measurements kept) and returns the IMU prediction as its "causal" state; :meth:`BatchSmoother.smooth` (called
by ``final_trajectory``) builds the whole graph, optimises it and computes marginal covariances. Initial values
(``batch.initialization``): dead reckoning from the previous epoch's initial value, moved at each epoch to the
state of a gated EKF run alongside (``gated_ekf``: a wrong measurement the gate rejects never becomes a start
value, so the robust kernel starts in the right basin), or to each measurement (``measurements``).
:meth:`BatchSmoother.second_pass` takes a callable that turns the smoothed trajectory into new measurements
(re-registration around it) and smooths again from the first solution.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from factors.config import BatchEstimatorConfig
from factors.graph import GraphBuilder, NavEstimate, X, insert_state, state_from_values
from factors.imu import ImuBuffer
from factors.noise import xy_yaw_cov_of_pose_cov
from geoloc.estimation.gating import mahalanobis2_many
from geoloc.estimation.interface import Estimator, InitialState, PendingMotion, StateEstimate, Trajectory
from geoloc.estimation.registry import build, get_spec
from geoloc.geometry import with_xy_yaw, xy_yaw_of_T
from geoloc.types import ImuSamples, PoseMeasurement, RelativeMotion

__all__ = ["BatchSmoother", "BatchResult", "Remeasure"]

log = logging.getLogger(__name__)

#: batch.initialization values
INITIALIZATIONS = ("gated_ekf", "measurements")
#: batch.optimizer values
OPTIMIZERS = ("lm", "gnc")

_ZERO_BIAS = gtsam.imuBias.ConstantBias()  # immutable

#: the second-pass hook: smoothed trajectory -> the new measurements (each at an existing epoch time)
Remeasure = Callable[[Trajectory], Sequence[PoseMeasurement]]


@dataclass(frozen=True, eq=False)
class BatchResult:
    """One smoothing run.

    Attributes:
        trajectory: smoothed states at every epoch (with x, y, yaw marginal covariances unless disabled).
        iterations: LM iterations of every pass together (a GNC pass, whose count gtsam does not expose, left out).
        initial_error: graph error at the initial values.
        final_error: graph error at the solution.
        optimize_s: time spent in LM (every pass), seconds.
        covariance_s: time spent computing marginals, seconds.
        values: the solution (gtsam.Values).
        build_s: time spent building the graphs (every pass), seconds.
        iterations_per_pass: LM iterations of each pass (the first is GNC's with ``batch.optimizer=gnc``).
    """

    trajectory: Trajectory
    iterations: int
    initial_error: float
    final_error: float
    optimize_s: float
    covariance_s: float
    values: gtsam.Values
    build_s: float = 0.0
    iterations_per_pass: tuple[int, ...] = ()


class BatchSmoother(Estimator):
    """Levenberg-Marquardt smoothing of a full drive (implements geoloc.estimation.interface.Estimator).

    Args:
        cfg: graph and optimiser config.
        T_body_imu: the IMU's pose in the body frame, shape (4, 4), or None for identity.
        initializer: makes the causal estimator run alongside for the start values (``batch.initialization:
            gated_ekf``); default: the registry's ``ekf`` with its default config.
    """

    name = "batch"
    measures_motion = True

    def __init__(
        self,
        cfg: BatchEstimatorConfig | None = None,
        T_body_imu: np.ndarray | None = None,
        initializer: Callable[[], Estimator] | None = None,
    ):
        self.cfg = cfg or BatchEstimatorConfig()
        self.T_body_imu = T_body_imu
        self.initializer = initializer or (lambda: build("ekf", get_spec("ekf").schema(), T_body_imu))
        self.result: BatchResult | None = None
        self.downweighted_t_s: list[float] = []  # measurements the robust kernel down-weights at the solution
        if self.cfg.batch.optimizer not in OPTIMIZERS:
            raise ValueError(f"batch.optimizer: {self.cfg.batch.optimizer!r} is not one of {list(OPTIMIZERS)}")
        if self.cfg.batch.initialization not in INITIALIZATIONS:
            raise ValueError(
                f"batch.initialization: {self.cfg.batch.initialization!r} is not one of {list(INITIALIZATIONS)}"
            )

    # ------------------------------------------------------------------ interface

    def statistics(self) -> dict:
        r = self.result
        if r is None:
            return {}
        return {
            "lm_iterations": r.iterations,
            "lm_iterations_per_pass": list(r.iterations_per_pass),
            "build_s": r.build_s,
            "optimize_s": r.optimize_s,
            "covariance_s": r.covariance_s,
            "downweighted": len(self.downweighted_t_s),
            "downweighted_t_s": list(self.downweighted_t_s),
        }

    def initialize(self, t0_s: float, initial: InitialState) -> None:
        self._builder = GraphBuilder(self.cfg.graph, self.T_body_imu)
        self._gnc_outliers: set[int] = set()  # epochs whose measurement GNC rejected
        self._prior_graph, _, state = self._builder.initial(t0_s, initial)
        self._imu = ImuBuffer(self._builder.params, t0_s, self.cfg.graph.imu.max_gap_s)
        self._t_s = [float(t0_s)]
        self._pims: list = [None]
        self._measurements: list[PoseMeasurement | None] = [None]
        self._guess: list[NavEstimate] = [state]
        self._causal: list[StateEstimate] = [state.to_state(None, initial.cov_xy_yaw)]
        self._pending = PendingMotion()  # anchor: the epoch index a relative motion may start at
        self._motions: list[tuple[int, int, RelativeMotion]] = []  # (from epoch, to epoch, motion)
        self._ekf: Estimator | None = None
        if self.cfg.batch.initialization == "gated_ekf":
            self._ekf = self.initializer()
            self._ekf.initialize(t0_s, initial)
        self.result = None

    def add_imu(self, samples: ImuSamples) -> None:
        self._imu.add(samples)
        if self._ekf is not None:
            self._ekf.add_imu(samples)

    def predict(self, t_s: float) -> StateEstimate:
        pim = self._builder.new_pim(self._guess[-1].bias)
        self._imu.integrate_to(pim, t_s, consume=False)
        return self._guess[-1].predict(pim, t_s).to_state(None)

    def mark_motion_anchor(self) -> None:
        self._pending.mark(self._t_s[-1], len(self._t_s) - 1)
        if self._ekf is not None:
            self._ekf.mark_motion_anchor()

    def add_motion(self, motion: RelativeMotion) -> None:
        if self._pending.offer(motion) and self._ekf is not None:
            self._ekf.add_motion(motion)

    def relocalize(self, cov_xy_yaw: np.ndarray) -> None:
        """Passed to the gated EKF that makes the initial values (the graph itself has no gate)."""
        if self._ekf is not None:
            self._ekf.relocalize(cov_xy_yaw)

    def step(self, t_s: float, measurement: PoseMeasurement | None = None) -> StateEstimate:
        t_s = float(t_s)
        if t_s <= self._t_s[-1]:
            raise ValueError(f"batch epoch at t={t_s:.6f} s is not after the previous one ({self._t_s[-1]:.6f} s)")
        pim = self._builder.new_pim(_ZERO_BIAS)
        self._imu.integrate_to(pim, t_s)
        predicted = self._guess[-1].predict(pim, t_s)
        self._causal.append(predicted.to_state(None))
        self._t_s.append(t_s)
        self._pims.append(pim)
        self._measurements.append(measurement)
        motion = self._pending.take(t_s)
        if motion is not None:
            self._motions.append((self._pending.anchor, len(self._t_s) - 1, motion))
        if self._ekf is not None:
            self._guess.append(_snap_to_state(predicted, self._ekf.step(t_s, measurement), self._builder.z_ref_m))
        else:
            self._guess.append(_snap(predicted, measurement, self._builder.z_ref_m))
        self.result = None
        return self._causal[-1]

    def causal_trajectory(self) -> Trajectory:
        """The IMU predictions made while stepping (a batch smoother has no causal estimate of its own)."""
        return Trajectory.from_states(self._causal, "batch_prediction")

    def final_trajectory(self) -> Trajectory:
        if self.result is None:
            self.smooth()
        assert self.result is not None
        return self.result.trajectory

    # ------------------------------------------------------------------ smoothing

    def smooth(self, initial_values: gtsam.Values | None = None) -> BatchResult:
        """Builds the graph of every epoch and optimises it, then ``batch.relinearize_passes`` times rebuilds it
        around the solution (the factors frozen where they are made) and optimises again from there.

        With ``batch.optimizer=gnc`` the first pass is graduated non-convexity over the plain (Gaussian)
        measurement factors, every other factor a known inlier; the measurements it ends up rejecting (weight
        below 1/2) are left out of the later passes, which run LM with the configured kernel.
        """
        values = initial_values if initial_values is not None else self.initial_values()
        passes = 1 + self.cfg.batch.relinearize_passes
        t_opt = t_build = 0.0
        per_pass: list[int] = []
        self._gnc_outliers = set()
        for p in range(passes):
            gnc = p == 0 and self.cfg.batch.optimizer == "gnc"
            t0 = time.perf_counter()
            graph, meas_idx = self._build_graph(values if p > 0 else None, plain=gnc)
            t_build += time.perf_counter() - t0
            t0 = time.perf_counter()
            if p == 0:
                initial_error = graph.error(values)
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(self.cfg.batch.max_iterations)
            params.setRelativeErrorTol(self.cfg.batch.relative_error_tol)
            if gnc:
                values, n_iter = self._gnc(graph, values, params, meas_idx)
            else:
                optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
                values = optimizer.optimize()
                n_iter = int(optimizer.iterations())
            per_pass.append(n_iter)
            t_opt += time.perf_counter() - t0
        t0 = time.perf_counter()
        trajectory = self._trajectory(graph, values)
        t_cov = time.perf_counter() - t0
        self.result = BatchResult(
            trajectory=trajectory,
            iterations=sum(n for n in per_pass if n >= 0),
            initial_error=float(initial_error),
            final_error=float(graph.error(values)),
            optimize_s=t_opt,
            covariance_s=t_cov,
            values=values,
            build_s=t_build,
            iterations_per_pass=tuple(per_pass),
        )
        log.info(
            "batch: %d epochs, %d LM iterations, error %.4g -> %.4g, %.2f s (+%.2f s covariances)",
            len(self._t_s),
            self.result.iterations,
            initial_error,
            self.result.final_error,
            t_opt,
            t_cov,
        )
        return self.result

    def second_pass(self, remeasure: Remeasure) -> BatchResult:
        """Re-measures around the smoothed trajectory and smooths again.

        Args:
            remeasure: receives the smoothed trajectory, returns the new measurements; each must be at an
                epoch time (within 1 us); epochs without one have no measurement in the second pass.

        Raises:
            ValueError: a new measurement that is not at an epoch.
        """
        first = self.result or self.smooth()
        new = list(remeasure(first.trajectory))
        t = np.asarray(self._t_s)
        measurements: list[PoseMeasurement | None] = [None] * len(t)
        for m in new:
            i = int(np.argmin(np.abs(t - m.t_s)))
            if abs(t[i] - m.t_s) > 1e-6:
                raise ValueError(f"second pass: measurement at t={m.t_s:.6f} s is not at an epoch of the drive")
            measurements[i] = m
        self._measurements = measurements
        return self.smooth(first.values)

    def _build_graph(
        self, linearisation: gtsam.Values | None, plain: bool = False
    ) -> tuple[gtsam.NonlinearFactorGraph, dict[int, int]]:
        """The full graph, its factors made around ``linearisation`` or the initial guess (the measurement factors'
        unmeasured height and attitude, the velocity form's frozen directions).

        Args:
            linearisation: the states the factors are made around, or None for the initial guess.
            plain: measurement factors without the robust kernel (for GNC).

        Returns:
            (graph, factor index -> epoch of every measurement factor); epochs GNC rejected are left out.
        """
        graph = gtsam.NonlinearFactorGraph()
        graph.push_back(self._prior_graph)
        meas_idx: dict[int, int] = {}

        def state(k: int) -> NavEstimate:
            return state_from_values(linearisation, k, self._t_s[k]) if linearisation is not None else self._guess[k]

        prev = state(0)
        for k in range(1, len(self._t_s)):
            ref = state(k)
            m = self._measurements[k] if k not in self._gnc_outliers else None
            before = graph.size()
            self._builder.epoch(k, self._pims[k], m, ref, prev, robust=not plain, graph=graph)
            if m is not None:
                meas_idx[before + 1] = k  # GraphBuilder.epoch: IMU factor, then the measurement factor
            prev = ref
        for j, k, motion in self._motions:
            graph.add(self._builder.motion_factor(j, k, motion))
        return graph, meas_idx

    def _gnc(self, graph, values: gtsam.Values, lm_params, meas_idx: dict[int, int]) -> tuple[gtsam.Values, int]:
        """Graduated non-convexity (Geman-McClure) over the measurement factors; records the rejected epochs.

        Returns:
            (the solution, -1: gtsam's GncLMOptimizer does not expose its iteration count).
        """
        params = gtsam.GncLMParams(lm_params)
        params.setLossType(gtsam.GncLossType.GM)
        params.setKnownInliers([i for i in range(graph.size()) if i not in meas_idx])
        optimizer = gtsam.GncLMOptimizer(graph, values, params)
        # inlier threshold on the factor error 0.5 * r^2: Mahalanobis distance robust_k, as the kernel's
        optimizer.setInlierCostThresholds(0.5 * self.cfg.graph.measurement.robust_k**2)
        result = optimizer.optimize()
        weights = np.asarray(optimizer.getWeights())
        self._gnc_outliers = {k for i, k in meas_idx.items() if weights[i] < self.cfg.batch.gnc_outlier_weight}
        return result, -1

    def initial_values(self) -> gtsam.Values:
        """The start LM begins from (``batch.initialization``): X(k), V(k), B(k) of every epoch stepped so far."""
        values = gtsam.Values()
        for k, state in enumerate(self._guess):
            insert_state(values, k, state)
        return values

    def _trajectory(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> Trajectory:
        """The solution at every epoch with the (x, y, yaw) marginals (NaN without them); records the
        down-weighted measurements."""
        marginals = None
        if self.cfg.batch.covariance:
            try:
                marginals = gtsam.Marginals(graph, values)
            except RuntimeError as e:
                first = " ".join(str(e).strip().split("\n\n")[0].split()) or type(e).__name__  # its first paragraph
                log.warning("batch: no marginal covariances (GTSAM: %s); the trajectory is kept, its covariances "
                            "are NaN", first)  # fmt: skip
        n = len(self._t_s)
        T = np.stack([values.atPose3(X(k)).matrix() for k in range(n)])
        if marginals is not None:
            cov_pose = np.stack([marginals.marginalCovariance(X(k)) for k in range(n)])
            cov = xy_yaw_cov_of_pose_cov(cov_pose, T[:, :3, :3])
        else:
            cov = np.full((n, 3, 3), np.nan)
        self.downweighted_t_s = self._downweighted(xy_yaw_of_T(T))
        return Trajectory(np.asarray(self._t_s, np.float64), T, cov, "batch")

    def _downweighted(self, xy_yaw: np.ndarray) -> list[float]:
        """Times of the measurements GNC rejected and of those whose Mahalanobis distance to the solution
        (``xy_yaw``, shape (N, 3)) exceeds the kernel's threshold (Huber: weight below 1; Cauchy: below 1/2)."""
        mcfg = self.cfg.graph.measurement
        out = set()
        tested: dict[int, list[int]] = {2: [], 3: []}  # epochs by the measurement's degrees of freedom
        for k, m in enumerate(self._measurements):
            if m is None:
                continue
            if k in self._gnc_outliers:
                out.add(k)
            elif mcfg.robust != "none":
                tested[3 if m.has_yaw else 2].append(k)
        for ks in tested.values():
            if not ks:
                continue
            z = np.stack([np.asarray(self._measurements[k].z, np.float64) for k in ks])
            cov = np.stack([np.asarray(self._measurements[k].cov, np.float64) for k in ks]) * mcfg.cov_scale
            d2 = mahalanobis2_many(z, xy_yaw[ks], cov)
            out.update(k for k, v in zip(ks, d2, strict=True) if v > mcfg.robust_k**2)
        times = [self._measurements[k].t_s for k in sorted(out)]
        if times:
            log.info("batch: %d of %d measurements rejected or down-weighted", len(times), self._n_measurements())
        return times

    def _n_measurements(self) -> int:
        return sum(m is not None for m in self._measurements)


def _level(T_world_body: np.ndarray, velocity_world_mps: np.ndarray, z_ref_m: float) -> None:
    """Sets the start's height to the height prior's reference and its vertical velocity to zero, in place.

    Nothing planar observes them (the measurements, the EKF), so the prediction chained from epoch to epoch
    integrates the IMU's vertical error twice: over a 1,000 s drive its height drifts by far more than the height
    prior's sigma, and LM spent 58 of its 62 iterations on 10,001 poses pulling the vertical channel back (3 with
    the levelled start, the same solution; benchmarks/bench_estimator_speed.py)."""
    T_world_body[2, 3], velocity_world_mps[2] = z_ref_m, 0.0


def _snap_to_state(predicted: NavEstimate, state: StateEstimate, z_ref_m: float) -> NavEstimate:
    """The initial value at an epoch: the prediction moved to a planar state (x, y, yaw, horizontal velocity),
    levelled (:func:`_level`)."""
    T = with_xy_yaw(predicted.pose_world_body.matrix(), *state.xy_yaw)
    v = np.array([state.velocity_world_mps[0], state.velocity_world_mps[1], 0.0])
    _level(T, v, z_ref_m)
    return NavEstimate(predicted.t_s, gtsam.Pose3(T), v, predicted.bias)


def _snap(predicted: NavEstimate, measurement: PoseMeasurement | None, z_ref_m: float) -> NavEstimate:
    """The initial value at an epoch: the prediction, moved to the measured position (and yaw when measured),
    levelled (:func:`_level`)."""
    T = predicted.pose_world_body.matrix()
    if measurement is not None:
        T = with_xy_yaw(T, *measurement.xy_m, measurement.yaw_rad)
    v = np.array(predicted.velocity_world_mps, np.float64)
    _level(T, v, z_ref_m)
    return NavEstimate(predicted.t_s, gtsam.Pose3(T), v, predicted.bias)
