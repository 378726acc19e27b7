"""Registration of a drive's frames (``geoloc register``): each K-th frame is registered with the search centred
on a prior that is the ground truth moved by a seeded uniform draw (within a disc of ``prior_offset_m``, within
``prior_offset_deg`` of yaw). With accumulation (``accumulate_s`` > 0) the frames of the last seconds (every frame
with sensor data, registered or not) are lifted once each and accumulated into the registered frame's grid, moved
by the ground truth's relative motion with a drawn error of an estimator's (``relative_noise``, per second of
separation). Results are in the drive's world frame, the frame of its ground truth and of the estimators' TUM
files.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geoloc.aerial import TileSource
from geoloc.geo import LocalFrame
from geoloc.geometry import wrap_angle_rad
from geoloc.io.atomic import write_json_atomic, write_text_atomic
from geoloc.io.generic_csv import write_measurements_csv
from geoloc.memory import peak_rss_mb
from geoloc.model.accumulation import noisy_relative_xy_yaw
from geoloc.model.lifting import prepare_ground
from geoloc.model.registration import PointSet, RegistrationResult, Registrator
from geoloc.progress import progress_bar
from geoloc.types import Drive, PoseMeasurement

__all__ = ["DriveRegistration", "draw_prior", "recall_summary", "register_drive", "write_registration_outputs"]

log = logging.getLogger(__name__)


def draw_prior(xy_yaw: np.ndarray, offset_m: float, offset_deg: float, rng: np.random.Generator) -> np.ndarray:
    """The ground truth moved uniformly within a disc of ``offset_m`` and by a uniform yaw within ``offset_deg``."""
    r = offset_m * math.sqrt(rng.random())
    a = rng.uniform(0, 2 * math.pi)
    dyaw = math.radians(rng.uniform(-offset_deg, offset_deg))
    x, y, yaw = (float(v) for v in xy_yaw)
    return np.array([x + r * math.cos(a), y + r * math.sin(a), float(wrap_angle_rad(yaw + dyaw))])


def recall_summary(pos_err_m: np.ndarray, yaw_err_deg: np.ndarray) -> dict:
    """Recall within 1 and 3 m and within 1 and 3 degrees, and median errors."""
    n = len(pos_err_m)
    if n == 0:
        return {"frames": 0}
    return {
        "frames": n,
        "recall_1m": float(np.mean(pos_err_m <= 1.0)),
        "recall_3m": float(np.mean(pos_err_m <= 3.0)),
        "recall_1deg": float(np.mean(yaw_err_deg <= 1.0)),
        "recall_3deg": float(np.mean(yaw_err_deg <= 3.0)),
        "median_pos_err_m": float(np.median(pos_err_m)),
        "median_yaw_err_deg": float(np.median(yaw_err_deg)),
    }


@dataclass(frozen=True, eq=False)
class DriveRegistration:
    """The registrations of a drive.

    Attributes:
        results: one per registered frame, in time order.
        frames: their frame numbers.
        truth: ground-truth (x_m, y_m, yaw_rad) per registered frame, shape (F, 3).
        skipped: frame number -> why it was not registered.
        elapsed_s: wall time of the whole run (reading, preparing, cropping, registering).
        info: what made them (method, model, prior offsets, seed).
    """

    results: tuple[RegistrationResult, ...]
    frames: tuple[int, ...]
    truth: np.ndarray
    skipped: dict[int, str] = field(default_factory=dict)
    elapsed_s: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def pos_err_m(self) -> np.ndarray:
        est = np.array([r.xy_yaw for r in self.results]).reshape(-1, 3)
        return np.linalg.norm(est[:, :2] - self.truth[:, :2], axis=1)

    @property
    def yaw_err_deg(self) -> np.ndarray:
        est = np.array([r.xy_yaw for r in self.results]).reshape(-1, 3)
        return np.abs(np.degrees(wrap_angle_rad(est[:, 2] - self.truth[:, 2])))

    def summary(self) -> dict:
        """Recall within 1/3 m and 1/3 deg, median errors, frames per second (of the whole run, and of the work of one
        frame done alone: its reading, preparing and cropping plus its registration)."""
        out = recall_summary(self.pos_err_m, self.yaw_err_deg)
        n = len(self.results)
        if n:
            out["registration_frames_per_s"] = float(n / sum(r.elapsed_s for r in self.results))
            out["frames_per_s"] = float(n / self.elapsed_s) if self.elapsed_s > 0 else None
        out["skipped"] = len(self.skipped)
        out["peak_memory_mb"] = peak_rss_mb()
        out.update(self.info)
        return out


def register_drive(
    drive: Drive,
    tiles: TileSource,
    registrator: Registrator,
    every_n: int = 1,
    prior_offset_m: float = 8.0,
    prior_offset_deg: float = 5.0,
    seed: int = 0,
    progress: bool = True,
    info: dict | None = None,
    accumulate_s: float = 0.0,
    relative_noise: tuple[float, float] = (0.05, 0.1),
) -> DriveRegistration:
    """Registers every ``every_n``-th frame of a drive that has images, a scan and ground truth.

    ``accumulate_s``: seconds of earlier frames accumulated into each registration (at most the model config's
    ``accumulate_max_frames``); ``relative_noise``: (m per s, deg per s) sigmas of their relative motion's error.

    Frames without a scan, without any image, or whose prior has no aerial imagery are skipped and named in
    ``skipped`` (with the reason); the run goes on.

    Raises:
        ValueError: the drive has no ground truth (the prior is drawn around it), no rig or no geo anchor.
    """
    if drive.ground_truth is None:
        raise ValueError(f"{drive.root}: no ground truth; single-frame registration draws its prior around it")
    if drive.rig is None or drive.anchor is None:
        raise ValueError(f"{drive.root}: registration needs the rig calibration and the geo anchor")
    cfg = registrator.cfg
    frame_local = LocalFrame(drive.anchor)
    gt = drive.ground_truth
    gt_xy_yaw = gt.xy_yaw
    results, frames, truths, skipped = [], [], [], {}
    t_start = time.perf_counter()
    chosen = drive.frames[:: max(1, int(every_n))]
    accumulating = accumulate_s > 0 and cfg.accumulate_max_frames > 0
    lifted: dict[int, tuple[float, np.ndarray, PointSet]] = {}  # frame -> (t_s, truth, points): each lifted once

    def ground_of(f):
        images = {name: f.load_image(name) for name in f.image_paths}
        return prepare_ground(
            images, f.load_scan(), drive.rig, reach_m=cfg.reach_m, target_pixels=cfg.ground_pixels,
            voxel_m=cfg.voxel_m, max_points=cfg.max_points, rng=np.random.default_rng(f.index),
        )  # fmt: skip

    def past_of(f, truth, rng) -> tuple[PointSet, ...]:
        """The earlier frames of the window in ``f``'s body frame (unreadable ones are left out)."""
        if not accumulating:
            return ()
        out = []
        for g in sorted(
            (g for g in drive.frames if f.t_s - accumulate_s - 1e-6 <= g.t_s < f.t_s), key=lambda g: -g.t_s
        ):
            if len(out) >= cfg.accumulate_max_frames:
                break
            if g.index not in lifted:
                j = gt.index_at(g.t_s, 0.05) if g.scan_path is not None and g.image_paths else None
                if j is None:
                    continue
                try:
                    lifted[g.index] = (g.t_s, gt_xy_yaw[j], registrator.lift(ground_of(g)))
                except (OSError, ValueError):
                    continue
            t_g, truth_g, pts = lifted[g.index]
            rel = noisy_relative_xy_yaw(truth, truth_g, f.t_s - t_g, *relative_noise, rng)
            out.append(pts.moved(rel))
        for k in [k for k, v in lifted.items() if v[0] < f.t_s - accumulate_s - 1.0]:
            del lifted[k]
        return tuple(out)

    def prepare(f):
        """Reads and prepares one frame: (truth, prior, ground input, crop, seconds), or why it cannot be used.

        (A worker thread that prepares the next frame while the networks run was measured slower on 2 cores.)"""
        if f.scan_path is None or not f.image_paths:
            return f"missing {', '.join(f.missing) or 'sensor data'}"
        j = gt.index_at(f.t_s, 0.05)
        if j is None:
            return "no ground-truth pose within 0.05 s"
        truth = gt_xy_yaw[j]
        prior = draw_prior(truth, prior_offset_m, prior_offset_deg, np.random.default_rng([seed, f.index]))
        try:
            t0 = time.perf_counter()
            ground = ground_of(f)
            crop = tiles.crop_local(frame_local, *prior, cfg.mpp, cfg.aerial_size_px)
        except (OSError, ValueError) as e:
            return str(e)
        if crop.valid.mean() < cfg.alpha:
            return f"aerial imagery covers {100 * crop.valid.mean():.0f} % of the crop"
        return truth, prior, ground, crop, time.perf_counter() - t0

    for f in progress_bar(chosen, desc="register", unit="frame", enabled=progress):
        prepared = prepare(f)
        if isinstance(prepared, str):
            skipped[f.index] = prepared
            log.warning("frame %d: not registered: %s", f.index, prepared)
            continue
        truth, prior, ground, crop, prep_s = prepared
        past = past_of(f, truth, np.random.default_rng([seed, f.index, 1]))
        try:
            if accumulating:  # lifted once: later frames accumulate it
                t0 = time.perf_counter()
                lifted[f.index] = (f.t_s, truth, registrator.lift(ground))
                prep_s += time.perf_counter() - t0
                ground = lifted[f.index][2]
            res = registrator.register(ground, crop, prior, t_s=f.t_s, past=past)
        except ValueError as e:
            skipped[f.index] = str(e)
            log.warning("frame %d: not registered: %s", f.index, e)
            continue
        results.append(RegistrationResult(**{**res.__dict__, "elapsed_s": res.elapsed_s + prep_s}))
        frames.append(int(f.index))
        truths.append(truth)
    if skipped:
        log.warning("%d of %d frames not registered (see registration.json)", len(skipped), len(chosen))
    meta = {"prior_offset_m": prior_offset_m, "prior_offset_deg": prior_offset_deg, "seed": seed,
            "every_n": every_n, "method": registrator.method, "accumulate_s": accumulate_s, **(info or {})}  # fmt: skip
    return DriveRegistration(
        tuple(results), tuple(frames), np.array(truths).reshape(-1, 3), skipped, time.perf_counter() - t_start, meta
    )


