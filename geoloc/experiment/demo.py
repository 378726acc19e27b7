"""``geoloc demo``: geo-tracking a drive no model has seen, end to end, with the shipped model.

A town is generated on the fly (seed 4001 by default: outside every training, validation and evaluation seed),
two minutes of driving are simulated with only the frames that are registered rendered (one a second), and every
estimator tracks it from its cameras, lidar and IMU (:func:`geoloc.experiment.closed_loop.run_closed_loop`).
Written to the output folder: the drive (``drive/``, KITTI-360 layout and aerial tiles; kept, so a rerun skips
the simulation), ``comparison.json`` (the keys of ``geoloc compare``), every estimator's TUM file, the
registrations of each loop (``registrations/``), and pictures: ``aerial.png`` (the trajectories over the
orthophoto), ``errors.png`` (error over time), ``comparison.png``, ``trajectories.png`` and ``registration.png``
(one registration: aerial crop, features, lifted ground features, scores).
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from geoloc.estimation.registry import estimator_names, get_spec
from geoloc.experiment.closed_loop import run_closed_loop
from geoloc.experiment.configs import load_run_configs
from geoloc.experiment.drive_run import DriveRun, write_drive_run
from geoloc.experiment.report import format_table
from geoloc.experiment.runs import estimator_rows
from geoloc.tracking import FrameRegistrar

__all__ = ["DEMO_SEED", "run_demo", "draw_registration"]

log = logging.getLogger(__name__)

#: The demo's town: no training (101-199), validation (201-299) or evaluation (3000 on) config uses it.
DEMO_SEED = 4001


def draw_registration(registrar, records, path: Path, offset_m: float = 8.0, offset_deg: float = 5.0) -> Path:
    """Pictures a typical registration: the accepted frame of the loop with the median error, registered again
    from a prior moved off the truth as ``geoloc register`` moves it (uniform within ``offset_m`` and
    ``offset_deg``, seeded by the frame): aerial crop at the prior, aerial features, lifted ground features, best
    score over rotations with the truth and the registration marked."""
    import torch

    from geoloc.geometry import rot_z, wrap_angle_rad
    from geoloc.model.drive_registration import draw_prior
    from geoloc.model.registration import aerial_batch, ground_batch
    from geoloc.plots import plot_registration

    drive, reg = registrar.drive, registrar.normal
    gt = drive.ground_truth

    def truth_of(t_s: float) -> np.ndarray:
        return gt.xy_yaw[int(np.argmin(np.abs(gt.t_s - t_s)))]

    errors = [float(np.linalg.norm(r.calibrated.xy_yaw[:2] - truth_of(r.t_s)[:2])) for r in records]
    record = records[int(np.argsort(errors)[len(errors) // 2])]
    frame = next(f for f in drive.frames if f.index == record.frame)
    truth = truth_of(frame.t_s)
    prior = draw_prior(truth, offset_m, offset_deg, np.random.default_rng([0, frame.index]))
    prepared = registrar.prepare(frame, prior)
    if isinstance(prepared, str):
        raise ValueError(f"frame {frame.index}: cannot picture its registration: {prepared}")
    ground, crop = prepared
    vol = reg.volume(ground, crop)
    result = reg.register(ground, crop, prior)
    aerial, _ = aerial_batch([crop])
    with torch.inference_mode():
        fa, grid, gvalid = reg.model.feature_views(aerial[0], ground_batch(ground))
    R_prior = rot_z(float(prior[2]))[:2, :2]
    fwd_left = R_prior.T @ (truth[:2] - prior[:2])
    est_fwd_left = R_prior.T @ (np.asarray(result.xy_yaw[:2]) - prior[:2])
    dyaw = math.degrees(float(wrap_angle_rad(prior[2] - truth[2])))
    err_m = float(np.linalg.norm(np.asarray(result.xy_yaw[:2]) - truth[:2]))
    err_deg = math.degrees(abs(float(wrap_angle_rad(result.xy_yaw[2] - truth[2]))))
    off_m = float(np.linalg.norm(truth[:2] - prior[:2]))
    title = (f"frame {frame.index}: prior {off_m:.1f} m and {abs(dyaw):.1f} deg off the truth (uniform within "
             f"{offset_m:g} m, {offset_deg:g} deg); registered {err_m:.2f} m, {err_deg:.1f} deg off")  # fmt: skip
    return plot_registration(
        crop.image, fa.numpy(), crop.valid, grid.numpy(), gvalid.numpy(), vol.scores[0].numpy(),
        vol.valid[0].numpy(), reg.cfg.mpp, path, title=title, truth_offset_m=(float(fwd_left[0]), float(fwd_left[1])),
        estimate_offset_m=(float(est_fwd_left[0]), float(est_fwd_left[1])),
    )  # fmt: skip


def draw_on_aerial(drive, tiles, runs, path: Path, max_px: int = 1400) -> Path:
    """The trajectories over a north-up orthophoto of the drive's area."""
    from geoloc.geo import LocalFrame
    from geoloc.plots import plot_on_aerial

    xy = drive.ground_truth.xy_yaw[:, :2]
    lo, hi = xy.min(axis=0) - 40.0, xy.max(axis=0) + 40.0
    size_m = float(max(hi - lo))
    mpp = max(0.25, size_m / max_px)
    n = int(math.ceil(size_m / mpp))
    cx, cy = (lo + hi) / 2
    crop = tiles.crop_local(LocalFrame(drive.anchor), float(cx), float(cy), math.pi / 2, mpp, n)  # north up
    half = n * mpp / 2
    extent = (cx - half, cx + half, cy - half, cy + half)
    # rows of estimators that take no measurements (IMU-only dead reckoning: kilometres off, off the picture)
    dead_reckoning = set(estimator_rows([n for n in estimator_names() if not get_spec(n).takes_measurements]))
    shown = [r.trajectory for r in runs if r.label not in dead_reckoning]
    return plot_on_aerial(crop.image, extent, drive.ground_truth, shown, path, title=drive.name)


