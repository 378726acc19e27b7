"""The 10 Hz OXTS as the IMU (the only IMU real KITTI-360 has, the paper's setting) against the 100 Hz IMU, in the
closed loop, on the same simulated drives.

Each drive is simulated once as KITTI-360 (its OXTS records carry the IMU's own noisy, biased readings at the
10 Hz frame times, as a real OXTS logs them) and read twice: with its 100 Hz ``imu.csv`` and without it
(``imu_source="oxts"``, what a real KITTI-360 download gives). Every estimator of the closed loop runs on both
with the default configuration and the shipped model. Towns never used elsewhere (seeds 6501-6503, one per
style), 2 minutes each.

Target: with the 10 Hz OXTS IMU no drive is lost by the EKF, online iSAM2 or batch (exit 1 otherwise). The APE of
every row with both IMUs, per drive and on average, and the time per registered frame are reported.

    python benchmarks/bench_oxts_imu.py [--drives 6501:urban,6502:suburban,6503:rural] [--duration-s 120]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.aerial import TileSource  # noqa: E402
from geoloc.estimation.registry import estimator_names  # noqa: E402
from geoloc.experiment import load_run_configs  # noqa: E402
from geoloc.experiment.closed_loop import run_closed_loop  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.drive import open_drive  # noqa: E402
from geoloc.model.registration import load_model  # noqa: E402
from geoloc.sim.drive import ensure_drive  # noqa: E402

DRIVES = "6501:urban,6502:suburban,6503:rural"
SOURCES = ("imu_csv", "oxts")
GOAL_ROWS = ("ekf", "isam2_online", "batch")


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--drives", default=DRIVES, metavar="SEED:STYLE,...", help="held-out towns (seeds >= 6000)")
    p.add_argument("--duration-s", type=float, default=120.0)
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_oxts_imu"), help="simulated drives")
    p.add_argument("--out", default=str(here / "results" / "bench_oxts_imu.json"))
    args = p.parse_args(argv)
    towns = [(int(s.split(":")[0]), s.split(":")[1]) for s in args.drives.split(",")]
    if any(seed < 6000 for seed, _ in towns):
        raise SystemExit("--drives: seeds below 6000 are used by training, validation and other benchmarks")
    model, _ = load_model()
    cfg = load_run_configs(estimator_names())
    per_drive = {}
    for seed, style in towns:
        name = f"{style}_{seed}"
        root = Path(args.work) / name
        ensure_drive(root, seed, style, args.duration_s)
        per_drive[name] = {"style": style}
        for source in SOURCES:
            drive = open_drive(root, imu_source=source)
            rate_hz = 1.0 / float(np.median(np.diff(drive.imu.t_s)))
            t0 = time.perf_counter()
            res = run_closed_loop(drive, model, TileSource(root / "aerial"), cfg, second_pass=False)
            rows = {r.label: {"ape_mean_m": float(r.metrics.ape_mean_m), "yaw_mean_deg": float(r.metrics.yaw_mean_deg),
                              "tracked": bool(r.metrics.tracked)} for r in res.runs}  # fmt: skip
            loops = {n: loop.counts() for n, loop in res.loops.items()}
            per_drive[name][source] = {"imu_rate_hz": rate_hz, "rows": rows, "wall_s": time.perf_counter() - t0,
                                       "latency_mean_s": loops["isam2"]["latency_mean_s"],
                                       "losses": {n: c["losses"] for n, c in loops.items()}}  # fmt: skip
            print(f"{name} {source} ({rate_hz:.0f} Hz): " + ", ".join(f"{k} {v['ape_mean_m']:.2f}" for k, v in
                                                                        rows.items()), flush=True)  # fmt: skip

    rows = list(next(iter(per_drive.values()))["oxts"]["rows"])
    mean = {src: {row: float(np.mean([d[src]["rows"][row]["ape_mean_m"] for d in per_drive.values()])) for row in rows}
            for src in SOURCES}  # fmt: skip
    lost = [(n, row) for n, d in per_drive.items() for row in GOAL_ROWS if not d["oxts"]["rows"][row]["tracked"]]
    print(
        f"\n{len(per_drive)} drives of {args.duration_s:.0f} s, mean APE (m), 100 Hz imu.csv against the 10 Hz OXTS:\n"
    )
    print("| row | " + " | ".join(f"{n} 100 Hz | {n} 10 Hz" for n in per_drive) + " | mean 100 Hz | mean 10 Hz |")
    print("|---" * (2 * len(per_drive) + 3) + "|")
    for row in rows:
        cells = [f"{d[s]['rows'][row]['ape_mean_m']:.2f}{'' if d[s]['rows'][row]['tracked'] else '*'}"
                 for d in per_drive.values() for s in SOURCES]  # fmt: skip
        print(f"| {row} | " + " | ".join(cells) + f" | {mean['imu_csv'][row]:.2f} | {mean['oxts'][row]:.2f} |")
    print("\n(* lost)  seconds per registered frame (iSAM2 loop): "
          + ", ".join(f"{n} {d['oxts']['latency_mean_s']:.3f}" for n, d in per_drive.items()))  # fmt: skip
    ok = not lost
    print(f"target: no drive lost by {', '.join(GOAL_ROWS)} with the 10 Hz OXTS IMU: "
          + ("met" if ok else f"MISSED ({lost})"))  # fmt: skip
    write_json_atomic(args.out, {"drives": per_drive, "mean_ape_m": mean, "duration_s": args.duration_s,
                                 "target": {"rows": GOAL_ROWS, "lost": lost, "met": ok}})  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
