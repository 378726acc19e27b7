"""Benchmark: ray casting of the simulated world, and the aerial tile renderer, on this machine's cores.

Target (issue 4): the sensor simulation must reach 2 full frames per second on 2 cores, i.e. a lidar sweep
(64 beams x 1800 columns, 120 m) plus four cameras (2 x 704 x 188 pinhole, 2 x 352 x 352 fisheye) plus shadow
rays from every lit camera pixel: about 1.5 million rays per second with the sensors' own work. Rays per second
are measured for each kind of ray on full-size (1 km) towns of every style, at vehicle poses on the lanes; the
aerial renderer's time per tile (zoom 19, 2 x 2 supersampling, shadows) gives the time per km^2.

Usage: python benchmarks/bench_raycast.py [--out benchmarks/results/bench_raycast.json] [--frames 5]
       [--styles urban,suburban,rural]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from geoloc.geometry import rot_z
from geoloc.io.atomic import write_json_atomic
from geoloc.sim.aerial_render import render_aerial_tiles
from geoloc.sim.town import generate_town
from geoloc.sim.world import World

TARGET_RAYS_PER_S = 1.5e6
LIDAR_HEIGHT_M, CAMERA_HEIGHT_M = 1.73, 1.55


def lidar_dirs() -> np.ndarray:
    """(115200, 3) unit directions in the body frame: 64 beams from +2 to -24.8 deg, 1800 columns."""
    el = np.deg2rad(np.linspace(2.0, -24.8, 64))
    az = np.linspace(-np.pi, np.pi, 1800, endpoint=False)
    E, A = np.meshgrid(el, az)
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)


def pinhole_dirs(w: int, h: int, f_px: float, yaw_rad: float) -> np.ndarray:
    """Unit rays of a forward-looking pinhole camera turned by ``yaw_rad`` in the body frame."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = np.ones_like(u)
    y = -(u - (w - 1) / 2) / f_px
    z = -(v - (h - 1) / 2) / f_px
    d = np.stack([x, y, z], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d @ rot_z(yaw_rad).T


def fisheye_dirs(size: int, yaw_rad: float) -> np.ndarray:
    """Unit rays of an equidistant 180-degree fisheye (inside the image circle) looking along ``yaw_rad``."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    r = np.hypot(u - (size - 1) / 2, v - (size - 1) / 2) / (size / 2)
    keep = r < 1.0
    theta = r[keep] * math.pi / 2
    phi = np.arctan2(v[keep] - (size - 1) / 2, u[keep] - (size - 1) / 2)
    fwd = np.cos(theta)
    side = -np.sin(theta) * np.cos(phi)
    up = -np.sin(theta) * np.sin(phi)
    d = np.stack([fwd, side, up], -1)
    return d @ rot_z(yaw_rad).T


def camera_dirs() -> np.ndarray:
    return np.vstack(
        [
            pinhole_dirs(704, 188, 552.0 / 2 * 1.0, 0.0),
            pinhole_dirs(704, 188, 552.0 / 2 * 1.0, 0.0),
            fisheye_dirs(352, math.pi / 2),
            fisheye_dirs(352, -math.pi / 2),
        ]
    )


def poses(world: World, n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    roads = world.town.roads
    out = []
    while len(out) < n:
        k = int(rng.integers(len(roads.edges)))
        lane = roads.lane_centreline(k, forward=bool(rng.random() < 0.5))
        i = int(rng.integers(1, len(lane) - 1))
        if np.abs(lane[i]).max() > 0.45 * world.town.config.size_m:
            continue
        d = lane[i + 1] - lane[i - 1]
        out.append((lane[i], math.atan2(d[1], d[0])))
    return out


def bench_style(style: str, n_frames: int, seed: int) -> dict:
    t0 = time.perf_counter()
    town = generate_town(seed, style)
    t_town = time.perf_counter() - t0
    t0 = time.perf_counter()
    world = World.from_town(town, "drive", seed)
    t_world = time.perf_counter() - t0
    ldirs, cdirs = lidar_dirs(), camera_dirs()
    world.raycast(np.zeros((16, 3)) + [0, 0, 1.7], ldirs[:16], 120.0, t_s=0.0)  # JIT (cached) warm-up
    rng = np.random.default_rng(seed)
    times = {"lidar": 0.0, "camera": 0.0, "shadow": 0.0}
    cpu = {"lidar": 0.0, "camera": 0.0, "shadow": 0.0}
    counts = {"lidar": 0, "camera": 0, "shadow": 0}
    for k, (xy, yaw) in enumerate(poses(world, n_frames, rng)):
        R = rot_z(yaw)
        t_s = 0.1 * k
        o = np.array([xy[0], xy[1], LIDAR_HEIGHT_M])
        d = ldirs @ R.T
        t0, c0 = time.perf_counter(), time.process_time()
        world.raycast(np.broadcast_to(o, d.shape), d, 120.0, t_s=t_s)
        times["lidar"] += time.perf_counter() - t0
        cpu["lidar"] += time.process_time() - c0
        counts["lidar"] += len(d)
        o = np.array([xy[0], xy[1], CAMERA_HEIGHT_M])
        d = cdirs @ R.T
        t0, c0 = time.perf_counter(), time.process_time()
        h = world.raycast(np.broadcast_to(o, d.shape), d, 1600.0, t_s=t_s)
        times["camera"] += time.perf_counter() - t0
        cpu["camera"] += time.process_time() - c0
        counts["camera"] += len(d)
        lit = np.isfinite(h.range_m) & (h.normal_world @ world.sun_dir_world.astype(np.float32) > 0)
        p = h.point_world_m[lit] + 0.05 * h.normal_world[lit]
        t0, c0 = time.perf_counter(), time.process_time()
        world.raycast(p, np.broadcast_to(world.sun_dir_world, p.shape), 300.0, t_s=t_s)
        times["shadow"] += time.perf_counter() - t0
        cpu["shadow"] += time.process_time() - c0
        counts["shadow"] += len(p)
    total_rays = sum(counts.values())
    total_s = sum(times.values())
    res = {
        "style": style,
        "town_s": round(t_town, 3),
        "world_build_s": round(t_world, 3),
        "prims": int(len(world._prims["kind"])),
        "frames": n_frames,
        "rays_per_frame": {k: v // n_frames for k, v in counts.items()},
        "mrays_per_s": {k: round(counts[k] / times[k] / 1e6, 3) for k in counts},
        "mrays_per_s_all": round(total_rays / total_s / 1e6, 3),
        # per CPU-second of this process (all its threads): the throughput of one free core, unaffected by other
        # processes competing for the cores; two free cores give about twice this
        "mrays_per_cpu_s_all": round(total_rays / sum(cpu.values()) / 1e6, 3),
        "raycast_s_per_frame": round(total_s / n_frames, 4),
    }
    # aerial tiles: a 4 x 4 tile block (about 200 m x 200 m at zoom 19) of the aerial epoch
    aerial = World.from_town(town, "aerial", seed)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        lay = render_aerial_tiles(aerial, Path(tmp), (-100.0, -100.0, 100.0, 100.0), zoom=19, progress=False)
        dt = time.perf_counter() - t0
    n_tiles = len(lay.bounds.tiles())
    tile_m = lay.ground_mpp(town.anchor.lat_deg) * lay.tile_size_px
    res["aerial"] = {
        "zoom": 19,
        "tiles": n_tiles,
        "s_per_tile": round(dt / n_tiles, 4),
        "s_per_km2": round(dt / n_tiles * 1e6 / tile_m**2, 1),
    }
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_raycast.json"))
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--styles", default="urban,suburban,rural")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    import numba

    results = [bench_style(s, args.frames, args.seed) for s in args.styles.split(",")]
    worst = min(r["mrays_per_s_all"] for r in results)
    out = {
        "benchmark": "bench_raycast",
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "machine": {
            "cpus": os.cpu_count(),
            "numba_threads": numba.get_num_threads(),
            "python": platform.python_version(),
        },
        "target_mrays_per_s": TARGET_RAYS_PER_S / 1e6,
        "worst_mrays_per_s_all": worst,
        "meets_target": worst * 1e6 >= TARGET_RAYS_PER_S,
        "styles": results,
    }
    write_json_atomic(args.out, out)
    cols = ["style", "build s", "lidar", "camera", "shadow", "all", "per cpu", "s/frame", "tile s", "s/km2"]
    hdr = f"{cols[0]:9s} " + " ".join(f"{c:>8s}" for c in cols[1:])
    print(hdr + "   (Mrays/s; frame = lidar + 4 cameras + shadows)")
    for r in results:
        m = r["mrays_per_s"]
        print(
            f"{r['style']:9s} {r['town_s'] + r['world_build_s']:8.2f} {m['lidar']:8.2f} {m['camera']:8.2f} "
            f"{m['shadow']:8.2f} {r['mrays_per_s_all']:8.2f} {r['mrays_per_cpu_s_all']:8.2f} "
            f"{r['raycast_s_per_frame']:8.3f} "
            f"{r['aerial']['s_per_tile']:8.3f} {r['aerial']['s_per_km2']:8.1f}"
        )
    print(f"target {TARGET_RAYS_PER_S / 1e6:.1f} Mrays/s: {'PASS' if out['meets_target'] else 'FAIL'} (worst {worst})")
    print(f"wrote {args.out}")
    return 0 if out["meets_target"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
