"""The estimator interface shared by the EKF (geoloc.estimation.ekf) and the GTSAM smoothers (factors/).

An estimator is advanced through *epochs*: times at which the caller wants a state (every measurement time,
and any other time such as ground-truth frames or held-out epochs). Between epochs it integrates the IMU.

    est.initialize(t0_s, initial)          # first state
    est.add_imu(samples)                   # IMU samples, any chunking, time-ordered
    state = est.predict(t_s)               # IMU-propagated state at t_s, nothing changed (centres a search)
    state = est.step(t_s, measurement)     # new epoch at t_s, measurement optional; returns the causal state
    est.relocalize(cov_xy_yaw)             # (lost) the next step's measurement is gated with a widened prior
    est.mark_motion_anchor()               # (measures_motion) a relative motion may start at this epoch ...
    est.add_motion(motion)                 # ... and end at the next step's epoch (lidar odometry)
    traj = est.causal_trajectory()         # what was known at each epoch when it happened
    traj = est.final_trajectory()          # smoothed over all epochs (== causal for filters)

``run_estimator`` drives any estimator over a drive's IMU and measurements in time order, through the one epoch
driver (geoloc.estimation.driver) that the closed loop (geoloc.streaming) uses too.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoloc.geometry import xy_yaw_of_T
from geoloc.types import ImuSamples, PoseMeasurement, RelativeMotion

__all__ = [
    "InitialState",
    "StateEstimate",
    "Trajectory",
    "Estimator",
    "EstimationError",
    "PendingMotion",
    "run_estimator",
    "epoch_times",
]


@dataclass(frozen=True, eq=False)
class InitialState:
    """What is known at the start.

    Attributes:
        T_world_body: initial pose, shape (4, 4).
        cov_xy_yaw: its (x_m, y_m, yaw_rad) covariance, shape (3, 3).
        velocity_world_mps: initial velocity in the world frame, shape (3,), or None when unknown.
        velocity_sigma_mps: sigma of the initial velocity (large when it is unknown).
    """

    T_world_body: np.ndarray
    cov_xy_yaw: np.ndarray
    velocity_world_mps: np.ndarray | None = None
    velocity_sigma_mps: float = 10.0


@dataclass(frozen=True, eq=False)
class StateEstimate:
    """An estimate at one time.

    Attributes:
        t_s: time, seconds.
        T_world_body: shape (4, 4).
        cov_xy_yaw: covariance of (x_m, y_m, yaw_rad), shape (3, 3).
        velocity_world_mps: shape (3,).
    """

    t_s: float
    T_world_body: np.ndarray
    cov_xy_yaw: np.ndarray
    velocity_world_mps: np.ndarray

    @property
    def xy_yaw(self) -> np.ndarray:
        """(x_m, y_m, yaw_rad), shape (3,)."""
        return xy_yaw_of_T(self.T_world_body)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Estimates over time.

    Attributes:
        t_s: shape (N,).
        T_world_body: shape (N, 4, 4).
        cov_xy_yaw: shape (N, 3, 3).
        label: estimator name, e.g. ``ekf``.
    """

    t_s: np.ndarray
    T_world_body: np.ndarray
    cov_xy_yaw: np.ndarray
    label: str = ""

    @staticmethod
    def from_states(states: Sequence[StateEstimate], label: str = "") -> Trajectory:
        if not states:
            return Trajectory(np.zeros(0), np.zeros((0, 4, 4)), np.zeros((0, 3, 3)), label)
        return Trajectory(
            np.array([s.t_s for s in states]),
            np.stack([s.T_world_body for s in states]),
            np.stack([s.cov_xy_yaw for s in states]),
            label,
        )

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def xy_yaw(self) -> np.ndarray:
        """(x_m, y_m, yaw_rad) per epoch, shape (N, 3)."""
        return xy_yaw_of_T(self.T_world_body)


class Estimator(abc.ABC):
    """Base class of every estimator; see the module docstring for the call sequence."""

    #: short name used in outputs (``ekf``, ``isam2``, ``batch``, ``imu_only``)
    name: str = "estimator"
    #: takes relative motions between epochs (:meth:`mark_motion_anchor`, :meth:`add_motion`)
    measures_motion: ClassVar[bool] = False

    @abc.abstractmethod
    def initialize(self, t0_s: float, initial: InitialState) -> None: ...

    @abc.abstractmethod
    def add_imu(self, samples: ImuSamples) -> None: ...

    @abc.abstractmethod
    def predict(self, t_s: float) -> StateEstimate: ...

    @abc.abstractmethod
    def step(self, t_s: float, measurement: PoseMeasurement | None = None) -> StateEstimate: ...

    @abc.abstractmethod
    def causal_trajectory(self) -> Trajectory: ...

    def final_trajectory(self) -> Trajectory:
        """The final estimate over all epochs; filters return the causal trajectory."""
        return self.causal_trajectory()

    def statistics(self) -> dict:
        """JSON-ready statistics of the run so far (update times, rejections, solver iterations). Keys shared by
        the estimators that gate: ``rejected`` and ``resets`` (counts), ``rejected_t_s``."""
        return {}

    def relocalize(self, cov_xy_yaw: np.ndarray) -> None:  # noqa: B027 (an optional hook, a no-op by default)
        """The caller lost track and a wide search found the vehicle again: the next :meth:`step`'s measurement
        is judged against the prediction with its (x, y, yaw) covariance widened by ``cov_xy_yaw`` (world frame,
        shape (3, 3); the wide search's prior), so that a prediction gone wrong under a small covariance (the
        loss the caller's consistency checks revealed) does not gate out the registration that found the
        vehicle. Estimators without a gate ignore it."""

    def mark_motion_anchor(self) -> None:
        """The epoch just stepped is where the next relative motion (:meth:`add_motion`) starts."""
        raise NotImplementedError(f"{self.name} does not take relative motions (measures_motion is False)")

    def add_motion(self, motion: RelativeMotion) -> None:
        """The body's motion from the anchor epoch to the next :meth:`step`'s epoch, used in that step; dropped
        when the estimator restarted in between (its anchor is gone)."""
        raise NotImplementedError(f"{self.name} does not take relative motions (measures_motion is False)")


