"""The closed loop (paper III-E and III-F): predict -> crop -> register -> calibrate -> update.

For every registered frame the estimator's own prediction (never the ground truth) centres and turns the aerial
crop; the frame's images and lidar scan are registered against it (:class:`geoloc.model.registration.Registrator`),
the score volume is calibrated with the prediction as the prior (:mod:`geoloc.calibration`), and an accepted
registration updates the estimator as a :class:`~geoloc.types.PoseMeasurement`. Any estimator behind
:class:`geoloc.estimation.interface.Estimator` runs this loop: the EKF, online iSAM2, or a batch smoother stepped
causally.

Lost track: the tracker is *lost* when its own consistency says so: the recent registrations disagree with its
predictions more than their covariances allow (the sum of the last ``lost.nis_window`` accepted registrations'
normalised innovations squared above the chi-square quantile ``lost.nis_probability`` of their measured degrees
of freedom; rejected ones do not count there, so that two outliers the gate caught do not make a right
prediction lost), or most of the last ``lost.nis_window`` registrations were rejected, or
``lost.max_rejections`` registrations in a row were rejected, or the prediction's position sigma exceeds
``lost.max_position_sigma_m`` (an along-road sigma grows there when the frames cannot see along the road). Lost,
it registers with a wider search (translations and rotations, :class:`LostConfig`) and a prior widened by that
search, until a registration is accepted (*recovered*); while lost only registrations that measure the position
in both directions are accepted (a crop centred on the wrong stretch of a road still fits across it, at that
stretch's heading). Every loss and recovery is an event of the result.

Faults never stop the loop: a frame without a scan or images, an image that does not decode, a prior outside the
aerial imagery are recorded (status ``skipped`` with the reason) and the estimator goes on with the IMU.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from geoloc.aerial import TileSource
from geoloc.calibration import CalibratedRegistration, CalibrationConfig, calibrate_volume
from geoloc.config import load_config
from geoloc.estimation.interface import Estimator, InitialState, Trajectory
from geoloc.geo import LocalFrame
from geoloc.odometry import LidarOdometryConfig
from geoloc.progress import progress_bar
from geoloc.types import Drive, Frame, ImuSamples, LidarScan, LiveFrame, PoseMeasurement, RelativeMotion

if TYPE_CHECKING:  # geoloc.model imports torch; the configs here load without it (the CLI starts fast)
    from geoloc.model.config import ModelConfig
    from geoloc.model.registration import RegistrationModel

__all__ = [
    "LostConfig",
    "TrackingConfig",
    "RegistrationRecord",
    "TrackEvent",
    "TrackingResult",
    "FrameRegistrar",
    "track",
    "registration_frames",
    "load_tracking_config",
]

log = logging.getLogger(__name__)


@dataclass
class LostConfig:
    """When the tracker counts itself lost, and how it searches then.

    Attributes:
        max_position_sigma_m: lost when the prediction's largest position sigma exceeds this; None (default):
            the normal search's radius (the model's ``search_radius_m``) over ``search_n_sigma``, so that lost
            means "the search no longer covers the prediction's ``search_n_sigma`` sigmas".
        search_n_sigma: how many sigmas of the prior a search spans: sets the lost threshold above and, while
            lost, the prior's widening (the wide search's radius and rotation range over it).
        max_rejections: lost after this many rejected registrations in a row.
        nis_window: lost when the normalised innovations squared of the last this many accepted registrations
            sum to more than ...
        nis_probability: ... the chi-square quantile of this probability for their measured degrees of freedom.
        wide_search_radius_m: translations searched while lost, each axis.
        wide_n_rotations: rotation hypotheses while lost ...
        wide_max_rotation_deg: ... from -max to +max, evenly spaced.
        relocalize: hand the registration that ends a loss of track to the estimator with the wide search's
            widening (:meth:`~geoloc.estimation.interface.Estimator.relocalize`), so that its own gate judges it
            against the prior the search used. False (default): against the estimator's own covariance. Measured
            (README, "What moves the causal estimators on rural roads"): it rescues drives whose estimator is lost
            with a small covariance, and it breaks drives whose estimator was right while the wide search
            accepted a look-alike stretch (held-out rural_6103, with ``wide_min_prominence`` 0.4: EKF 0.35 -> 4.54 m,
            online iSAM2 0.54 -> 38.5 m).
        wide_min_prominence: while lost, a registration's best score must stand at least this far above its
            volume's median; None (default): the calibration's ``min_prominence``, as for the normal search. The
            wide search tries about 16 times as many translations, and a false peak reaches a given prominence
            more often (docs/tracking.md: 0.4 turned away 11 of 16 wrong wide registrations on development
            drives, and 2 of 938 right ones); 0.4 was measured in the loop only together with ``relocalize``.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "max_position_sigma_m": ">0",
        "search_n_sigma": ">0",
        "max_rejections": ">=1",
        "nis_window": ">=1",
        "nis_probability": "(0, 1)",
        "wide_search_radius_m": ">0",
        "wide_n_rotations": ">=1",
        "wide_max_rotation_deg": ">=0",
        "wide_min_prominence": "[0, 2]",
    }

    max_position_sigma_m: float | None = None
    search_n_sigma: float = 3.0
    max_rejections: int = 5
    nis_window: int = 5
    nis_probability: float = 0.999
    wide_search_radius_m: float = 24.0
    wide_n_rotations: int = 41
    wide_max_rotation_deg: float = 20.0
    relocalize: bool = False
    wide_min_prominence: float | None = None


