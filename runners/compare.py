"""``geoloc compare DRIVE --out OUT``: every estimator on the same inputs (IMU-only, EKF, online and smoothed
iSAM2, batch); prints the table, writes OUT/comparison.json, OUT/<estimator>.tum and pictures."""

from __future__ import annotations

from geoloc.config import load_config
from geoloc.metrics import MetricsConfig
from runners._estimators import (
    ESTIMATORS,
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
        "compare",
        help="every estimator on the same drive, side by side",
        description="Run IMU-only, EKF, iSAM2 (online and smoothed) and batch smoothing on the same inputs. "
        "Overrides are prefixed by the estimator: ekf.KEY=VALUE, isam2.KEY=VALUE, batch.KEY=VALUE, "
        "imu_only.KEY=VALUE, and start.KEY=VALUE, metrics.KEY=VALUE.",
    )
    add_common_arguments(p)
    p.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help=f"config file of one estimator ({', '.join(ESTIMATORS)}); repeatable",
    )
    p.add_argument(
        "--estimators", default=",".join(ESTIMATORS), help=f"comma-separated subset (default {','.join(ESTIMATORS)})"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    for n in names:
        if n not in ESTIMATORS:
            raise ValueError(f"--estimators: unknown estimator {n!r}; expected some of {ESTIMATORS}")
    files: dict[str, str] = {}
    for item in args.config:
        name, sep, path = item.partition("=")
        if not sep or name not in ESTIMATORS:
            raise ValueError(f"--config {item!r}: expected NAME=FILE with NAME one of {ESTIMATORS}")
        files[name] = path
    ov = route_overrides(overrides_of(args), ESTIMATORS)
    configs = {n: load_estimator_config(n, files.get(n), ov[n]) for n in names}
    start = load_config(StartConfig, None, ov["start"])
    metrics_cfg = load_config(MetricsConfig, None, ov["metrics"])
    drive, inputs, runs = run_drive(args.drive, args.sequence, names, configs, start, metrics_cfg, not args.no_progress)
    print_tables(runs, inputs)
    write_outputs(args.out, runs, inputs, "comparison.json", {"drive": drive.name, "command": "compare"})
    return 0
