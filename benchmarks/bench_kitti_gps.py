"""Real KITTI IMU (100 Hz) and GPS (1 Hz) from the gtsam wheel: every 10th GPS epoch as a position-only
measurement, the other GPS epochs held out for evaluation.

Target: smoothed 2-D RMSE on the held-out epochs <= 0.70 m (aim 0.5 m; GTSAM's IMUKittiExampleGPS.py, once it
runs, gets 0.77 m). Also reported: online (causal) iSAM2, the EKF, IMU-only and iSAM2's per-update time
(GTSAM's example: 0.47 ms median on these logs).

Config: the profile configs/profiles/gtsam_kitti.yaml, the one that ``geoloc compare DRIVE --profile gtsam_kitti``
applies (reasons in docs/estimators.md): gyroscope density 2e-3 instead of the metadata's 1.75e-4, height prior 1 m,
loose non-holonomic constraint in batch, GPS sigma 0.1 m, initial velocity unknown. The logs' GPS is also the ground
truth, so the floor of the held-out error is the GPS noise. The same table from the command line:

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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.gtsam_kitti import gtsam_kitti_drive  # noqa: E402
from geoloc.metrics import evaluate_trajectory  # noqa: E402
from runners._estimators import (  # noqa: E402
    ESTIMATORS,
    comparison_dict,
    format_table,
    load_run_configs,
    run_configs,
)

EVERY_N = 10
PROFILE = "gtsam_kitti"
TARGET_RMSE_M = 0.70


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="default benchmarks/results/bench_kitti_gps[_every<N>].json")
    parser.add_argument("--every-n", type=int, default=EVERY_N, help=f"use every n-th GPS fix (default {EVERY_N})")
    parser.add_argument("--profile", default=PROFILE, help=f"profile name or YAML file (default {PROFILE})")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="as geoloc compare's, on top of the profile")
    args = parser.parse_args(argv)
    suffix = "" if args.every_n == EVERY_N else f"_every{args.every_n}"
    args.out = args.out or str(Path(__file__).parent / "results" / f"bench_kitti_gps{suffix}.json")

    cfg = load_run_configs(ESTIMATORS, args.overrides, args.profile)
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
            "gtsam_example": {"held_out_rmse_m": 0.77, "all_rmse_m": 0.73, "update_ms_median": 0.47},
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