@dataclass
class SecondPassConfig:
    """Re-registration around a smoother's trajectory (geoloc.experiment.closed_loop.reregister).

    Attributes:
        match_s: a frame is registered again at the trajectory's nearest epoch when it is within this.
        min_sigma_m: where the smoother gives no covariance, the prior is the loop's floor but at least this ...
        min_sigma_deg: ... and this for the heading.
    """

    RANGES: ClassVar[dict[str, str]] = {"match_s": ">=0", "min_sigma_m": ">0", "min_sigma_deg": ">0"}

    match_s: float = 0.05
    min_sigma_m: float = 1.0
    min_sigma_deg: float = 1.0


@dataclass
class TrackingConfig:
    """The closed loop (``configs/tracking.yaml``).

    Attributes:
        register_every_n: register every n-th frame that has sensor data (the others are epochs without one).
        prior_floor_sigma_m: added (as a variance, each axis) to the prediction's covariance before it becomes the
            calibration's prior: consecutive registrations of one road share their errors, which no estimator
            models, so its covariance is overconfident; a prior tighter than the truth would pull each
            registration onto the prediction and confirm it (0: the prediction's covariance as it is, the paper).
        prior_floor_sigma_deg: the same for the heading.
        accumulate_s: the earlier frames of the last this many seconds are accumulated into each registration's
            grid, moved by the estimator's predicted motion between registrations (None: the model's own
            ``accumulate_s``, what it was trained with; 0: single frames).
        shared_frames_once: an accumulated registration's R is multiplied by the number of frames in its grid,
            so that a frame's information counts about once over the consecutive registrations that share it
            (their errors are correlated; fused as independent they confirm one another). No effect on single
            frames.
        calibration: score volume -> measurement.
        lost: losing and recovering track.
        odometry: lidar odometry between consecutive registered frames, for estimators that take relative
            motions (:attr:`~geoloc.estimation.interface.Estimator.measures_motion`).
        second_pass: re-registration around a smoother's trajectory.
        source_loop: the causal estimator whose closed loop registers the frames for a smoother that cannot run
            a loop itself (batch) when the run has no causal estimator of its own (``geoloc smooth``), and the
            loop preferred on a tie (geoloc.experiment.closed_loop).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "register_every_n": ">=1",
        "prior_floor_sigma_m": ">=0",
        "prior_floor_sigma_deg": ">=0",
        "accumulate_s": ">=0",
    }

    register_every_n: int = 1
    prior_floor_sigma_m: float = 1.0
    prior_floor_sigma_deg: float = 1.0
    accumulate_s: float | None = None
    shared_frames_once: bool = True
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    lost: LostConfig = field(default_factory=LostConfig)
    odometry: LidarOdometryConfig = field(default_factory=LidarOdometryConfig)
    second_pass: SecondPassConfig = field(default_factory=SecondPassConfig)
    source_loop: str = "isam2"

    def prior_floor_cov(self) -> np.ndarray:
        """The floor as an (x_m, y_m, yaw_rad) covariance, shape (3, 3)."""
        return np.diag([self.prior_floor_sigma_m**2] * 2 + [math.radians(self.prior_floor_sigma_deg) ** 2])


def load_tracking_config(path: str | None = "tracking.yaml", overrides: Sequence[str] = ()) -> TrackingConfig:
    """``configs/tracking.yaml`` over ``configs/calibration.yaml`` (its ``calibration`` section), then overrides."""
    return load_config(TrackingConfig, path, overrides, sections={"calibration": "calibration.yaml"})


@dataclass(frozen=True, eq=False)
class RegistrationRecord:
    """One registration attempt of the loop.

    Attributes:
        t_s: the frame's time.
        frame: the frame's number.
        wide: registered with the wide (lost) search.
        prior_xy_yaw: the prediction the crop was taken at (x_m, y_m, yaw_rad), world frame, shape (3,).
        prior_cov: the covariance the calibration used as the prior's (widened while lost), shape (3, 3).
        status: ``accepted``, ``rejected`` (by the calibration's heuristic) or ``skipped`` (a fault).
        reason: why it was rejected or skipped.
        calibrated: the calibrated registration (None when skipped).
        elapsed_s: reading, networks, matching and calibration.
        accumulated: earlier frames accumulated into the registration's grid.
        fusion_scale: the calibrated covariance is multiplied by this where the registration is fused
            (``tracking.shared_frames_once``: an accumulated registration shares its frames with its neighbours);
            ``calibrated.cov`` stays the calibration's, the one its coverage is judged by.
    """

    t_s: float
    frame: int
    wide: bool
    prior_xy_yaw: np.ndarray
    prior_cov: np.ndarray
    status: str
    reason: str = ""
    calibrated: CalibratedRegistration | None = None
    elapsed_s: float = 0.0
    accumulated: int = 0
    fusion_scale: float = 1.0

    @property
    def measurement(self) -> PoseMeasurement | None:
        """The measurement an estimator is updated with (None unless accepted)."""
        c = self.calibrated
        if self.status != "accepted" or c is None:
            return None
        return PoseMeasurement(self.t_s, c.xy_yaw[:2], float(c.xy_yaw[2]), c.cov * self.fusion_scale, "registration")


@dataclass(frozen=True)
class TrackEvent:
    """A loss or recovery of track: ``kind`` is ``lost`` or ``recovered``, ``t_s`` when, ``reason`` why."""

    t_s: float
    kind: str
    reason: str


@dataclass(frozen=True, eq=False)
class TrackingResult:
    """What the loop produced.

    Attributes:
        causal: the estimator's causal trajectory; final: its final (smoothed) trajectory.
        records: every registration attempt, time-ordered.
        events: losses and recoveries.
        wall_s: the whole loop.
        motions: the relative motions (lidar odometry) the estimator was given.
        motion_failures: (t_s, why) of every frame whose odometry gave no motion.
        odometry_s: time spent in lidar odometry (reading the scans included).
        latencies_s: per frame, the wall time from the frame to the answer (registration, odometry, update).
    """

    causal: Trajectory
    final: Trajectory
    records: tuple[RegistrationRecord, ...]
    events: tuple[TrackEvent, ...]
    wall_s: float
    motions: tuple[RelativeMotion, ...] = ()
    motion_failures: tuple[tuple[float, str], ...] = ()
    odometry_s: float = 0.0
    latencies_s: tuple[float, ...] = ()

    @property
    def measurements(self) -> tuple[PoseMeasurement, ...]:
        """The accepted registrations as measurements (what a smoother of the same drive can reuse)."""
        return tuple(m for m in (r.measurement for r in self.records) if m is not None)

    def counts(self) -> dict:
        """Attempts by status, losses and recoveries, and whether the loop ended lost."""
        status = [r.status for r in self.records]
        kinds = [e.kind for e in self.events]
        return {
            "registrations": len(status),
            "accepted": status.count("accepted"),
            "rejected": status.count("rejected"),
            "skipped": status.count("skipped"),
            "wide": sum(r.wide for r in self.records),
            "losses": kinds.count("lost"),
            "recoveries": kinds.count("recovered"),
            "ended_lost": bool(kinds and kinds[-1] == "lost"),
            "seconds_per_registration": float(np.mean([r.elapsed_s for r in self.records])) if status else None,
            "motions": len(self.motions),
            "motion_failures": len(self.motion_failures),
            "seconds_per_odometry": self.odometry_s / max(len(self.motions) + len(self.motion_failures), 1),
            "latency_mean_s": float(np.mean(self.latencies_s)) if self.latencies_s else None,
            "latency_p95_s": float(np.percentile(self.latencies_s, 95)) if self.latencies_s else None,
        }


def _wide_config(cfg: ModelConfig, lost: LostConfig) -> ModelConfig:
    """The model config of the wide search: a larger crop (the networks are convolutional), more rotations."""
    search_px = int(math.ceil(lost.wide_search_radius_m / cfg.mpp))
    return replace(
        cfg,
        aerial_size_px=cfg.grid_size_px + 2 * search_px,
        search_radius_m=lost.wide_search_radius_m,
        n_rotations=lost.wide_n_rotations,
        max_rotation_deg=lost.wide_max_rotation_deg,
        rotation_power=1.0,
    )


class FrameRegistrar:
    """A frame and a prior -> a calibrated registration, or why there is none.

    Args:
        model: the registration model (``None`` with ``method='ncc'``).
        model_cfg: its config.
        drive: the drive whose frames are registered (its rig and geo anchor are used).
        tiles: the drive's aerial imagery.
        cfg: the loop's config (calibration, wide search).
        method: ``learned`` or ``ncc``.
        device: where the networks run.
    """

    def __init__(
        self,
        model: RegistrationModel | None,
        model_cfg: ModelConfig,
        drive: Drive,
        tiles: TileSource,
        cfg: TrackingConfig | None = None,
        method: str = "learned",
        device: str = "cpu",
    ):
        from geoloc.model.accumulation import FrameWindow
        from geoloc.model.registration import Registrator

        if drive.rig is None or drive.anchor is None:
            raise ValueError(f"{drive.root or drive.name}: registration needs the rig calibration and the geo anchor")
        self.cfg = cfg or TrackingConfig()
        self.drive = drive
        self.tiles = tiles
        self.frame_local = LocalFrame(drive.anchor)
        self.normal = Registrator(model, model_cfg, method=method, device=device)
        self.wide = Registrator(model, _wide_config(model_cfg, self.cfg.lost), method=method, device=device)
        acc_s = model_cfg.accumulate_s if self.cfg.accumulate_s is None else self.cfg.accumulate_s
        self.window = FrameWindow(acc_s, model_cfg.accumulate_max_frames)
        self._scan: tuple[int, LidarScan] | None = None  # the last frame's scan: registration and odometry read it

    @property
    def max_position_sigma_m(self) -> float:
        """The lost threshold on the prediction's position sigma (``lost.max_position_sigma_m``, or the normal
        search's radius over ``lost.search_n_sigma``)."""
        lost = self.cfg.lost
        if lost.max_position_sigma_m is not None:
            return float(lost.max_position_sigma_m)
        return float(self.normal.cfg.search_radius_m) / lost.search_n_sigma

    @classmethod
    def live(cls, model: RegistrationModel, rig, anchor, tiles: TileSource, cfg: TrackingConfig | None = None,
             device: str = "cpu") -> FrameRegistrar:  # fmt: skip
        """A registrar for live frames of a vehicle with this rig (:class:`geoloc.types.Rig`) and geo anchor
        (the origin of its local world frame, :class:`geoloc.geo.GeoAnchor`), with the learned model."""
        return cls(model, model.cfg, Drive(name="live", rig=rig, anchor=anchor), tiles, cfg, device=device)

    def load_scan(self, frame: Frame | LiveFrame) -> LidarScan:
        """The frame's lidar scan, read once for both its registration and the loop's lidar odometry.

        Raises:
            KeyError: the frame has no scan; OSError, ValueError: it cannot be read.
        """
        if self._scan is None or self._scan[0] != frame.index:
            self._scan = (frame.index, frame.load_scan())
        return self._scan[1]

    def prepare(self, frame: Frame, prior_xy_yaw: np.ndarray, wide: bool = False):
        """Reads a frame and crops the aerial imagery at the prior: (ground input, crop), or why it cannot be
        registered (a string: missing or unreadable sensor data, no aerial imagery around the prior)."""
        from geoloc.model.lifting import prepare_ground

        cfg = (self.wide if wide else self.normal).cfg
        if not frame.has_scan or not frame.cameras:
            return f"missing {', '.join(frame.missing) or 'sensor data'}"
        try:
            images = {name: frame.load_image(name) for name in frame.cameras}
            ground = prepare_ground(
                images, self.load_scan(frame), self.drive.rig, reach_m=cfg.reach_m, target_pixels=cfg.ground_pixels,
                voxel_m=cfg.voxel_m, max_points=cfg.max_points, rng=np.random.default_rng(frame.index),
            )  # fmt: skip
            crop = self.tiles.crop_local(self.frame_local, *prior_xy_yaw, cfg.mpp, cfg.aerial_size_px)
        except (OSError, ValueError) as e:
            return str(e)
        if crop.valid.mean() < cfg.alpha:
            return f"aerial imagery covers {100 * crop.valid.mean():.0f} % of the crop"
        return ground, crop

    def register(
        self,
        frame: Frame,
        prior_xy_yaw: np.ndarray,
        prior_cov: np.ndarray,
        wide: bool = False,
        odometry_xy_yaw: np.ndarray | None = None,
        growth_cov: np.ndarray | None = None,
    ):
        """Registers one frame with the search centred on ``prior_xy_yaw`` (world) and calibrates it.

        Args:
            frame: the frame.
            prior_xy_yaw: the prediction (x_m, y_m, yaw_rad), world frame; prior_cov: the calibration's prior.
            wide: the wide (lost) search.
            odometry_xy_yaw: the frame's pose in an odometry frame (the estimator's predicted motion chained
                between registrations): with accumulation, earlier frames are moved by it and this one is kept;
                None: this frame alone.
            growth_cov: the odometry's accumulated uncertainty up to this frame (world axes), (3, 3).

        Returns:
            A :class:`RegistrationRecord`; faults (missing or unreadable sensor data, no aerial imagery around the
            prior) give status ``skipped``, never an exception.
        """
        t0 = time.perf_counter()
        reg = self.wide if wide else self.normal
        prior = np.asarray(prior_xy_yaw, np.float64)
        prior_cov = np.asarray(prior_cov, np.float64)

        def skipped(reason: str) -> RegistrationRecord:
            return RegistrationRecord(frame.t_s, frame.index, wide, prior, prior_cov, "skipped", reason,
                                      elapsed_s=time.perf_counter() - t0)  # fmt: skip

        prepared = self.prepare(frame, prior, wide)
        if isinstance(prepared, str):
            return skipped(prepared)
        ground, crop = prepared
        points = reg.lift(ground)
        past, rel_cov = (), None
        if odometry_xy_yaw is not None:
            past, rel_cov = self.window.past(frame.t_s, odometry_xy_yaw, growth_cov, len(points.xy_m))
            self.window.push(frame.t_s, points, odometry_xy_yaw, growth_cov)
        from geoloc.model.registration import PointSet

        vol = reg.volume_of_points(PointSet.concat([points, *past]), crop)
        scores = vol.scores[0].double().cpu().numpy()
        valid = vol.valid[0].cpu().numpy()
        if not valid.any():
            return skipped("no hypothesis overlaps the aerial imagery enough")
        c = calibrate_volume(scores, valid, vol.rotations_deg, vol.mpp, prior, prior_cov, self.cfg.calibration,
                             extra_cov=rel_cov if past else None)  # fmt: skip
        fusion_scale = float(1 + len(past)) if past and self.cfg.shared_frames_once else 1.0
        status, reason = ("accepted" if c.accepted else "rejected"), c.reason
        min_prominence = self.cfg.lost.wide_min_prominence  # None: the calibration's, already applied
        if wide and c.accepted and not c.position_measured:  # lost, the crop may sit on another stretch of road
            status, reason = "rejected", "lost: measures the position in one direction only"
        elif wide and c.accepted and min_prominence is not None and c.prominence < min_prominence:
            status, reason = "rejected", f"lost: prominence {c.prominence:.3f} below lost.wide_min_prominence"
        return RegistrationRecord(frame.t_s, frame.index, wide, prior, prior_cov, status, reason, c,
                                  time.perf_counter() - t0, len(past), fusion_scale)  # fmt: skip


def registration_frames(drive: Drive, t0_s: float, every_n: int) -> list[Frame]:
    """Every ``every_n``-th frame of the drive after ``t0_s`` (frames with missing data included: they are
    attempted and recorded as skipped)."""
    frames = [f for f in drive.frames if f.t_s > t0_s]
    return frames[:: max(1, int(every_n))]


def track(
    estimator: Estimator,
    imu: ImuSamples,
    frames: Sequence[Frame],
    registrar: FrameRegistrar,
    initial: InitialState,
    t0_s: float,
    extra_epochs_t_s: np.ndarray | None = None,
    progress: bool = False,
) -> TrackingResult:
    """Runs the closed loop of one estimator over a recorded drive: the drive's data pushed into a
    :class:`geoloc.streaming.StreamingTracker` as a vehicle would push it.

    Args:
        estimator: any estimator (it is initialised here).
        imu: the drive's IMU samples, time-ordered.
        frames: the frames to register (:func:`registration_frames`), time-ordered.
        registrar: registers a frame at a prior.
        initial: the initial state at ``t0_s``.
        t0_s: start time.
        extra_epochs_t_s: more epochs without a registration (e.g. ground-truth times, for evaluation).
        progress: a progress bar over the epochs.

    Returns:
        The trajectories, every registration attempt and every loss and recovery.

    Raises:
        EstimationError: the estimator failed (as :func:`geoloc.estimation.interface.run_estimator`).
    """
    from geoloc.streaming import StreamingTracker

    t_start = time.perf_counter()
    by_time = {float(f.t_s): f for f in frames if f.t_s > t0_s}
    epochs = np.array(sorted(by_time), np.float64)
    if extra_epochs_t_s is not None:
        epochs = np.unique(np.concatenate([epochs, np.asarray(extra_epochs_t_s, np.float64)]))
    epochs = epochs[epochs > t0_s]
    tracker = StreamingTracker(estimator, registrar, initial, t0_s)
    tracker.push_imu(imu)
    for t in progress_bar(epochs, desc=f"track {estimator.name}", unit="epoch", enabled=progress, leave=False):
        frame = by_time.get(float(t))
        if frame is None:
            tracker.advance(float(t))
        else:
            tracker.push_frame(frame)
    return replace(tracker.result(), wall_s=time.perf_counter() - t_start)
