"""Benchmark: aerial crops from a warm tile cache at random rotations, on 2 cores.

Cases, first the one registration waits for: the shipped model's crop (``ModelConfig``: 160 px at 0.5 m/px, a
downsampling crop through the anti-aliasing path); the paper's 512 px at 0.2 m/px; 512 px at 1.0 m/px (the
widest anti-aliasing); and, for information, a cold crop (fresh source, tiles decoded from disk). Target: p95
under 20 ms in every warm case; exits 1 when one misses. The tiles are made inside the benchmark (no network): the
real MassGIS orthophoto of ../shared/data/orthophoto imported at zoom 19 (0.22 m/px, so the 0.5 m/px image is
upsampled), or, when that is absent, a generated texture.

Usage: python benchmarks/bench_crop.py [--out benchmarks/results/bench_crop.json] [--n 300]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from geoloc.aerial import TileSource, import_georeferenced_image
from geoloc.io.atomic import write_json_atomic
from geoloc.io.images import read_image
from geoloc.model.config import ModelConfig

ORTHO = Path(__file__).resolve().parents[2] / "shared" / "data" / "orthophoto"
ORTHO_JPG = ORTHO / "massgis_42.360995_-71.051685_0.5mpp.jpg"
CENTRE_LAT, CENTRE_LON, ORTHO_MPP = 42.360995, -71.051685, 0.5
TARGET_MS = 20.0


def _generated_image(size_px: int = 512, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:size_px, 0:size_px].astype(np.float32)
    img = np.zeros((size_px, size_px, 3), np.float32)
    for c in range(3):
        for _ in range(8):
            k = rng.uniform(0.02, 0.5, 2) * rng.choice([-1, 1], 2)
            img[..., c] += 15.0 * np.sin(k[0] * u + k[1] * v + rng.uniform(0, 6.3))
    return np.clip(128 + img, 0, 255).astype(np.uint8)


def _time_crops(tiles: TileSource, n: int, mpp: float, size_px: int, rng: np.random.Generator) -> np.ndarray:
    """Wall-clock milliseconds of n crops at random bearings and centres within 20 m of the image centre."""
    metres_per_deg_lat = 111_000.0
    times_ms = np.empty(n)
    for i in range(n):
        lat = CENTRE_LAT + rng.uniform(-20, 20) / metres_per_deg_lat
        lon = CENTRE_LON + rng.uniform(-20, 20) / (metres_per_deg_lat * np.cos(np.radians(CENTRE_LAT)))
        bearing = rng.uniform(0.0, 360.0)
        t0 = time.perf_counter()
        crop = tiles.crop(lat, lon, bearing, mpp, size_px)
        times_ms[i] = (time.perf_counter() - t0) * 1e3
        assert crop.image.shape == (size_px, size_px, 3)
    return times_ms


def _stats(times_ms: np.ndarray) -> dict[str, float]:
    return {
        "p50_ms": float(np.percentile(times_ms, 50)),
        "p95_ms": float(np.percentile(times_ms, 95)),
        "mean_ms": float(times_ms.mean()),
        "n": int(times_ms.size),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "bench_crop.json")
    parser.add_argument("--n", type=int, default=300, help="timed crops per case (default 300)")
    parser.add_argument("--threads", type=int, default=2, help="cores to use (default 2)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    cv2.setNumThreads(args.threads)
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.threads]
        os.sched_setaffinity(0, cpus)
    rng = np.random.default_rng(args.seed)
    if ORTHO_JPG.is_file():
        image, source = read_image(ORTHO_JPG), f"real orthophoto {ORTHO_JPG.name}"
    else:
        image, source = _generated_image(), "generated texture (orthophoto absent)"

    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        layout = import_georeferenced_image(
            image, CENTRE_LAT, CENTRE_LON, 0.0, ORTHO_MPP, tmp, 19, "jpg", progress=False
        )
        t0 = time.perf_counter()
        TileSource(tmp).crop(CENTRE_LAT, CENTRE_LON, 33.0, 0.2, 512)
        cold = _stats(np.array([(time.perf_counter() - t0) * 1e3]))
        tiles = TileSource(tmp)
        model = ModelConfig()
        cases = {
            f"registration: {model.aerial_size_px} px, {model.mpp:g} m/px (the shipped model)": (
                model.mpp,
                model.aerial_size_px,
            ),
            "warm 512 px, 0.2 m/px (the paper's crop)": (0.2, 512),
            "warm 512 px, 1.0 m/px (anti-aliased)": (1.0, 512),
        }
        for mpp, size in cases.values():
            _time_crops(tiles, 20, mpp, size, rng)  # warm the cache
        for name, (mpp, size) in cases.items():
            results[name] = _stats(_time_crops(tiles, args.n, mpp, size, rng))
        results["cold 512 px, 0.2 m/px (fresh source)"] = cold

    warm = [k for k in results if not k.startswith("cold")]
    main_case = results[warm[0]]
    checks = {f"{k}: p95 < {TARGET_MS:g} ms": results[k]["p95_ms"] < TARGET_MS for k in warm}
    report = {
        "benchmark": "bench_crop",
        "case": warm[0],
        **{k: main_case[k] for k in ("p50_ms", "p95_ms", "mean_ms", "n")},
        "target_ms": TARGET_MS,
        "meets_target": all(checks.values()),
        "checks": checks,
        "cases": results,
        "tiles": {"source": source, "zoom": layout.zoom, "tile_mpp": layout.ground_mpp(CENTRE_LAT)},
        "machine": {
            "threads": args.threads,
            "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0],
            "opencv": cv2.__version__,
            "platform": platform.platform(),
        },
    }
    write_json_atomic(args.out, report)

    print(f"bench_crop ({source}; tiles zoom {layout.zoom}; {args.threads} threads)")
    print(f"{'case':<42} {'p50 ms':>8} {'p95 ms':>8} {'mean ms':>8} {'n':>5}")
    for name, s in results.items():
        print(f"{name:<42} {s['p50_ms']:8.2f} {s['p95_ms']:8.2f} {s['mean_ms']:8.2f} {s['n']:5d}")
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    print(f"wrote {args.out}")
    return 0 if report["meets_target"] else 1


if __name__ == "__main__":
    sys.exit(main())