class PendingMotion:
    """The bookkeeping every estimator that takes relative motions shares: the anchor the next motion may start
    at, and the motion once given, until the step at its end takes it.

    ``anchor`` is the estimator's own handle of the anchor epoch (an epoch index, or None).
    """

    _TOL_S = 1e-6  # a motion's times match an epoch's within this

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        """No anchor (the estimator restarted): a motion given now is dropped."""
        self.anchor, self.t_anchor_s, self.motion = None, None, None

    def mark(self, t_s: float, anchor=None) -> None:
        """The epoch at ``t_s`` (handle ``anchor``) is where the next motion may start."""
        self.anchor, self.t_anchor_s, self.motion = anchor, float(t_s), None

    def offer(self, motion: RelativeMotion) -> bool:
        """Keeps ``motion`` when it starts at the anchor; returns whether it was kept."""
        if self.t_anchor_s is None or abs(self.t_anchor_s - motion.t_from_s) > self._TOL_S:
            return False
        self.motion = motion
        return True

    def take(self, t_s: float) -> RelativeMotion | None:
        """The motion ending at ``t_s``, if one was kept (a kept motion is consumed either way)."""
        motion, self.motion = self.motion, None
        return motion if motion is not None and abs(motion.t_to_s - t_s) <= self._TOL_S else None


def epoch_times(measurements: Sequence[PoseMeasurement], extra_t_s: np.ndarray | None = None) -> np.ndarray:
    """Sorted unique epoch times: every measurement time plus ``extra_t_s`` (e.g. evaluation times)."""
    t = np.array([m.t_s for m in measurements], dtype=np.float64)
    if extra_t_s is not None:
        t = np.concatenate([t, np.asarray(extra_t_s, np.float64)])
    return np.unique(t)


def run_estimator(
    estimator: Estimator,
    imu: ImuSamples,
    measurements: Sequence[PoseMeasurement],
    initial: InitialState,
    t0_s: float,
    extra_epochs_t_s: np.ndarray | None = None,
    progress: bool = False,
    motions: Sequence[RelativeMotion] = (),
) -> tuple[Trajectory, Trajectory]:
    """Feeds IMU and measurements to ``estimator`` in time order, through the epoch driver
    (:class:`geoloc.estimation.driver.EpochDriver`) with the drive's measurements as the source.

    Epochs are every measurement time, every relative motion's start and end (when the estimator takes them) and
    every ``extra_epochs_t_s`` after ``t0_s``; IMU samples are handed over up to each epoch before it is stepped,
    so the estimator is causal by construction. A motion's anchor is marked after the step at its start and the
    motion is added before the step at its end.

    Returns:
        (causal trajectory, final trajectory).

    Raises:
        EstimationError: the estimator failed (a solver error) or produced a non-finite pose; the message names
            the estimator, the epoch and the last inputs before it.
    """
    from geoloc.estimation.driver import EpochDriver
    from geoloc.progress import progress_bar

    by_time: dict[float, PoseMeasurement] = {}
    for m in measurements:
        by_time[float(m.t_s)] = m
    motions = [mo for mo in motions if mo.t_from_s >= t0_s] if motions and estimator.measures_motion else []
    starts = {float(mo.t_from_s) for mo in motions}
    ends = {float(mo.t_to_s): mo for mo in motions}
    extra = [np.asarray(extra_epochs_t_s, np.float64)] if extra_epochs_t_s is not None else []
    if motions:
        extra.append(np.array(sorted(starts | set(ends)), np.float64))
    epochs = epoch_times(measurements, np.concatenate(extra) if extra else None)
    epochs = epochs[epochs > t0_s]
    driver = EpochDriver(estimator, initial, t0_s)
    driver.push_imu(imu)
    if float(t0_s) in starts:
        driver.mark_motion_anchor()
    for t in progress_bar(epochs, desc=estimator.name, unit="epoch", enabled=progress, leave=False):
        if float(t) in ends:
            driver.add_motion(ends[float(t)])
        driver.step(float(t), by_time.get(float(t)))
        if float(t) in starts:
            driver.mark_motion_anchor()
    return driver.trajectories()


class EstimationError(RuntimeError):
    """An estimator that failed or produced a non-finite state (the message names the epoch and last inputs)."""
