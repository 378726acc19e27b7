"""Simulated registrations on a synthetic drive: EKF, online and smoothed iSAM2 and batch smoothing, without and
with gross outliers.

Drive: ``random_drive_motion`` (seed 1, 300 s), IMU at 100 Hz with the simulator's default (KITTI-grade) noise,
(x, y, yaw) measurements at 10 Hz with sigma 0.5 m and 0.5 deg (honest covariances). The estimators' shipped
configs (the graph's IMU noise is theirs, not set to the simulator's). Targets: batch APE < online
iSAM2 APE <= EKF APE (without the kernel); with 20% gross outliers (5 to 50 m off, same claimed covariance) the
robust smoother's (the shipped Cauchy kernel) APE within 1.5 times its outlier-free APE. The non-robust
smoother and the EKF (with its Mahalanobis gate) are reported on the outliers too.

    python benchmarks/bench_sim_registration.py [--out ...] [--duration-s 300]

Exits 1 when a goal is missed. The matrix of faults and IMU noise with the default configuration is
benchmarks/bench_robustness.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.config import load_config  # noqa: E402
from geoloc.experiment import (  # noqa: E402
    StartConfig,
    comparison_dict,
    format_table,
    load_estimator_config,
    prepare_inputs,
    run_named,
)
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu  # noqa: E402
from geoloc.sim.measurements import simulate_pose_measurements  # noqa: E402
from geoloc.sim.motion import random_drive_motion  # noqa: E402
from geoloc.types import Drive, PoseSeries  # noqa: E402

RATE_HZ = 10.0
SIGMA_XY_M = 0.5
SIGMA_YAW_DEG = 0.5
OUTLIER_FRACTION = 0.2
ROBUST: list[str] = []  # the shipped graph's kernel (Cauchy, k = 3)
NOT_ROBUST = ["graph.measurement.robust=none"]


def sim_drive(seed: int, duration_s: float, outlier_fraction: float) -> Drive:
    """The synthetic drive: ground truth at the measurement rate, IMU at 100 Hz, measurements at 10 Hz."""
    motion = random_drive_motion(seed=seed, duration_s=duration_s)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(seed + 1))
    meas = simulate_pose_measurements(
        motion,
        RATE_HZ,
        SIGMA_XY_M,
        np.deg2rad(SIGMA_YAW_DEG),
        np.random.default_rng(seed + 2),
        outlier_fraction=outlier_fraction,
    )
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in meas]])
    gt = motion.at(t_gt).poses()
    return Drive(name=f"sim_seed{seed}", imu=imu, ground_truth=PoseSeries(gt.t_s, gt.T_world_body), measurements=meas)


def run_case(drive: Drive, robust: bool, names=("ekf", "isam2", "batch")) -> list:
    start = load_config(StartConfig, None, ["sigma_xy_m=0.5", "sigma_yaw_deg=0.5", "velocity_sigma_mps=0.1"])
    inputs = prepare_inputs(drive, start)
    extra = ROBUST if robust else NOT_ROBUST  # the shipped graph otherwise (its IMU noise above the simulator's)
    runs = []
    for name in names:
        cfg = load_estimator_config(name, None, extra if name in ("isam2", "batch") else [])
        runs.extend(run_named(name, inputs, cfg, progress=True))
    return runs


def _ape(runs, label: str) -> float:
    return next(r.metrics.ape_mean_m for r in runs if r.label == label)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_sim_registration.json"))
    parser.add_argument("--duration-s", type=float, default=300.0)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)

    clean = sim_drive(args.seed, args.duration_s, 0.0)
    dirty = sim_drive(args.seed, args.duration_s, OUTLIER_FRACTION)
    cases = {
        "clean": run_case(clean, robust=False),
        "clean_robust": run_case(clean, robust=True, names=("isam2", "batch")),
        "outliers": run_case(dirty, robust=False),
        "outliers_robust": run_case(dirty, robust=True, names=("isam2", "batch")),
    }
    result: dict = {
        "benchmark": "bench_sim_registration",
        "duration_s": args.duration_s,
        "seed": args.seed,
        "rate_hz": RATE_HZ,
        "sigma_xy_m": SIGMA_XY_M,
        "sigma_yaw_deg": SIGMA_YAW_DEG,
        "outlier_fraction": OUTLIER_FRACTION,
        "robust": ROBUST,
        "cases": {},
    }
    for name, runs in cases.items():
        print(f"\n{name}:")
        print(format_table(runs))
        result["cases"][name] = comparison_dict(runs)["estimators"]
    c, cr, o, orob = (cases[k] for k in ("clean", "clean_robust", "outliers", "outliers_robust"))
    checks = {
        "batch < isam2_online": _ape(c, "batch") < _ape(c, "isam2_online"),
        "isam2_online <= ekf": _ape(c, "isam2_online") <= _ape(c, "ekf"),
        "robust batch with outliers <= 1.5 x its clean": _ape(orob, "batch") <= 1.5 * _ape(cr, "batch"),
    }
    print()
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    print(
        f"robust batch APE: clean {_ape(cr, 'batch'):.3f} m, outliers {_ape(orob, 'batch'):.3f} m; non-robust batch "
        f"with outliers {_ape(o, 'batch'):.3f} m; EKF with outliers {_ape(o, 'ekf'):.3f} m"
    )
    result["checks"] = checks
    write_json_atomic(args.out, result)
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
