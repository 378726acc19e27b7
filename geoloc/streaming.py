"""The closed loop for online use: a vehicle's software pushes IMU samples and frames as they arrive, and gets
after each frame the current pose with its covariance and its latitude, longitude and bearing.

:class:`StreamingTracker` is the loop of :mod:`geoloc.tracking` (predict -> crop -> register -> calibrate ->
update, lost track and recovery, lidar odometry between registered frames) one frame at a time;
:func:`geoloc.tracking.track` drives it over a recorded drive, so ``geoloc track``, ``compare`` and the demo run
exactly what a vehicle runs. It feeds its estimator through the one epoch driver
(:class:`geoloc.estimation.driver.EpochDriver`), as :func:`geoloc.estimation.interface.run_estimator` does with a
drive's own measurements: the same IMU hand-over, time checks and failure messages. Typical use::

    tracker = StreamingTracker(estimator, FrameRegistrar.live(model, rig, anchor, tiles), initial, t0_s)
    for message in vehicle:
        if message.is_imu:
            tracker.push_imu(ImuSamples(t_s, accel_mps2, gyro_radps))   # (N,), (N, 3), (N, 3)
        else:
            out = tracker.push_frame(LiveFrame(index, t_s, images, scan))
            print(out.lat_deg, out.lon_deg, out.bearing_deg, out.sigma_east_m, out.latency_s)

Order: push the IMU samples up to a frame's time before the frame (the estimator integrates what it has; the
frame's epoch is stepped with the samples at or before its time). Frames and :meth:`StreamingTracker.advance`
epochs must come in increasing time.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from geoloc.estimation.driver import EpochDriver
from geoloc.estimation.gating import chi2_quantile, position_sigma_m
from geoloc.estimation.interface import Estimator, InitialState, StateEstimate
from geoloc.geometry import compose_xy_yaw, inv_T, relative_xy_yaw
from geoloc.io.geo_outputs import geo_rows
from geoloc.odometry import scan_odometry
from geoloc.tracking import FrameRegistrar, RegistrationRecord, TrackEvent, TrackingResult
from geoloc.types import Frame, ImuSamples, LiveFrame, RelativeMotion

__all__ = ["TrackOutput", "StreamingTracker"]

log = logging.getLogger("geoloc.tracking")


@dataclass(frozen=True, eq=False)
class TrackOutput:
    """The tracker's answer after a frame (or an :meth:`StreamingTracker.advance`).

    Attributes:
        t_s: the epoch.
        T_world_body: the current pose in the drive's local world frame, shape (4, 4).
        cov_xy_yaw: its (x_m, y_m, yaw_rad) covariance, shape (3, 3).
        lat_deg, lon_deg: WGS84, through the geo anchor.
        bearing_deg: clockwise from north, [0, 360).
        sigma_east_m, sigma_north_m, sigma_bearing_deg: 1-sigma uncertainties (from ``cov_xy_yaw``).
        registration: the frame's registration attempt (None for an epoch without a frame).
        lost: whether the tracker counts itself lost after this epoch.
        latency_s: wall time from the call to the answer (reading, registration, odometry, the estimator's step).
    """

    t_s: float
    T_world_body: np.ndarray
    cov_xy_yaw: np.ndarray
    lat_deg: float
    lon_deg: float
    bearing_deg: float
    sigma_east_m: float
    sigma_north_m: float
    sigma_bearing_deg: float
    registration: RegistrationRecord | None
    lost: bool
    latency_s: float


class StreamingTracker:
    """The closed loop of one estimator, fed as the data arrives (module docstring).

    Args:
        estimator: a causal estimator (the EKF, online iSAM2; it is initialised here).
        registrar: registers a frame at a prior (its rig, geo anchor, tiles, model and loop config).
        initial: the initial state at ``t0_s``.
        t0_s: start time; IMU samples before it are dropped.
    """

    def __init__(self, estimator: Estimator, registrar: FrameRegistrar, initial: InitialState, t0_s: float):
        self.estimator = estimator
        self.registrar = registrar
        self.t0_s = float(t0_s)
        cfg = registrar.cfg
        self._lost_cfg = cfg.lost
        n = cfg.lost.search_n_sigma
        self._wide_cov = np.diag([(cfg.lost.wide_search_radius_m / n) ** 2] * 2
                                 + [(math.radians(cfg.lost.wide_max_rotation_deg) / n) ** 2])  # fmt: skip
        self._max_sigma_m = registrar.max_position_sigma_m
        self._floor = cfg.prior_floor_cov()
        self._odo_cfg = cfg.odometry
        self._use_odometry = cfg.odometry.enabled and estimator.measures_motion and registrar.drive.rig is not None
        self._driver = EpochDriver(estimator, initial, self.t0_s)  # IMU buffer, epochs, failures
        self.records: list[RegistrationRecord] = []
        self.events: list[TrackEvent] = []
        self.lost = False
        self._rejections = 0
        self._nis: list[tuple[float, int]] = []  # (NIS, measured dof) of the recent accepted registrations
        self._recent: list[bool] = []  # rejected or not, the last nis_window registrations (not while lost)
        self._odometry, self._growth = None, np.zeros((3, 3))  # the predicted motion chained between frames
        self._last: StateEstimate | None = None  # the state at the last frame
        self.motions: list[RelativeMotion] = []
        self.motion_failures: list[tuple[float, str]] = []
        self.odometry_s = 0.0
        self.latencies_s: list[float] = []
        self._scan_prev: tuple[float, np.ndarray] | None = None
        self._wall_s = 0.0
        self._anchor = registrar.drive.anchor

    # ------------------------------------------------------------------ input

    def push_imu(self, samples: ImuSamples) -> None:
        """Adds IMU samples (IMU frame, time-ordered, after those pushed before; those before ``t0_s`` dropped)."""
        self._driver.push_imu(samples)

    # ------------------------------------------------------------------ epochs

    def advance(self, t_s: float) -> TrackOutput:
        """Steps the estimator to ``t_s`` with the IMU alone (the pose at a time between frames)."""
        t0 = time.perf_counter()
        state = self._driver.step(float(t_s), None)
        self._wall_s += time.perf_counter() - t0
        return self._output(state, None, time.perf_counter() - t0)

    def push_frame(self, frame: Frame | LiveFrame) -> TrackOutput:
        """Registers a frame against the aerial imagery at the estimator's prediction, updates the estimator with
        it when the calibration accepts it, adds the lidar odometry since the last frame, and answers.

        Faults (missing or unreadable sensor data, a prior outside the imagery) never raise: the registration is
        recorded as skipped and the estimator goes on with the IMU.

        Raises:
            ValueError: the frame is not after the last epoch.
            EstimationError: the estimator failed.
        """
        t0 = time.perf_counter()
        t = float(frame.t_s)
        self._driver.require_after(t)
        pred = self._driver.predict(t)
        self._check_lost(t, pred)
        prior_cov = np.array(pred.cov_xy_yaw, np.float64) + self._floor
        if self.lost:  # the prediction is not to be trusted: widen the prior's window to the wide search
            prior_cov = prior_cov + self._wide_cov
        last = self._last
        if last is None:
            self._odometry = np.array(pred.xy_yaw, np.float64)
        else:
            self._odometry = compose_xy_yaw(self._odometry, relative_xy_yaw(last.xy_yaw, pred.xy_yaw))
            d = np.asarray(pred.cov_xy_yaw) - np.asarray(last.cov_xy_yaw)
            w, V = np.linalg.eigh(0.5 * (d + d.T))
            self._growth = self._growth + (V * np.clip(w, 0.0, None)) @ V.T
        rec = self.registrar.register(frame, pred.xy_yaw, prior_cov, self.lost, self._odometry, self._growth)
        self.records.append(rec)
        was_lost = self.lost
        m = self._book(t, frame, rec)
        if was_lost and m is not None and self._lost_cfg.relocalize:
            self._driver.relocalize(self._wide_cov)  # judged against the same widened prior as the search
        scan = None
        if self._use_odometry:
            t1 = time.perf_counter()
            scan = _read_points(self.registrar, frame)
            if self._scan_prev is not None and scan is not None and last is not None:
                motion = scan_odometry(self._scan_prev[1], scan, self._scan_prev[0], t,
                                       self.registrar.drive.rig.T_body_lidar,
                                       inv_T(last.T_world_body) @ pred.T_world_body, self._odo_cfg)  # fmt: skip
                if isinstance(motion, RelativeMotion):
                    self._driver.add_motion(motion)
                    self.motions.append(motion)
                else:
                    self.motion_failures.append((t, motion))
                    log.debug("%s: no lidar odometry to t=%.2f s: %s", self.estimator.name, t, motion)
            self.odometry_s += time.perf_counter() - t1
        state = self._driver.step(t, m)
        self._last = state
        if self._use_odometry:
            self._scan_prev = None if scan is None else (t, scan)
            self._driver.mark_motion_anchor()
        latency = time.perf_counter() - t0
        self.latencies_s.append(latency)
        self._wall_s += latency
        return self._output(state, rec, latency)

    def _check_lost(self, t: float, pred: StateEstimate) -> None:
        cfg = self._lost_cfg
        sigma_m = position_sigma_m(pred.cov_xy_yaw)
        why = None
        if sigma_m > self._max_sigma_m:
            why = f"position sigma {sigma_m:.1f} m"
        elif self._rejections >= cfg.max_rejections:
            why = f"{self._rejections} registrations rejected in a row"
        elif len(self._recent) >= cfg.nis_window and 2 * sum(self._recent) > len(self._recent):
            why = f"{sum(self._recent)} of the last {len(self._recent)} registrations rejected"
        elif len(self._nis) >= cfg.nis_window:
            total, dof = sum(v for v, _ in self._nis), sum(d for _, d in self._nis)
            limit = chi2_quantile(cfg.nis_probability, dof)
            if total > limit:
                why = f"registrations inconsistent: NIS {total:.1f} over {len(self._nis)} (dof {dof}) > {limit:.1f}"
        if not self.lost and why is not None:
            self.lost = True
            self._nis.clear()
            self._recent.clear()
            self.events.append(TrackEvent(t, "lost", why))
            log.info("%s: lost track at t=%.2f s (%s)", self.estimator.name, t, why)

    def _book(self, t: float, frame, rec: RegistrationRecord):
        """Counts a registration attempt towards the lost rules; returns its measurement when accepted."""
        cfg = self._lost_cfg
        c = rec.calibrated
        if c is not None and not self.lost and rec.status == "accepted":
            self._nis.append((c.mahalanobis_sq, max(1, 3 - c.unmeasured)))
            del self._nis[: -cfg.nis_window]
        if rec.status != "skipped" and not self.lost:
            self._recent.append(rec.status == "rejected")
            del self._recent[: -cfg.nis_window]
        if rec.status == "skipped":
            log.warning("%s: frame %d not registered: %s", self.estimator.name, frame.index, rec.reason)
            return None
        if rec.status == "rejected":
            self._rejections += 1
            return None
        self._rejections = 0
        if self.lost:
            self.lost = False
            self._nis.clear()
            self.events.append(TrackEvent(t, "recovered", "registration accepted"))
            log.info("%s: recovered at t=%.2f s", self.estimator.name, t)
        return rec.measurement

    def _output(self, state: StateEstimate, rec: RegistrationRecord | None, latency_s: float) -> TrackOutput:
        cov = np.asarray(state.cov_xy_yaw, np.float64)
        _, lat, lon, bearing, s_east, s_north, s_bearing = geo_rows(self._anchor, [state.t_s], state.T_world_body[None],
                                                                   cov[None])[0]  # fmt: skip
        return TrackOutput(state.t_s, state.T_world_body, cov, float(lat), float(lon), float(bearing), float(s_east),
                           float(s_north), float(s_bearing), rec, self.lost, latency_s)  # fmt: skip

    # ------------------------------------------------------------------ result

    def result(self) -> TrackingResult:
        """The trajectories (causal and final), every registration attempt, every loss and recovery so far."""
        causal, final = self._driver.trajectories()
        return TrackingResult(
            causal=causal,
            final=final,
            records=tuple(self.records),
            events=tuple(self.events),
            wall_s=self._wall_s,
            motions=tuple(self.motions),
            motion_failures=tuple(self.motion_failures),
            odometry_s=self.odometry_s,
            latencies_s=tuple(self.latencies_s),
        )


def _read_points(registrar: FrameRegistrar, frame) -> np.ndarray | None:
    """The frame's lidar points (lidar frame, (N, 3)), or None when the scan is missing or unreadable."""
    if not frame.has_scan:
        return None
    try:
        return registrar.load_scan(frame).points_lidar
    except (OSError, ValueError, KeyError):
        return None
