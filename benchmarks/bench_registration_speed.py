"""Registration speed on 2 CPU cores at the default configuration, and its parts; FFT against direct correlation;
training samples per second.

Per frame, the whole work ``geoloc register`` does: read the four images and the scan, prepare the ground input
(resize, move and thin the lidar points, project them into every camera), crop the aerial image at the prior,
run N_A and N_G (on every camera), lift, splat 21 rotations and match by FFT, find the peak and the covariance.
Frames of an unseen town (seed 3001, urban, the simulator's default resolution). The headline is the throughput
of ``geoloc register``'s own loop; the same work timed part by part follows. Target (issue 7): at least 5 frames
per second end to end. Exits 1 when missed.

    python benchmarks/bench_registration_speed.py [--model PATH] [--frames 40] [--out ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _machine import cpu_name  # noqa: E402

from geoloc.aerial import TileSource  # noqa: E402
from geoloc.geo import LocalFrame  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.drive import open_drive  # noqa: E402
from geoloc.memory import peak_rss_mb  # noqa: E402
from geoloc.model.drive_registration import draw_prior, register_drive  # noqa: E402
from geoloc.model.grid import splat_rotations  # noqa: E402
from geoloc.model.lifting import lift_features, prepare_ground  # noqa: E402
from geoloc.model.matching import correlate, correlate_direct  # noqa: E402
from geoloc.model.registration import (  # noqa: E402
    Registrator,
    aerial_batch,
    crop_cov_to_world,
    default_model_path,
    ground_batch,
    load_model,
    peak_pose_crop,
    volume_cov_crop,
)
from geoloc.train.data import TownSpec, TrainDataConfig, generate_towns  # noqa: E402

TARGET_FPS = 5.0


def time_frames(model, drive, tiles, n_frames: int) -> dict:
    """Per-part wall times of the registration of ``n_frames`` frames (after two warm-up frames)."""
    cfg = model.cfg
    rot = cfg.rotations_deg()
    frame_local = LocalFrame(drive.anchor)
    gt = drive.ground_truth
    parts: dict[str, list[float]] = {k: [] for k in ("read", "prepare", "crop", "networks", "lift_grid", "match",
                                                     "peak", "total")}  # fmt: skip
    frames = [f for f in drive.frames if f.scan_path is not None and f.image_paths]
    frames = (frames * (1 + (n_frames + 2) // max(1, len(frames))))[: n_frames + 2]
    with torch.inference_mode():
        for k, f in enumerate(frames):
            t = [time.perf_counter()]
            images = {name: f.load_image(name) for name in f.image_paths}
            scan = f.load_scan()
            t.append(time.perf_counter())
            g = prepare_ground(
                images, scan, drive.rig, reach_m=cfg.reach_m, target_pixels=cfg.ground_pixels, voxel_m=cfg.voxel_m,
                max_points=cfg.max_points, rng=np.random.default_rng(f.index),
            )  # fmt: skip
            t.append(time.perf_counter())
            j = gt.index_at(f.t_s, 0.05)
            prior = draw_prior(gt.xy_yaw[j], 8.0, 5.0, np.random.default_rng(f.index))
            crop = tiles.crop_local(frame_local, *prior, cfg.mpp, cfg.aerial_size_px)
            t.append(time.perf_counter())
            aerial, aerial_valid = aerial_batch([crop])
            gb = ground_batch(g)
            fa = F.normalize(model.aerial_net(aerial), dim=1, eps=1e-6)
            maps = model.ground_feature_maps(gb["images"])
            t.append(time.perf_counter())
            feats = lift_features(maps, gb["grid_uv"], gb["seen"])
            grid, gvalid = splat_rotations(gb["xy"], feats, rot, cfg.grid_size_px, cfg.mpp)
            t.append(time.perf_counter())
            vol = correlate(fa, aerial_valid, grid[None], gvalid[None], rot, cfg.mpp, cfg.search_px, cfg.alpha)
            t.append(time.perf_counter())
            s, v = vol.scores[0].double().numpy(), vol.valid[0].numpy()
            pose, _, _ = peak_pose_crop(s, v, rot, cfg.mpp)
            crop_cov_to_world(volume_cov_crop(s, v, rot, cfg.mpp, pose, cfg.cov_temperature), float(prior[2]))
            t.append(time.perf_counter())
            if k < 2:
                continue
            for name, a, b in zip(list(parts)[:-1], t[:-1], t[1:], strict=True):
                parts[name].append(b - a)
            parts["total"].append(t[-1] - t[0])
    return {name: float(np.mean(v)) for name, v in parts.items()}


def end_to_end(model, drive, tiles, n_frames: int) -> dict:
    """``geoloc register``'s loop (:func:`register_drive`) over ``n_frames`` frames, after a warm-up on three."""
    frames = [f for f in drive.frames if f.scan_path is not None and f.image_paths]
    reg = Registrator(model, model.cfg)
    register_drive(dataclasses.replace(drive, frames=tuple(frames[:3])), tiles, reg, progress=False)
    out = register_drive(dataclasses.replace(drive, frames=tuple(frames[:n_frames])), tiles, reg, progress=False)
    return {"frames": len(out.results), "wall_s": out.elapsed_s, "frames_per_s": len(out.results) / out.elapsed_s}


