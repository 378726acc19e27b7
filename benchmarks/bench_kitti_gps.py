"""Real KITTI IMU (100 Hz) and GPS (1 Hz) from the gtsam wheel: every 10th GPS epoch as a position-only
measurement, the other GPS epochs held out for evaluation.

Target: smoothed 2-D RMSE on the held-out epochs <= 0.70 m (aim 0.5 m; GTSAM's IMUKittiExampleGPS.py, once it
runs, gets 0.77 m). Also reported: online (causal) iSAM2, the EKF, IMU-only and iSAM2's per-update time
(GTSAM's example: 0.47 ms median on these logs).

Config (the overrides below, on top of configs/estimators/*.yaml; reasons in docs/estimators.md): the gyroscope
density of the logs' metadata (1.75e-4 rad/s/sqrt(Hz)) leaves the IMU factors' roll and pitch residuals at 3 to
5 sigma, 2e-3 makes them consistent; height prior 1 m (the logs' GPS height stays within -1.9..0.7 m); a loose
non-holonomic constraint (0.3 m/s: the IMU is not at the rear axle), refrozen 3 times in batch; GPS sigma 0.1 m
(the OXTS RT3003's differential figure; GTSAM's example assumes 0.265 m). The vehicle moves at the start: the
initial velocity is unknown (0 +- 10 m/s), as in GTSAM's example. The logs' GPS is also the ground truth, so the
floor of the held-out error is the GPS noise.

    /work/venv/bin/python benchmarks/bench_kitti_gps.py [--out benchmarks/results/bench_kitti_gps.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.config import load_config  # noqa: E402
from geoloc.io.atomic import write_text_atomic  # noqa: E402
from geoloc.io.gtsam_kitti import gtsam_kitti_drive  # noqa: E402
from geoloc.metrics import evaluate_trajectory  # noqa: E402
from runners._estimators import (  # noqa: E402
    StartConfig,
    comparison_dict,
    format_table,
    load_estimator_config,
    prepare_inputs,
    run_named,
)

EVERY_N = 10
GPS_SIGMA_M = 0.1
GRAPH = [
    "graph.imu.gyro_sigma_radps=2e-3",
    "graph.imu.gyro_bias_rw_sigma_radps=1e-5",
    "graph.constraints.z_sigma_m=1",
    "graph.constraints.nonholonomic=true",
    "graph.constraints.lateral_sigma_mps=0.3",
    "graph.constraints.vertical_sigma_mps=0.3",
]
OVERRIDES = {
    "imu_only": [],
    "ekf": [],
    # online, the constraint's directions are frozen at the predicted heading, which position-only fixes every
    # 10 s leave degrees off: iSAM2 runs without it
    "isam2": [*GRAPH, "graph.constraints.nonholonomic=false", "isam2.lag_s=30"],
    "batch": [*GRAPH, "batch.nonholonomic_passes=3"],
}
START = ["velocity=unknown", "sigma_xy_m=0.1", "sigma_yaw_deg=5"]
TARGET_RMSE_M = 0.70


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_kitti_gps.json"))
    args = parser.parse_args(argv)

    drive = gtsam_kitti_drive(every_n=EVERY_N, gps_sigma_m=GPS_SIGMA_M)
    inputs = prepare_inputs(drive, load_config(StartConfig, None, START))
    runs = []
    for name in ("imu_only", "ekf", "isam2", "batch"):
        runs.extend(run_named(name, inputs, load_estimator_config(name, None, OVERRIDES[name]), progress=True))
    print(f"KITTI gtsam logs: {len(inputs.measurements)} GPS fixes used, {len(inputs.held_out_t_s)} held out\n")
    print("held-out epochs:")
    print(format_table(runs, held_out=True))
    print("\nall epochs:")
    print(format_table(runs))
    result = comparison_dict(
        runs,
        {
            "benchmark": "bench_kitti_gps",
            "every_n": EVERY_N,
            "gps_sigma_m": GPS_SIGMA_M,
            "overrides": OVERRIDES,
            "start": START,
            "target_held_out_rmse_m": TARGET_RMSE_M,
            "gtsam_example": {"held_out_rmse_m": 0.77, "all_rmse_m": 0.73, "update_ms_median": 0.47},
        },
    )
    # the first 10 s have no fix and an unknown velocity: also the held-out epochs after the first fix
    t_fix = inputs.measurements[0].t_s
    after = inputs.held_out_t_s[inputs.held_out_t_s > t_fix]
    print(f"\nheld-out RMSE after the first fix ({len(after)} epochs):")
    for r in runs:
        m = evaluate_trajectory(r.trajectory, inputs.ground_truth, t_eval_s=after)
        result["estimators"][r.label]["held_out_after_first_fix"] = m.to_dict()
        print(f"  {r.label:<16}{m.ape_rmse_m:>10.3f} m (mean {m.ape_mean_m:.3f} m, max {m.ape_max_m:.3f} m)")
    smoothed = {r.label: r.metrics_held_out.ape_rmse_m for r in runs if r.label in ("batch", "isam2_smoothed")}
    isam2 = result["estimators"]["isam2_online"]
    print(f"\niSAM2 per update: median {isam2['update_ms_median']:.3f} ms, p95 {isam2['update_ms_p95']:.3f} ms")
    ok = min(smoothed.values()) <= TARGET_RMSE_M
    print(f"smoothed held-out RMSE {smoothed} (target <= {TARGET_RMSE_M} m): {'PASS' if ok else 'FAIL'}")
    result["pass"] = ok
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
