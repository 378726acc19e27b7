"""The one epoch driver: how any estimator is fed, whoever feeds it.

:class:`EpochDriver` holds the IMU samples pushed so far and hands the estimator those up to each epoch before it
is stepped (so it is causal by construction), passes relative motions and their anchors on, checks that epochs
come in time order, and turns a failure into an :class:`EstimationError` that names the estimator, the epoch, the
last IMU sample and the last measurement before it. Two sources of measurements drive it:

- a drive's own measurements (:func:`geoloc.estimation.interface.run_estimator`: every measurement time, every
  relative motion's ends and any other epoch);
- the closed loop's registrar (:class:`geoloc.streaming.StreamingTracker`: a frame arrives, the prediction
  centres its registration, the accepted registration is the epoch's measurement).

    driver = EpochDriver(estimator, initial, t0_s)
    driver.push_imu(samples)                      # any chunking, time-ordered
    state = driver.predict(t_s)                   # IMU up to t_s handed over; nothing else changes
    driver.add_motion(motion)                     # (measures_motion) ends at the next step's epoch
    state = driver.step(t_s, measurement)         # the epoch
    driver.mark_motion_anchor()                   # the next motion may start here
    causal, final = driver.trajectories()
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from geoloc.estimation.interface import (
    EstimationError,
    Estimator,
    InitialState,
    StateEstimate,
    Trajectory,
)
from geoloc.types import ImuSamples, PoseMeasurement, RelativeMotion

__all__ = ["EpochDriver"]


class EpochDriver:
    """Feeds one estimator (module docstring). It is initialised here, at ``t0_s``; IMU samples before ``t0_s``
    are dropped.

    Args:
        estimator: any estimator.
        initial: its initial state at ``t0_s``.
        t0_s: start time.
    """

    def __init__(self, estimator: Estimator, initial: InitialState, t0_s: float):
        self.estimator = estimator
        self.t0_s = float(t0_s)
        self.t_s = self.t0_s  # the last epoch
        self._imu: ImuSamples | None = None  # pushed samples; those from _next on not yet given to the estimator
        self._next = 0
        self._imu_last_s = -math.inf
        self._given: tuple[float, np.ndarray, np.ndarray, int] | None = None  # last sample handed over, its count
        self._n_given = 0  # samples handed over, plus those dropped before t0_s: the index in what was pushed
        self._stepped: list[PoseMeasurement] = []  # the measurements of the epochs so far
        with self._guard(self.t0_s):
            estimator.initialize(self.t0_s, initial)

    # ------------------------------------------------------------------ input

    def push_imu(self, samples: ImuSamples) -> None:
        """Adds IMU samples (IMU frame, time-ordered, after those pushed before).

        Raises:
            ValueError: samples not after the last pushed one.
        """
        if len(samples.t_s) == 0:
            return
        keep = samples.t_s >= self.t0_s
        if not keep.all():
            i0 = int(np.argmax(keep)) if keep.any() else len(keep)
            self._n_given += i0
            samples = samples.rows(i0, len(keep))
            if len(samples.t_s) == 0:
                return
        if samples.t_s[0] <= self._imu_last_s:
            raise ValueError(f"push_imu: samples at t={samples.t_s[0]:.6f} s are not after the last pushed one "
                             f"(t={self._imu_last_s:.6f} s)")  # fmt: skip
        self._imu_last_s = float(samples.t_s[-1])
        if self._imu is not None and self._next < len(self._imu.t_s):  # the pending tail, then the new samples
            old, j = self._imu, self._next
            samples = ImuSamples(np.concatenate([old.t_s[j:], samples.t_s]),
                                 np.concatenate([old.accel_mps2[j:], samples.accel_mps2]),
                                 np.concatenate([old.gyro_radps[j:], samples.gyro_radps]))  # fmt: skip
        self._imu, self._next = samples, 0

    def feed_imu(self, t_s: float) -> None:
        """Hands the estimator the pushed samples at or before ``t_s`` (:meth:`step` does it too; apart, to time a
        step alone)."""
        with self._guard(float(t_s)):
            self._feed(float(t_s))

    def _feed(self, t_s: float) -> None:
        """Hands the estimator the pushed samples at or before ``t_s``."""
        if self._imu is None:
            return
        k = int(np.searchsorted(self._imu.t_s, t_s, side="right"))
        if k > self._next:  # an index into the pushed samples: no copy of what is still to come
            self.estimator.add_imu(self._imu.rows(self._next, k))
            self._n_given += k - self._next
            i = k - 1
            self._given = (float(self._imu.t_s[i]), self._imu.accel_mps2[i], self._imu.gyro_radps[i], self._n_given)
            self._next = k

    # ------------------------------------------------------------------ epochs

    def require_after(self, t_s: float) -> None:
        """Raises ValueError unless ``t_s`` is after the last epoch (a caller that works on an epoch before
        stepping it checks first)."""
        if not float(t_s) > self.t_s:
            raise ValueError(f"epoch t={float(t_s):.6f} s: not after the last epoch (t={self.t_s:.6f} s)")

    def predict(self, t_s: float) -> StateEstimate:
        """The estimator's IMU prediction at ``t_s`` (the IMU up to it handed over first)."""
        t_s = float(t_s)
        with self._guard(t_s):
            self._feed(t_s)
            return self.estimator.predict(t_s)

    def add_motion(self, motion: RelativeMotion) -> None:
        """The body's motion from the anchor epoch to the next :meth:`step`'s (estimators that take motions)."""
        with self._guard(float(motion.t_to_s)):
            self._feed(float(motion.t_to_s))
            self.estimator.add_motion(motion)

    def relocalize(self, cov_xy_yaw: np.ndarray) -> None:
        """The next step's measurement ends a loss of track: gated with the pose covariance widened by
        ``cov_xy_yaw`` (:meth:`Estimator.relocalize`)."""
        self.estimator.relocalize(np.asarray(cov_xy_yaw, np.float64))

    def mark_motion_anchor(self) -> None:
        """The epoch just stepped is where the next relative motion starts."""
        self.estimator.mark_motion_anchor()

    def step(self, t_s: float, measurement: PoseMeasurement | None = None) -> StateEstimate:
        """A new epoch at ``t_s`` (after the last one), with the IMU up to it and ``measurement`` if any.

        Raises:
            ValueError: ``t_s`` not after the last epoch.
            EstimationError: the estimator failed or gave a non-finite pose.
        """
        t_s = float(t_s)
        self.require_after(t_s)
        with self._guard(t_s):
            self._feed(t_s)
            state = self.estimator.step(t_s, measurement)
        self.t_s = t_s
        if measurement is not None:
            self._stepped.append(measurement)
        if not np.isfinite(state.T_world_body).all():  # (covariances may be NaN: unknown, e.g. batch's causal pass)
            raise EstimationError(self._failure(t_s, "non-finite state"))
        return state

    def trajectories(self) -> tuple[Trajectory, Trajectory]:
        """(causal, final) trajectories of the epochs so far.

        Raises:
            EstimationError: the estimator failed, or a state of either trajectory is non-finite.
        """
        try:
            causal, final = self.estimator.causal_trajectory(), self.estimator.final_trajectory()
        except (RuntimeError, np.linalg.LinAlgError) as e:
            raise EstimationError(f"{self.estimator.name}: failed after the last epoch: {_first_line(e)}") from e
        for traj in (causal, final):
            bad = ~np.isfinite(traj.T_world_body).all(axis=(1, 2))
            if bad.any():
                t_bad = float(traj.t_s[int(np.argmax(bad))])
                what = f"non-finite state in its final trajectory ({int(bad.sum())} of {len(bad)} epochs)"
                raise EstimationError(self._failure(t_bad, what, before_s=t_bad))
        return causal, final

    # ------------------------------------------------------------------ failures

    @contextmanager
    def _guard(self, t_s: float) -> Iterator[None]:
        try:
            yield
        except (RuntimeError, np.linalg.LinAlgError) as e:  # GTSAM's solver errors are RuntimeErrors
            if isinstance(e, EstimationError):
                raise
            raise EstimationError(self._failure(t_s, _first_line(e))) from e

    def _failure(self, t_s: float, what: str, before_s: float | None = None) -> str:
        """The message: the epoch, the last IMU sample handed over and the last measurement (before ``before_s``)."""
        parts = [f"{self.estimator.name}: {what} at the epoch t={t_s:.3f} s"]
        if self._given is not None:
            t, accel, gyro, n = self._given
            parts.append(f"last IMU sample {n - 1} at t={t:.3f} s (accel {np.round(accel, 3).tolist()} m/s^2, "
                         f"gyro {np.round(gyro, 4).tolist()} rad/s)")  # fmt: skip
        ms = [m for m in self._stepped if before_s is None or m.t_s <= before_s]
        if ms:
            m = ms[-1]
            yaw = "" if not m.has_yaw else f", yaw {m.yaw_rad:.3f} rad"
            parts.append(f"last measurement at t={m.t_s:.3f} s (xy {np.round(m.xy_m, 3).tolist()} m{yaw})")
        return "; ".join(parts)


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"
