"""``geoloc compare DRIVE --out OUT``: every estimator on the same inputs (IMU-only, EKF, online and smoothed
iSAM2, batch); prints the table, writes OUT/comparison.json, OUT/<estimator>.tum and pictures."""

from __future__ import annotations

from geoloc.estimation.registry import estimator_names
from geoloc.experiment.configs import load_run_configs
from runners._estimators import add_common_arguments, add_estimators_argument, estimators_of, overrides_of, run_command


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compare",
        help="every estimator on the same drive, side by side",
        description="Run IMU-only, EKF, iSAM2 (online and smoothed) and batch smoothing on the same inputs. "
        "Overrides are prefixed by the estimator: ekf.KEY=VALUE, isam2.KEY=VALUE, batch.KEY=VALUE, "
        "imu_only.KEY=VALUE, and start.KEY=VALUE, metrics.KEY=VALUE, measurements.KEY=VALUE. Example on the real "
        "KITTI logs: geoloc convert gtsam-kitti --out runs/kitti --every-n 10 && "
        "geoloc compare runs/kitti --out runs/kitti/compare --profile gtsam_kitti",
    )
    add_common_arguments(p)
    names = estimator_names()
    p.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help=f"config file of one estimator ({', '.join(names)}); repeatable",
    )
    add_estimators_argument(p)
    p.set_defaults(func=run)


def run(args) -> int:
    names = estimators_of(args)
    files: dict[str, str] = {}
    for item in args.config:
        name, sep, path = item.partition("=")
        if not sep or name not in estimator_names():
            raise ValueError(f"--config {item!r}: expected NAME=FILE with NAME one of {estimator_names()}")
        files[name] = path
    cfg = load_run_configs(names, overrides_of(args), args.profile, files)
    return run_command(args, cfg, "compare", "comparison.json")
