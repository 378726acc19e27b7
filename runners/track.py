"""``geoloc track DRIVE --estimator ekf|isam2 --out OUT``: online estimation of a drive (causal, and for iSAM2
also the fixed-lag smoothed trajectory). Writes OUT/<row>.tum, OUT/metrics.json and pictures."""

from __future__ import annotations

from geoloc.config import load_config
from geoloc.metrics import MetricsConfig
from runners._estimators import (
    StartConfig,
    add_common_arguments,
    load_estimator_config,
    overrides_of,
    print_tables,
    route_overrides,
    run_drive,
    write_outputs,
)

ONLINE = ("ekf", "isam2", "imu_only")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="online estimation of a drive (EKF or iSAM2)",
        description="Run one online estimator over a drive's IMU and measurements and evaluate it against the "
        "ground truth. Overrides: KEY=VALUE of the estimator's config (configs/estimators/<name>.yaml).",
    )
    add_common_arguments(p)
    p.add_argument("--estimator", choices=ONLINE, default="isam2", help="estimator (default isam2)")
    p.add_argument("--config", default=None, metavar="FILE", help="estimator config (default: configs/estimators)")
    p.set_defaults(func=run)


def run(args) -> int:
    ov = route_overrides(overrides_of(args), [args.estimator], default=args.estimator)
    cfg = load_estimator_config(args.estimator, args.config, ov[args.estimator])
    start = load_config(StartConfig, None, ov["start"])
    metrics_cfg = load_config(MetricsConfig, None, ov["metrics"])
    drive, inputs, runs = run_drive(
        args.drive, args.sequence, [args.estimator], {args.estimator: cfg}, start, metrics_cfg, not args.no_progress
    )
    print_tables(runs, inputs)
    write_outputs(args.out, runs, inputs, "metrics.json", {"drive": drive.name, "command": "track"})
    return 0
