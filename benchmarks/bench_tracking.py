"""Geo-tracking on held-out synthetic drives, end to end: every estimator in the closed loop with the shipped model.

Six towns never used in training, validation or the registration benchmarks (seeds 6001-6006, two per style),
3 minutes of driving each, one rendered and registered frame a second. Per drive and on average: APE mean, RMSE
and max, mean yaw error, tracked (never off by more than the metrics' threshold for long) or lost, and then
recovered (back within the threshold to the end), for IMU-only, the EKF (the paper's baseline), online and
smoothed iSAM2, batch and batch after the second pass; the losses and recoveries the loops counted themselves;
the registration rate and the time per registered frame (does the loop keep up with real time?).

Goals (issue 9): every drive tracked by every estimator but IMU-only; EKF mean APE <= 1.0 m; batch at least 25 %
below the EKF and at most 0.6 m; online iSAM2 at most the EKF; IMU-only over 50 m (mean over drives). Exits 1
when one is missed. Default configuration throughout (configs/, the shipped model).

    python benchmarks/bench_tracking.py [--drives 6001:urban,...] [--duration-s 180] [--work runs/bench_tracking]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from factors.closed_loop import CLOSED_LOOP_ROWS, run_closed_loop  # noqa: E402
from factors.runs import ESTIMATORS, load_run_configs  # noqa: E402
from geoloc.aerial import TileSource  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.drive import open_drive  # noqa: E402
from geoloc.model.registration import load_model  # noqa: E402
from geoloc.sim.drive import load_simulation_config, simulate_drive  # noqa: E402

DRIVES = "6001:urban,6002:suburban,6003:rural,6004:urban,6005:suburban,6006:rural"
KEYS = ("ape_mean_m", "ape_rmse_m", "ape_max_m", "yaw_mean_deg", "tracked")


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--drives", default=DRIVES, metavar="SEED:STYLE,...", help="held-out towns (seeds >= 6000)")
    p.add_argument("--duration-s", type=float, default=180.0)
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_tracking"), help="simulated drives")
    p.add_argument("--out", default=str(here / "results" / "bench_tracking.json"))
    p.add_argument("--progress", action="store_true")
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="config overrides as on the command line (not the default configuration: for development)",
    )
    args = p.parse_args(argv)

    towns = [(int(s.split(":")[0]), s.split(":")[1]) for s in args.drives.split(",")]
    if any(seed < 6000 for seed, _ in towns):
        raise SystemExit("--drives: seeds below 6000 are used by training, validation and other benchmarks")
    model, info = load_model()
    cfg = load_run_configs(ESTIMATORS, args.overrides)
    per_drive = {}
    for seed, style in towns:
        name = f"{style}_{seed}"
        t0 = time.perf_counter()
        sim = load_simulation_config("sim/default.yaml", [f"seed={seed}", f"style={style}",
                                     f"duration_s={args.duration_s}", "render_every=10", "preview=false"])  # fmt: skip
        root = Path(args.work) / name
        if not (root / "town.json").is_file():
            simulate_drive(root, sim, progress=args.progress)
        t_sim = time.perf_counter() - t0
        drive = open_drive(root)
        res = run_closed_loop(drive, model, TileSource(root / "aerial"), cfg, cfg.tracking, progress=args.progress)
        rows = {}
        for r in res.runs:
            rows[r.label] = {k: (bool(v) if k == "tracked" else float(v)) for k, v in r.metrics.to_dict().items()
                             if k in KEYS}  # fmt: skip
            rows[r.label]["recovered"] = r.metrics.recovered_at_s is not None
            rows[r.label]["recovered_at_s"] = r.metrics.recovered_at_s
            rows[r.label]["runtime_s"] = r.runtime_s
        loops = {n: loop.counts() for n, loop in res.loops.items()}
        n_frames = len(res.loops["isam2"].records)
        per_drive[name] = {
            "rows": rows,
            "loops": loops,
            "events": {n: [e.__dict__ for e in loop.events] for n, loop in res.loops.items()},
            "registration_hz": n_frames / args.duration_s,
            "seconds_per_registered_frame": loops["isam2"]["seconds_per_registration"],
            "keeps_up_with_real_time": loops["isam2"]["seconds_per_registration"] * n_frames / args.duration_s <= 1,
            "simulation_s": t_sim,
            "tracking_s": time.perf_counter() - t0 - t_sim,
        }
        print(f"{name}: " + ", ".join(f"{k} {v['ape_mean_m']:.2f}" for k, v in rows.items())
              + f" m; losses {sum(c['losses'] for c in loops.values())}", flush=True)  # fmt: skip

    mean = {row: {k: float(np.mean([d["rows"][row][k] for d in per_drive.values()])) for k in KEYS[:4]}
            for row in CLOSED_LOOP_ROWS}  # fmt: skip
    for row in CLOSED_LOOP_ROWS:
        mean[row]["tracked_drives"] = sum(d["rows"][row]["tracked"] for d in per_drive.values())
        mean[row]["recovered_drives"] = sum(d["rows"][row]["recovered"] for d in per_drive.values())
    print(f"\n{len(per_drive)} held-out drives of {args.duration_s:.0f} s, registration every "
          f"{cfg.tracking.register_every_n} rendered frame (1 Hz)")  # fmt: skip
    print(f"{'drive':16s} " + " ".join(f"{r:>15s}" for r in CLOSED_LOOP_ROWS)
          + "   (mean APE m; * = lost, r = lost and recovered)")  # fmt: skip
    for name, d in per_drive.items():
        marks = {r: " " if d["rows"][r]["tracked"] else "r" if d["rows"][r]["recovered"] else "*"
                 for r in CLOSED_LOOP_ROWS}  # fmt: skip
        cells = [f"{d['rows'][r]['ape_mean_m']:14.2f}{marks[r]}" for r in CLOSED_LOOP_ROWS]
        print(f"{name:16s} " + " ".join(cells))
    print(f"{'mean':16s} " + " ".join(f"{mean[r]['ape_mean_m']:14.2f} " for r in CLOSED_LOOP_ROWS))
    print(f"{'RMSE (mean)':16s} " + " ".join(f"{mean[r]['ape_rmse_m']:14.2f} " for r in CLOSED_LOOP_ROWS))
    print(f"{'max (mean)':16s} " + " ".join(f"{mean[r]['ape_max_m']:14.2f} " for r in CLOSED_LOOP_ROWS))
    print(f"{'yaw deg (mean)':16s} " + " ".join(f"{mean[r]['yaw_mean_deg']:14.2f} " for r in CLOSED_LOOP_ROWS))
    for loop in ("ekf", "isam2"):
        c = [d["loops"][loop] for d in per_drive.values()]
        print(f"{loop} loop: {sum(x['losses'] for x in c)} losses, {sum(x['recoveries'] for x in c)} recoveries, "
              f"{sum(x['wide'] for x in c)} wide searches, {sum(x['rejected'] for x in c)} of "
              f"{sum(x['registrations'] for x in c)} registrations rejected")  # fmt: skip
    spf = float(np.mean([d["seconds_per_registered_frame"] for d in per_drive.values()]))
    print(f"time per registered frame: {spf:.2f} s (1 Hz registration keeps up with real time: {spf <= 1.0})")

    n = len(per_drive)
    e, b, o = (mean[r]["ape_mean_m"] for r in ("ekf", "batch", "isam2_online"))
    checks = {
        "every drive tracked by every estimator but IMU-only": all(
            mean[r]["tracked_drives"] == n for r in CLOSED_LOOP_ROWS if r != "imu_only"
        ),
        "EKF mean APE <= 1.0 m": e <= 1.0,
        "batch <= 0.75 x EKF": b <= 0.75 * e,
        "batch <= 0.6 m": b <= 0.6,
        "online iSAM2 <= EKF": o <= e,
        "IMU-only > 50 m": mean["imu_only"]["ape_mean_m"] > 50.0,
    }
    # the orderings are checked on the mean over the drives; per drive they say how close each one is
    orderings = {}
    for a, b in (("isam2_online", "ekf"), ("batch", "ekf"), ("batch", "isam2_online")):
        per = {n: d["rows"][a]["ape_mean_m"] / d["rows"][b]["ape_mean_m"] for n, d in per_drive.items()}
        orderings[f"{a} / {b}"] = {"per_drive": per, "within_drive_spread": min(per.values()) <= 1 <= max(per.values())}
    print("\nper-drive ratios of the orderings ('within': the drives disagree, one drive could not call it):")
    for name, o in orderings.items():
        per = ", ".join(f"{v:.2f}" for v in o["per_drive"].values())
        print(f"  {name:<24} [{per}]{'  within' if o['within_drive_spread'] else ''}")
    print()
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    write_json_atomic(args.out, {
        "benchmark": "bench_tracking",
        "drives": per_drive,
        "mean": mean,
        "duration_s": args.duration_s,
        "model_info": info,
        "tracking": asdict(cfg.tracking),
        "overrides": args.overrides,
        "seconds_per_registered_frame": spf,
        "orderings": orderings,
        "checks": checks,
    })  # fmt: skip
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
