"""``geoloc smooth DRIVE --out OUT``: batch Levenberg-Marquardt smoothing of a full drive. Writes OUT/batch.tum,
OUT/metrics.json and pictures."""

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


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "smooth",
        help="batch smoothing of a full drive (GTSAM Levenberg-Marquardt)",
        description="Smooth a whole drive in one factor graph and evaluate it against the ground truth. "
        "Overrides: KEY=VALUE of configs/estimators/batch.yaml.",
    )
    add_common_arguments(p)
    p.add_argument("--config", default=None, metavar="FILE", help="batch config (default: configs/estimators)")
    p.set_defaults(func=run)


def run(args) -> int:
    ov = route_overrides(overrides_of(args), ["batch"], default="batch")
    cfg = load_estimator_config("batch", args.config, ov["batch"])
    start = load_config(StartConfig, None, ov["start"])
    metrics_cfg = load_config(MetricsConfig, None, ov["metrics"])
    drive, inputs, runs = run_drive(
        args.drive, args.sequence, ["batch"], {"batch": cfg}, start, metrics_cfg, not args.no_progress
    )
    print_tables(runs, inputs)
    write_outputs(args.out, runs, inputs, "metrics.json", {"drive": drive.name, "command": "smooth"})
    return 0
