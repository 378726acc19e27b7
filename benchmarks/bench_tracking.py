"""Geo-tracking on held-out synthetic drives, end to end: every estimator in the closed loop with the shipped model.

Twelve towns never used in training, validation, tuning or the other benchmarks (seeds 6201-6212, four per
style), 3 minutes of driving each, one rendered and registered frame a second, and rural_6103, a known hard case
(a long straight road between uniform fields). Per drive, per style and on average: APE mean, RMSE and max, mean
yaw error, tracked (never off by more than the metrics' threshold for long) or lost, and then recovered (back
within the threshold to the end), for IMU-only, the EKF (the paper's baseline), online and smoothed iSAM2, batch
and batch after the second pass; the losses and recoveries the loops counted themselves; the lidar odometry's
motions; the calibrated registrations' coverage (the share of accepted registrations whose position error lies
inside their 2-sigma ellipse, in the directions they measure) per style; the registration rate and the time per
registered frame (does the loop keep up with real time?).

Goals (issue 20), with the default configuration (configs/, the shipped model): no drive lost by the EKF, online
iSAM2, smoothed iSAM2 or batch; per style, mean APE of the EKF <= 0.6 m, of online iSAM2 <= the EKF's, of batch
<= 0.3 m; per style, the registrations' 2-sigma coverage within [80, 95] %. Exits 1 when one is missed.

    python benchmarks/bench_tracking.py [--drives 6201:urban,...] [--duration-s 180] [--work runs/bench_tracking]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.aerial import TileSource  # noqa: E402
from geoloc.calibration import calibration_quality  # noqa: E402
from geoloc.estimation.registry import estimator_names  # noqa: E402
from geoloc.experiment import load_run_configs  # noqa: E402
from geoloc.experiment.closed_loop import closed_loop_rows, run_closed_loop  # noqa: E402
from geoloc.geometry import wrap_angle_rad  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.drive import open_drive  # noqa: E402
from geoloc.model.registration import load_model  # noqa: E402
from geoloc.sim.drive import ensure_drive  # noqa: E402

STYLES = ("urban", "suburban", "rural")
DRIVES = ",".join(f"{6201 + i}:{STYLES[i % 3]}" for i in range(12)) + ",6103:rural"
ROWS = closed_loop_rows()
GOAL_ROWS = ("ekf", "isam2_online", "isam2_smoothed", "batch")
KEYS = ("ape_mean_m", "ape_rmse_m", "ape_max_m", "yaw_mean_deg", "tracked")


def registration_errors(drive, records) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The accepted registrations' errors (x_m, y_m, yaw_rad), covariances and measured degrees of freedom
    (position, all): (N, 3), (N, 3, 3), (N,), (N,)."""
    gt = drive.ground_truth
    e, C, k_xy, k = [], [], [], []
    for r in records:
        c = r.calibrated
        if r.status != "accepted" or c is None:
            continue
        i = gt.index_at(r.t_s, 0.05)
        if i is None:
            continue
        d = np.asarray(c.xy_yaw) - gt.xy_yaw[i]
        d[2] = wrap_angle_rad(d[2])
        e.append(d)
        C.append(c.cov)
        k_xy.append(2 if c.position_measured else 1)
        k.append(max(1, 3 - c.unmeasured))
    return np.array(e).reshape(-1, 3), np.array(C).reshape(-1, 3, 3), np.array(k_xy, int), np.array(k, int)


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--drives", default=DRIVES, metavar="SEED:STYLE,...", help="held-out towns (seeds >= 6000)")
    p.add_argument("--duration-s", type=float, default=180.0)
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_tracking"), help="simulated drives")
    p.add_argument("--out", default=str(here / "results" / "bench_tracking.json"))
    p.add_argument("--progress", action="store_true")
    p.add_argument("--model", default=None, help="model file (default: the shipped model; for development)")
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
    model, info = load_model(args.model)
    cfg = load_run_configs(estimator_names(), args.overrides)
    per_drive, errors = {}, {}
    for seed, style in towns:
        name = f"{style}_{seed}"
        t0 = time.perf_counter()
        root = Path(args.work) / name
        ensure_drive(root, seed, style, args.duration_s, progress=args.progress)
        t_sim = time.perf_counter() - t0
        drive = open_drive(root)
        res = run_closed_loop(drive, model, TileSource(root / "aerial"), cfg, progress=args.progress)
        rows = {}
        for r in res.runs:
            rows[r.label] = {k: (bool(v) if k == "tracked" else float(v)) for k, v in r.metrics.to_dict().items()
                             if k in KEYS}  # fmt: skip
            rows[r.label]["recovered"] = r.metrics.recovered_at_s is not None
            rows[r.label]["recovered_at_s"] = r.metrics.recovered_at_s
            rows[r.label]["runtime_s"] = r.runtime_s
        loops = {n: loop.counts() for n, loop in res.loops.items()}
        n_frames = len(res.loops["isam2"].records)
        reg = [registration_errors(drive, loop.records) for loop in res.loops.values()]
        errors[name] = tuple(np.concatenate([x[j] for x in reg]) for j in range(4))  # every loop's, for coverage
        per_drive[name] = {
            "style": style,
            "registration_coverage": calibration_quality(*errors[name]),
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
            for row in ROWS}  # fmt: skip
    styles = [st for st in STYLES if any(d["style"] == st for d in per_drive.values())]
    by_style, coverage = {}, {}
    for st in styles:
        ds = [d for d in per_drive.values() if d["style"] == st]
        by_style[st] = {row: float(np.mean([d["rows"][row]["ape_mean_m"] for d in ds])) for row in ROWS}
        coverage[st] = calibration_quality(*(np.concatenate([errors[n][j] for n, d in per_drive.items()
                                                             if d["style"] == st]) for j in range(4)))  # fmt: skip
    for row in ROWS:
        mean[row]["tracked_drives"] = sum(d["rows"][row]["tracked"] for d in per_drive.values())
        mean[row]["recovered_drives"] = sum(d["rows"][row]["recovered"] for d in per_drive.values())
    print(f"\n{len(per_drive)} held-out drives of {args.duration_s:.0f} s, registration every "
          f"{cfg.tracking.register_every_n} rendered frame (1 Hz)")  # fmt: skip
    print(f"{'drive':16s} " + " ".join(f"{r:>15s}" for r in ROWS)
          + "   (mean APE m; * = lost, r = lost and recovered)")  # fmt: skip
    for name, d in per_drive.items():
        marks = {r: " " if d["rows"][r]["tracked"] else "r" if d["rows"][r]["recovered"] else "*"
                 for r in ROWS}  # fmt: skip
        cells = [f"{d['rows'][r]['ape_mean_m']:14.2f}{marks[r]}" for r in ROWS]
        print(f"{name:16s} " + " ".join(cells))
    print(f"{'mean':16s} " + " ".join(f"{mean[r]['ape_mean_m']:14.2f} " for r in ROWS))
    print(f"{'RMSE (mean)':16s} " + " ".join(f"{mean[r]['ape_rmse_m']:14.2f} " for r in ROWS))
    print(f"{'max (mean)':16s} " + " ".join(f"{mean[r]['ape_max_m']:14.2f} " for r in ROWS))
    print(f"{'yaw deg (mean)':16s} " + " ".join(f"{mean[r]['yaw_mean_deg']:14.2f} " for r in ROWS))
    for st in styles:
        print(f"{'mean ' + st:16s} " + " ".join(f"{by_style[st][r]:14.2f} " for r in ROWS))
    for st in styles:
        c = coverage[st]
        if c.get("frames"):
            print(f"registrations, {st}: {c['frames']} accepted, inside 1/2/3 sigma {100 * c['inside_1sigma']:.0f} / "
                  f"{100 * c['inside_2sigma']:.0f} / {100 * c['inside_3sigma']:.0f} %, NEES median "
                  f"{c['nees_median']:.2f}")  # fmt: skip
    for loop in ("ekf", "isam2"):
        c = [d["loops"][loop] for d in per_drive.values()]
        print(f"{loop} loop: {sum(x['losses'] for x in c)} losses, {sum(x['recoveries'] for x in c)} recoveries, "
              f"{sum(x['wide'] for x in c)} wide searches, {sum(x['rejected'] for x in c)} of "
              f"{sum(x['registrations'] for x in c)} registrations rejected; lidar odometry "
              f"{sum(x['motions'] for x in c)} motions, {sum(x['motion_failures'] for x in c)} frames without, "
              f"{1e3 * float(np.mean([x['seconds_per_odometry'] for x in c])):.0f} ms each")  # fmt: skip
    spf = float(np.mean([d["seconds_per_registered_frame"] for d in per_drive.values()]))
    print(f"time per registered frame: {spf:.2f} s (1 Hz registration keeps up with real time: {spf <= 1.0})")
    latency = {loop: {k: float(np.mean([d["loops"][loop][k] for d in per_drive.values()]))
                      for k in ("latency_mean_s", "latency_p95_s")} for loop in ("ekf", "isam2")}  # fmt: skip
    print(
        "latency per frame (frame in -> pose out: registration, odometry, update): "
        + ", ".join(
            f"{loop} mean {v['latency_mean_s']:.3f} s, p95 {v['latency_p95_s']:.3f} s" for loop, v in latency.items()
        )
    )

    n = len(per_drive)
    checks = {
        "no drive lost by the EKF, online or smoothed iSAM2, batch": all(
            mean[r]["tracked_drives"] == n for r in GOAL_ROWS
        ),
    }
    for st in styles:
        b = by_style[st]
        checks[f"{st}: EKF mean APE <= 0.6 m"] = b["ekf"] <= 0.6
        checks[f"{st}: online iSAM2 <= EKF"] = b["isam2_online"] <= b["ekf"]
        checks[f"{st}: batch <= 0.3 m"] = b["batch"] <= 0.3
        cov2 = coverage[st].get("inside_2sigma", float("nan"))
        checks[f"{st}: registrations' 2-sigma coverage in [80, 95] %"] = bool(0.80 <= cov2 <= 0.95)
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
        "mean_by_style": by_style,
        "registration_coverage_by_style": coverage,
        "duration_s": args.duration_s,
        "model": args.model or "shipped",
        "model_info": info,
        "tracking": asdict(cfg.tracking),
        "overrides": args.overrides,
        "seconds_per_registered_frame": spf,
        "latency_per_frame_s": latency,
        "orderings": orderings,
        "checks": checks,
    })  # fmt: skip
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