def fft_vs_direct(cfg, repeats: int = 3) -> dict:
    """FFT correlation against direct shifting at the default size, on random unit features."""
    gen = torch.Generator().manual_seed(0)
    A, G, R, c, D = cfg.aerial_size_px, cfg.grid_size_px, cfg.n_rotations, cfg.feature_dim, cfg.search_px
    a = F.normalize(torch.randn(1, c, A, A, generator=gen), dim=1)
    va = torch.ones(1, A, A, dtype=torch.bool)
    m = F.normalize(torch.randn(1, R, c, G, G, generator=gen), dim=2)
    vm = torch.rand(1, R, G, G, generator=gen) < 0.3
    rot = cfg.rotations_deg()
    with torch.inference_mode():
        t0 = time.perf_counter()
        for _ in range(repeats):
            fft = correlate(a, va, m, vm, rot, cfg.mpp, D, cfg.alpha)
        t_fft = (time.perf_counter() - t0) / repeats
        t0 = time.perf_counter()
        direct = correlate_direct(a, va, m, vm, rot, cfg.mpp, D, cfg.alpha)
        t_direct = time.perf_counter() - t0
    return {
        "fft_s": t_fft,
        "direct_s": t_direct,
        "speedup": t_direct / t_fft,
        "max_abs_score_diff": float((fft.scores - direct.scores).abs().max()),
        "valid_equal": bool(torch.equal(fft.valid, direct.valid)),
    }


def training_speed(work: Path, town: str, steps: int) -> dict:
    """Samples per second of the default training step (configs/train/default.yaml) on the benchmark town."""
    from geoloc.train.cache import build_cache
    from geoloc.train.pipeline import load_train_config
    from geoloc.train.trainer import Trainer

    cfg = load_train_config()
    drives = build_cache([work / "towns" / town], work / "cache", cfg.model, progress=False)
    tr = Trainer(cfg, drives, [], work / "train_speed", progress=False)
    times = [tr.train_step()["step_s"] for _ in range(steps + 2)][2:]
    return {"steps": steps, "step_s_mean": float(np.mean(times)), "samples_per_s": float(1.0 / np.mean(times)),
            "train_rotations": cfg.train_rotations, "batch_size": cfg.batch_size}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=None, help="model file (default: the shipped model)")
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_registration"), help="drives and cache")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--train-steps", type=int, default=10)
    p.add_argument("--out", default=str(here / "results" / "bench_registration_speed.json"))
    p.add_argument("--town", default="3001:urban", metavar="SEED:STYLE", help="the town to time on")
    args = p.parse_args(argv)
    work = Path(args.work)
    seed, style = args.town.split(":")
    data = TrainDataConfig(train=[TownSpec(int(seed), style)], val=[], duration_s=60.0,
                           sim_overrides=["render_every=10", "preview=false"])  # fmt: skip
    root = generate_towns(work / "towns", data, split="train")["train"][0]
    model, info = load_model(args.model)
    drive = open_drive(root)
    tiles = TileSource(root / "aerial")

    e2e = end_to_end(model, drive, tiles, args.frames)
    fps = e2e["frames_per_s"]
    parts = time_frames(model, drive, tiles, args.frames)
    fft = fft_vs_direct(model.cfg)
    train = training_speed(work, root.name, args.train_steps)
    peak_mb = peak_rss_mb()

    print(f"machine: {cpu_name()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}")
    print(f"registration of {e2e['frames']} frames of {root.name}, end to end (geoloc register's loop): "
          f"{fps:.2f} frames/s (target {TARGET_FPS}), {e2e['wall_s']:.1f} s; peak memory {peak_mb:.0f} MB")  # fmt: skip
    print("the same work, part by part:")
    print(f"{'part':12s} {'ms/frame':>9s}")
    for name, v in parts.items():
        print(f"{name:12s} {1000 * v:9.1f}")
    print(f"FFT {1000 * fft['fft_s']:.1f} ms vs direct {1000 * fft['direct_s']:.0f} ms: {fft['speedup']:.0f}x, "
          f"max score difference {fft['max_abs_score_diff']:.1e}")  # fmt: skip
    print(f"training: {train['samples_per_s']:.2f} samples/s ({1000 * train['step_s_mean']:.0f} ms per step)")
    checks = {f"frames/s >= {TARGET_FPS}": fps >= TARGET_FPS, "FFT equals direct": fft["max_abs_score_diff"] < 1e-4}
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    out = {
        "benchmark": "bench_registration_speed",
        "machine": {"cpu": cpu_name(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__},
        "drive": root.name,
        "frames": args.frames,
        "model": args.model or str(default_model_path().relative_to(Path(__file__).resolve().parents[1])),
        "model_config": model.cfg.__dict__,
        "end_to_end": e2e,
        "frames_per_s": fps,
        "parts_s": parts,
        "sequential_frames_per_s": 1.0 / parts["total"],
        "peak_memory_mb": peak_mb,
        "fft_vs_direct": fft,
        "training": train,
        "checks": checks,
    }
    write_json_atomic(args.out, out)
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
