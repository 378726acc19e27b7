"""``geoloc smooth DRIVE --out OUT``: batch Levenberg-Marquardt smoothing of a full drive. Writes OUT/batch.tum,
OUT/metrics.json and pictures."""

from __future__ import annotations

from geoloc.experiment.configs import load_run_configs
from runners._estimators import add_common_arguments, overrides_of, run_command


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
    files = {"batch": args.config} if args.config else {}
    cfg = load_run_configs(["batch"], overrides_of(args), args.profile, files, default="batch")
    return run_command(args, cfg, "smooth", "metrics.json")
