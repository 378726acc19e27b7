"""Real KITTI IMU (100 Hz) and GPS (1 Hz) from the gtsam wheel: every 10th GPS epoch as a position-only
measurement, the other GPS epochs held out for evaluation; GTSAM's own IMUKittiExampleGPS run on the same data as
a peer, in the same process.

Target: smoothed 2-D RMSE on the held-out epochs <= 0.70 m (aim 0.5 m). Also reported: online (causal) iSAM2, the
EKF, IMU-only and iSAM2's per-update time.

Peer: GTSAM's IMUKittiExampleGPS (benchmarks/_gtsam_kitti_example.py: the wheel's Python example, QR instead of
its CHOLESKY, which fails on gtsam 4.3, and where the example still diverges, as at --every-n 6 and 7, a rerun
with relinearizeSkip 1 recorded under ``fallback``; reasons and every other change there), run after geoloc's
estimators in this process on this machine. It gets exactly geoloc's fixes (GPS epochs i % every_n == 0 after
the start; checked) and is evaluated by the same metric code at the same held-out epochs and at all epochs; its
figures go under ``gtsam_example`` in the JSON (held_out_rmse_m, all_rmse_m, update_ms_median, update_ms_p95, total_s,
n_updates, ...), in place of the constants this file carried before (0.77 m, 0.73 m, 0.47 ms, measured elsewhere).
``ratios_to_gtsam_example``: geoloc's batch / smoothed / online iSAM2 / EKF held-out RMSE over the peer's, and
geoloc's iSAM2 per-update time (median, p95; ``time.perf_counter`` around the smoother update, as in
factors/isam2.py) over the peer's (``time.perf_counter`` around its ``isam.update`` + ``calculateEstimate``, the
work the example does per step); also the CPU-time ratio and the ratio to the peer's ``isam.update`` alone.
``gtsam_example_cpp_bias``: the same example with the C++ file's per-interval bias random walk (context only).
The ratios are reported, not checked: the 0.70 m target is absolute (it was not derived from the peer's figure),
and the exit status is as before.

Config: the profile configs/profiles/gtsam_kitti.yaml, the one that ``geoloc compare DRIVE --profile gtsam_kitti``
applies (reasons in docs/estimators.md): gyroscope density 4e-3 instead of the default 5.25e-4, the IMU's own
accelerometer bias walk, height prior 1 m, attitude prior 0.02 rad, no robust kernel, no gate online, GPS sigma
0.1 m, initial velocity unknown. The logs' GPS is also the ground
truth, so the floor of the held-out error is the GPS noise. The same table from the command line (without the peer):

    geoloc convert gtsam-kitti --out runs/kitti --every-n 10
    geoloc compare runs/kitti --out runs/kitti/compare --profile gtsam_kitti

    python benchmarks/bench_kitti_gps.py [--every-n 10] [--out benchmarks/results/bench_kitti_gps.json]

Exits 1 when a goal is missed: smoothed iSAM2 and batch held-out RMSE <= 0.70 m, online iSAM2 <= the EKF (on the
held-out epochs, and on those after the first fix).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _gtsam_kitti_example import (  # noqa: E402
    evaluate_peer,
    load_example_data,
    peer_trajectory,
    run_gtsam_kitti_example,
)

from geoloc.estimation.registry import estimator_names  # noqa: E402
from geoloc.experiment import comparison_dict, format_table, load_run_configs, run_configs  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.gtsam_kitti import gtsam_kitti_drive  # noqa: E402
from geoloc.metrics import evaluate_trajectory  # noqa: E402

EVERY_N = 10
PROFILE = "gtsam_kitti"
TARGET_RMSE_M = 0.70


#: geoloc's rows compared with the peer's accuracy
PEER_ROWS = ("batch", "isam2_smoothed", "isam2_online", "ekf")


def run_peer(every_n: int, inputs, runs, result: dict, metrics_cfg, after_first_fix: np.ndarray) -> dict:
    """Runs GTSAM's IMUKittiExampleGPS on the same fixes, evaluates it like geoloc's rows, prints its figures and
    the ratios; returns the JSON keys ``gtsam_example``, ``gtsam_example_cpp_bias``, ``ratios_to_gtsam_example``."""
    data = load_example_data()
    peers = {}
    for key, bias_count in (("gtsam_example", "cumulative"), ("gtsam_example_cpp_bias", "interval")):
        run = run_gtsam_kitti_example(every_n, bias_count=bias_count, data=data)
        used = np.array([m.t_s for m in inputs.measurements])
        if len(run.used_t_s) != len(used) or not np.allclose(run.used_t_s, used, rtol=0.0, atol=1e-6):
            raise RuntimeError(f"the peer's fixes ({len(run.used_t_s)}) are not geoloc's ({len(used)})")
        peer = evaluate_peer(run, inputs.ground_truth, inputs.held_out_t_s, inputs.epochs_t_s, metrics_cfg)
        for what, n in (("held_out", len(inputs.held_out_t_s)), ("all", len(inputs.epochs_t_s))):
            if peer[what]["n_epochs"] != n:
                raise RuntimeError(f"the peer is evaluated at {peer[what]['n_epochs']} {what} epochs, geoloc at {n}")
        traj = peer_trajectory(run, label=key)
        after = evaluate_trajectory(traj, inputs.ground_truth, metrics_cfg, t_eval_s=after_first_fix)
        peer["held_out_after_first_fix"] = after.to_dict()
        peers[key] = peer
    peer = peers["gtsam_example"]

    est = result["estimators"]
    isam2 = next(r for r in runs if r.label == "isam2_online").estimator
    cpu = np.asarray(isam2.update_cpu_times_s[1:])  # as update_ms_median: the first (seed) update left out
    geoloc_cpu_median = float(np.median(cpu) * 1e3) if len(cpu) else float("nan")
    geoloc_after = {k: est[k]["held_out_after_first_fix"]["ape_rmse_m"] for k in PEER_ROWS}
    ratios = {
        "held_out_rmse": {k: est[k]["held_out"]["ape_rmse_m"] / peer["held_out_rmse_m"] for k in PEER_ROWS},
        "all_rmse": {k: est[k]["ape_rmse_m"] / peer["all_rmse_m"] for k in PEER_ROWS},
        "held_out_after_first_fix_rmse": {
            k: geoloc_after[k] / peer["held_out_after_first_fix"]["ape_rmse_m"] for k in PEER_ROWS
        },
        "isam2_update_ms_median": est["isam2_online"]["update_ms_median"] / peer["update_ms_median"],
        "isam2_update_ms_p95": est["isam2_online"]["update_ms_p95"] / peer["update_ms_p95"],
        "isam2_update_cpu_ms_median": geoloc_cpu_median / peer["update_cpu_ms_median"],
        "isam2_update_ms_median_over_peer_isam_update_only": est["isam2_online"]["update_ms_median"]
        / peer["isam2_update_only_ms_median"],
        "isam2_runtime_over_peer_total": est["isam2_online"]["runtime_s"] / peer["total_s"],
        "note": "geoloc / peer; < 1: geoloc better (RMSE) or faster (time). geoloc's iSAM2 time per update: its "
        "smoother update (fixed lag, constraints); the peer's: isam.update + calculateEstimate per step",
    }
    fb = f", fell back: {peer['fallback']}" if peer["fallback"] else ""
    print(
        f"\nGTSAM IMUKittiExampleGPS, run here ({peer['n_used_fixes']} fixes, {peer['factorization']}, "
        f"relinearizeSkip {peer['relinearize_skip']}{fb}):"
    )
    head = f"{'estimator':<16}{'held-out m':>12}{'ratio':>8}{'after fix m':>12}{'ratio':>8}{'all m':>10}{'ratio':>8}"
    print(head)
    print("-" * len(head))
    after_peer = peer["held_out_after_first_fix"]["ape_rmse_m"]
    print(
        f"{'gtsam_example':<16}{peer['held_out_rmse_m']:>12.3f}{1.0:>8.2f}{after_peer:>12.3f}{1.0:>8.2f}"
        f"{peer['all_rmse_m']:>10.3f}{1.0:>8.2f}"
    )
    for k in PEER_ROWS:
        print(
            f"{k:<16}{est[k]['held_out']['ape_rmse_m']:>12.3f}{ratios['held_out_rmse'][k]:>8.2f}"
            f"{geoloc_after[k]:>12.3f}{ratios['held_out_after_first_fix_rmse'][k]:>8.2f}"
            f"{est[k]['ape_rmse_m']:>10.3f}{ratios['all_rmse'][k]:>8.2f}"
        )
    cpp = peers["gtsam_example_cpp_bias"]
    print(
        f"{'(C++ bias walk)':<16}{cpp['held_out_rmse_m']:>12.3f}{'':>8}"
        f"{cpp['held_out_after_first_fix']['ape_rmse_m']:>12.3f}{'':>8}{cpp['all_rmse_m']:>10.3f}"
    )
    online = peer["online_held_out_after_first_update"]
    if online is not None:
        print(
            f"(the example's online estimate, read after each update from its first on: held-out RMSE "
            f"{online['ape_rmse_m']:.3f} m at {online['n_epochs']} epochs)"
        )
    head = f"{'per update':<16}{'median ms':>12}{'p95 ms':>10}{'cpu med ms':>12}{'updates':>9}{'total s':>9}"
    print("\n" + head)
    print("-" * len(head))
    print(
        f"{'gtsam_example':<16}{peer['update_ms_median']:>12.3f}{peer['update_ms_p95']:>10.3f}"
        f"{peer['update_cpu_ms_median']:>12.3f}{peer['n_updates']:>9d}{peer['total_s']:>9.2f}"
    )
    n_geoloc = len(isam2.update_times_s)
    print(
        f"{'isam2 (geoloc)':<16}{est['isam2_online']['update_ms_median']:>12.3f}"
        f"{est['isam2_online']['update_ms_p95']:>10.3f}{geoloc_cpu_median:>12.3f}{n_geoloc:>9d}"
        f"{est['isam2_online']['runtime_s']:>9.2f}"
    )
    print(
        f"{'ratio':<16}{ratios['isam2_update_ms_median']:>12.2f}{ratios['isam2_update_ms_p95']:>10.2f}"
        f"{ratios['isam2_update_cpu_ms_median']:>12.2f}{'':>9}{ratios['isam2_runtime_over_peer_total']:>9.2f}"
    )
    print(
        f"(the peer's isam.update alone: median {peer['isam2_update_only_ms_median']:.3f} ms; geoloc's over it "
        f"{ratios['isam2_update_ms_median_over_peer_isam_update_only']:.2f})\n"
    )
    return {**peers, "ratios_to_gtsam_example": ratios}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="default benchmarks/results/bench_kitti_gps[_every<N>].json")
    parser.add_argument("--every-n", type=int, default=EVERY_N, help=f"use every n-th GPS fix (default {EVERY_N})")
    parser.add_argument("--profile", default=PROFILE, help=f"profile name or YAML file (default {PROFILE})")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="as geoloc compare's, on top of the profile")
    args = parser.parse_args(argv)
    suffix = "" if args.every_n == EVERY_N else f"_every{args.every_n}"
    args.out = args.out or str(Path(__file__).parent / "results" / f"bench_kitti_gps{suffix}.json")

    cfg = load_run_configs(estimator_names(), args.overrides, args.profile)
    # the drive as `geoloc convert gtsam-kitti --every-n 10` writes it (GTSAM's GPS sigma; the profile sets 0.1 m)
    drive = gtsam_kitti_drive(every_n=args.every_n)
    inputs, runs = run_configs(drive, cfg, progress=True)
    print(f"KITTI gtsam logs: {len(inputs.measurements)} GPS fixes used, {len(inputs.held_out_t_s)} held out\n")
    print("held-out epochs:")
    print(format_table(runs, held_out=True))
    print("\nall epochs:")
    print(format_table(runs))
    result = comparison_dict(
        runs,
        {
            "benchmark": "bench_kitti_gps",
            "every_n": args.every_n,
            "profile": cfg.profile,
            "overrides": args.overrides,
            "target_held_out_rmse_m": TARGET_RMSE_M,
        },
    )
    # the first 10 s have no fix and an unknown velocity: also the held-out epochs after the first fix
    t_fix = inputs.measurements[0].t_s
    after = inputs.held_out_t_s[inputs.held_out_t_s > t_fix]
    print(f"\nheld-out RMSE after the first fix ({len(after)} epochs):")
    for r in runs:
        m = evaluate_trajectory(r.trajectory, inputs.ground_truth, cfg.metrics, t_eval_s=after)
        result["estimators"][r.label]["held_out_after_first_fix"] = m.to_dict()
        print(f"  {r.label:<16}{m.ape_rmse_m:>10.3f} m (mean {m.ape_mean_m:.3f} m, max {m.ape_max_m:.3f} m)")
    result.update(run_peer(args.every_n, inputs, runs, result, cfg.metrics, after))
    smoothed = {r.label: r.metrics_held_out.ape_rmse_m for r in runs if r.label in ("batch", "isam2_smoothed")}
    isam2 = result["estimators"]["isam2_online"]
    print(f"\niSAM2 per update: median {isam2['update_ms_median']:.3f} ms, p95 {isam2['update_ms_p95']:.3f} ms")
    ekf_after = result["estimators"]["ekf"]["held_out_after_first_fix"]["ape_rmse_m"]
    online_after = result["estimators"]["isam2_online"]["held_out_after_first_fix"]["ape_rmse_m"]
    checks = {
        f"smoothed iSAM2 held-out RMSE <= {TARGET_RMSE_M} m": smoothed["isam2_smoothed"] <= TARGET_RMSE_M,
        f"batch held-out RMSE <= {TARGET_RMSE_M} m": smoothed["batch"] <= TARGET_RMSE_M,
        "online iSAM2 <= EKF (held-out)": isam2["held_out"]["ape_rmse_m"]
        <= result["estimators"]["ekf"]["held_out"]["ape_rmse_m"],
        "online iSAM2 <= EKF (held-out after the first fix)": online_after <= ekf_after,
    }
    print(f"smoothed held-out RMSE {smoothed}")
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    result["checks"] = checks
    result["pass"] = all(checks.values())
    write_json_atomic(args.out, result)
    return 0 if result["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
