"""Benchmark: full simulated sensor frames per second, and the sizes on disk of a drive.

Target (issue 4): at least 2 full sensor frames per second (every camera of the default rig and the lidar: 2 x
704 x 188 pinhole + 2 x 352 x 352 MEI fisheye with shadow rays, a 64 x 1024 lidar sweep with motion within the
sweep) on 2 cores, so that a 5-minute drive (3000 frames) is ready in under 25 minutes.

1. Rendering: frames at moving poses of a planned drive through a full-size (1 km) town of each style, after one
   warm-up frame (numba compilation); the time per sensor is measured on the same poses.
2. A drive: ``simulate_drive`` end to end (town, world, route, IMU, rendering, PNG/bin writing, OXTS, imu.csv,
   aerial tiles, preview), its wall time and its size on disk by part. With ``--render-every k > 1`` the frame
   data of a full-rate drive is extrapolated (bytes per rendered frame x all frames; said so in the output).

Usage: python benchmarks/bench_sim.py [--out benchmarks/results/bench_sim.json] [--frames 12] [--threads 2]
       [--styles suburban,urban,rural] [--drive-s 300] [--render-every 10] [--keep DIR] [--no-drive]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from geoloc.io.atomic import write_json_atomic


def _dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.exists() else 0


def bench_render(style: str, n_frames: int, seed: int) -> dict:
    from geoloc.sim.drive import _render, load_simulation_config, plan_drive
    from geoloc.sim.rig import build_rig
    from geoloc.sim.sensors import CameraResponse, SensorSimulator
    from geoloc.sim.town import generate_town, load_town_config
    from geoloc.sim.world import World

    cfg = load_simulation_config("sim/default.yaml", [f"seed={seed}", f"style={style}", "duration_s=120"])
    town = generate_town(cfg.seed, load_town_config(style))
    world = World.from_town(town, epoch="drive", seed=cfg.seed)
    _, motion = plan_drive(town, cfg)
    rig = build_rig(cfg.rig)
    sim = SensorSimulator(world, rig, cfg.sensors)
    rng = np.random.default_rng(0)
    response = CameraResponse.sample(cfg.sensors.camera, rng)
    moving = np.flatnonzero(motion.speed_mps > 3.0)
    idx = moving[np.linspace(0, len(moving) - 1, n_frames + 1).astype(int)]
    poses = motion.T_world_body[idx]
    times = motion.t_s[idx]
    _render(sim, motion, poses[0], float(times[0]), response, rng)  # warm-up: numba compilation
    t0, c0 = time.perf_counter(), time.process_time()
    n_points = 0
    for T, t in zip(poses[1:], times[1:], strict=True):
        n_points += len(_render(sim, motion, T, float(t), response, rng).scan.points_lidar)
    frame_s = (time.perf_counter() - t0) / n_frames
    cpu_s = (time.process_time() - c0) / n_frames
    per_sensor = {}
    for cam in rig.cameras:
        t0 = time.perf_counter()
        for T, t in zip(poses[1:], times[1:], strict=True):
            sim.render_camera(cam.name, T, float(t), response, rng)
        per_sensor[cam.name] = (time.perf_counter() - t0) / n_frames
    t0 = time.perf_counter()
    for T, t in zip(poses[1:], times[1:], strict=True):
        sim.simulate_lidar(T, float(t), rng)
    per_sensor["lidar"] = (time.perf_counter() - t0) / n_frames
    return {
        "style": style,
        "frames": n_frames,
        "frame_s": frame_s,
        "frames_per_s": 1.0 / frame_s,
        "cpu_s_per_frame": cpu_s,
        "lidar_points_per_frame": n_points / n_frames,
        "sensor_s": per_sensor,
    }


def bench_drive(duration_s: float, render_every: int, seed: int, keep: Path | None) -> dict:
    from geoloc.sim.drive import load_simulation_config, simulate_drive

    cfg = load_simulation_config(
        "sim/default.yaml", [f"seed={seed}", f"duration_s={duration_s}", f"render_every={render_every}"]
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = keep if keep is not None else Path(tmp) / "drive"
        t0, c0 = time.perf_counter(), time.process_time()
        result = simulate_drive(out, cfg, progress=True)
        wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        seq = cfg.sequence
        parts = {
            "images (data_2d_raw)": _dir_bytes(out / "data_2d_raw" / seq),
            "lidar (data_3d_raw)": _dir_bytes(out / "data_3d_raw" / seq),
            "oxts + imu.csv (data_poses_oxts)": _dir_bytes(out / "data_poses_oxts"),
            "poses (data_poses)": _dir_bytes(out / "data_poses"),
            "aerial tiles": _dir_bytes(out / "aerial"),
            "calibration": _dir_bytes(out / "calibration"),
            "town.json + simulation.yaml + preview.png": sum(
                (out / f).stat().st_size for f in ("town.json", "simulation.yaml", "preview.png")
            ),
        }
        n_rendered = len(result.rendered_frames)
        frame_bytes = parts["images (data_2d_raw)"] + parts["lidar (data_3d_raw)"]
        full = sum(parts.values()) - frame_bytes + frame_bytes / n_rendered * result.n_frames
    return {
        "duration_s": duration_s,
        "render_every": render_every,
        "frames": result.n_frames,
        "rendered_frames": n_rendered,
        "driven_length_m": result.driven_length_m,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "bytes": parts,
        "bytes_total": sum(parts.values()),
        "bytes_per_rendered_frame": frame_bytes / n_rendered,
        "bytes_full_rate_total": full,
        "full_rate_is_extrapolated": render_every > 1,
    }


TARGET_FRAMES_PER_S = 2.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_sim.json"))
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--threads", type=int, default=2, help="numba threads (the target is for 2 cores)")
    ap.add_argument("--styles", default="suburban,urban,rural")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--drive-s", type=float, default=300.0)
    ap.add_argument("--render-every", type=int, default=10)
    ap.add_argument("--keep", type=Path, default=None, help="write the benchmark drive here and keep it")
    ap.add_argument("--no-drive", action="store_true")
    args = ap.parse_args()

    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    load_before = os.getloadavg()[0]  # other work on the machine slows the figures down
    render = [bench_render(s, args.frames, args.seed) for s in args.styles.split(",")]
    drive = None if args.no_drive else bench_drive(args.drive_s, args.render_every, args.seed, args.keep)
    report = {
        "benchmark": "bench_sim",
        "target_frames_per_s": TARGET_FRAMES_PER_S,
        "meets_target": all(r["frames_per_s"] >= TARGET_FRAMES_PER_S for r in render),
        "threads": numba.get_num_threads(),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "load_avg_1min_before": load_before,
            "load_avg_1min_after": os.getloadavg()[0],
        },  # fmt: skip
        "render": render,
        "drive": drive,
    }
    write_json_atomic(Path(args.out), report)

    print(f"\nfull sensor frames (4 cameras + lidar), {report['threads']} threads, 1-min load average "
          f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after")  # fmt: skip
    print(f"{'style':10s} {'frames/s':>9s} {'s/frame':>8s} {'cpu s':>6s}  per sensor (s)")
    for r in render:
        sensors = "  ".join(f"{k} {v:.3f}" for k, v in r["sensor_s"].items())
        print(f"{r['style']:10s} {r['frames_per_s']:9.2f} {r['frame_s']:8.3f} {r['cpu_s_per_frame']:6.3f}  {sensors}")
    if drive:
        every = drive["render_every"]
        ext = f" (frames extrapolated from every {every}-th)" if drive["full_rate_is_extrapolated"] else ""
        print(f"\ndrive of {drive['duration_s']:.0f} s ({drive['frames']} frames, {drive['rendered_frames']} rendered, "
              f"{drive['driven_length_m']:.0f} m driven): {drive['wall_s']:.0f} s wall, "
              f"{drive['cpu_s']:.0f} s CPU")  # fmt: skip
        for k, v in drive["bytes"].items():
            print(f"  {k:42s} {v / 1e6:10.1f} MB")
        print(f"  {'total as written':42s} {drive['bytes_total'] / 1e6:10.1f} MB")
        print(f"  {'full-rate drive' + ext:42s} {drive['bytes_full_rate_total'] / 1e9:10.2f} GB")
    for r in render:
        ok = r["frames_per_s"] >= TARGET_FRAMES_PER_S
        print(f"{r['style']}: frames/s >= {TARGET_FRAMES_PER_S:g}: {'PASS' if ok else 'FAIL'}")
    print(f"\nwrote {args.out}")
    return 0 if report["meets_target"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