def run_demo(
    out_dir: str | Path,
    seed: int = DEMO_SEED,
    style: str = "suburban",
    duration_s: float = 120.0,
    progress: bool = True,
) -> dict:
    """Simulates the demo drive (or finds it), tracks it with every estimator, writes the outputs (see the module
    docstring); returns the comparison dict (with ``wall_s`` per stage)."""
    from geoloc.aerial import TileSource
    from geoloc.io.drive import open_drive
    from geoloc.model.registration import load_model
    from geoloc.sim.drive import ensure_drive

    out = Path(out_dir)
    t0 = time.perf_counter()
    drive_dir = out / "drive"
    ensure_drive(drive_dir, seed, style, duration_s, progress=progress)
    t_sim = time.perf_counter() - t0
    drive = open_drive(drive_dir)
    tiles = TileSource(drive_dir / "aerial")
    model, info = load_model()
    cfg = load_run_configs(estimator_names())
    res = run_closed_loop(drive, model, tiles, cfg, progress=progress)
    t_track = time.perf_counter() - t0 - t_sim
    print(format_table(res.runs))
    for name, loop in res.loops.items():
        c = loop.counts()
        if c["latency_mean_s"] is not None:
            print(
                f"{name} loop: {c['accepted']} of {c['registrations']} registrations accepted; latency per frame "
                f"(registration, odometry, update) mean {c['latency_mean_s']:.3f} s, p95 {c['latency_p95_s']:.3f} s"
            )
    context = {"drive": drive.name, "command": "demo", "town": {"seed": seed, "style": style},
               "duration_s": duration_s, "model_info": info, "registration": "loop"}  # fmt: skip
    result = write_drive_run(out, DriveRun(drive, "loop", res.inputs, res.runs, context, res), "comparison.json")
    draw_on_aerial(drive, tiles, res.runs, out / "aerial.png")
    loop = res.loops.get(cfg.tracking.source_loop) or next(iter(res.loops.values()))
    accepted = [r for r in loop.records if r.status == "accepted"]
    if accepted:
        registrar = FrameRegistrar(model, model.cfg, drive, tiles, cfg.tracking)
        draw_registration(registrar, accepted, out / "registration.png")
    result["wall_s"] = {"simulation": t_sim, "tracking": t_track, "total": time.perf_counter() - t0}
    from geoloc.io.atomic import write_json_atomic

    write_json_atomic(out / "comparison.json", result)
    return result