REGISTRATION_COLUMNS = ("frame", "t_s", "prior_x_m", "prior_y_m", "prior_yaw_rad", "x_m", "y_m", "yaw_rad", "score")
ERROR_COLUMNS = ("gt_x_m", "gt_y_m", "gt_yaw_rad", "pos_err_m", "yaw_err_deg")


def write_registration_outputs(out_dir: str | Path, reg: DriveRegistration) -> dict:
    """Writes ``measurements.csv`` (generic CSV drive format), ``registrations.csv`` and ``registration.json``
    into ``out_dir``, each atomically; returns the summary."""
    out = Path(out_dir)
    meas = [PoseMeasurement(r.t_s, r.xy_yaw[:2], float(r.xy_yaw[2]), r.cov, "registration") for r in reg.results]
    write_measurements_csv(out / "measurements.csv", meas)
    lines = [",".join(REGISTRATION_COLUMNS + ERROR_COLUMNS)]
    pos_err, yaw_err = reg.pos_err_m, reg.yaw_err_deg
    for k, (fr, r) in enumerate(zip(reg.frames, reg.results, strict=True)):
        vals = [str(fr), repr(r.t_s), *map(repr, map(float, r.prior_xy_yaw)), *map(repr, map(float, r.xy_yaw)),
                repr(r.score), *map(repr, map(float, reg.truth[k])), repr(float(pos_err[k])),
                repr(float(yaw_err[k]))]  # fmt: skip
        lines.append(",".join(vals))
    write_text_atomic(out / "registrations.csv", "\n".join(lines) + "\n")
    summary = reg.summary()
    summary["skipped_frames"] = {str(k): v for k, v in reg.skipped.items()}
    summary = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in summary.items()}
    write_json_atomic(out / "registration.json", summary)
    return summary
