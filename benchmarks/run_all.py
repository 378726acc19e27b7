"""Runs every benchmark with its default arguments, one after the other, and exits 1 when any misses a target.

Each benchmark writes its JSON to benchmarks/results/ and exits non-zero on a missed target; this script runs them
as a user would (``python benchmarks/NAME.py ...``), prints each one's table as it runs, then a summary (exit
code and wall time per benchmark), and writes benchmarks/results/run_all.json. On the 2-core machines of this
project the whole set takes over three hours (bench_robustness alone about 35 min, bench_tracking about 25,
bench_reproducibility about 15); ``--only`` and ``--skip`` pick a subset.

    python benchmarks/run_all.py [--only bench_crop,bench_kitti_gps] [--skip bench_robustness]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from geoloc.io.atomic import write_json_atomic  # noqa: E402

#: name -> arguments (the README's Results are these runs)
BENCHMARKS: dict[str, list[str]] = {
    "bench_crop": [],
    "bench_raycast": [],
    "bench_sim": [],
    "bench_estimator_speed": [],
    "bench_kitti_gps": [],
    "bench_kitti_gps_every7": ["--every-n", "7"],
    "bench_sim_registration": [],
    "bench_robustness": [],
    "bench_reproducibility": [],
    "bench_registration": [],
    "bench_registration_speed": [],
    "bench_calibration": ["--fit"],
    "bench_odometry": [],
    "bench_tracking": [],
    "bench_dataset": [],
    "bench_oxts_imu": [],
    "tune_kitti_profile": [],
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="comma-separated names (default: all)")
    parser.add_argument("--skip", default="", help="comma-separated names to leave out")
    parser.add_argument("--out", default=str(HERE / "results" / "run_all.json"))
    args = parser.parse_args(argv)
    only = [n for n in args.only.split(",") if n]
    skip = {n for n in args.skip.split(",") if n}
    unknown = [n for n in [*only, *skip] if n not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; known: {list(BENCHMARKS)}")
    names = [n for n in (only or BENCHMARKS) if n not in skip]

    results = {}
    for name in names:
        script = HERE / f"{name.removesuffix('_every7')}.py"
        print(f"\n===== {name}: python benchmarks/{script.name} {' '.join(BENCHMARKS[name])}", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, str(script), *BENCHMARKS[name]], cwd=HERE.parent)
        results[name] = {"exit_code": code, "wall_s": time.perf_counter() - t0, "passed": code == 0}

    print(f"\n{'benchmark':<28}{'exit':>6}{'wall s':>10}  verdict")
    for name, r in results.items():
        print(f"{name:<28}{r['exit_code']:>6}{r['wall_s']:>10.0f}  {'PASS' if r['passed'] else 'FAIL'}")
    failed = [n for n, r in results.items() if not r["passed"]]
    print(f"\n{len(results) - len(failed)} of {len(results)} benchmarks met their targets")
    write_json_atomic(args.out, {"benchmark": "run_all", "results": results, "failed": failed})
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
