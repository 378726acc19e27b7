"""``geoloc track DRIVE --estimator ekf|isam2 --out OUT``: online estimation of a drive (causal, and for iSAM2
also the fixed-lag smoothed trajectory). Writes OUT/<row>.tum, OUT/metrics.json and pictures."""

from __future__ import annotations

from geoloc.estimation.registry import estimator_names, get_spec
from geoloc.experiment.configs import load_run_configs
from runners._estimators import add_common_arguments, overrides_of, run_command


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="online estimation of a drive (EKF or iSAM2)",
        description="Run one online estimator over a drive's IMU and measurements and evaluate it against the "
        "ground truth. Overrides: KEY=VALUE of the estimator's config (configs/estimators/<name>.yaml).",
    )
    add_common_arguments(p)
    online = [n for n in estimator_names() if get_spec(n).causal]  # the estimators with a causal estimate
    p.add_argument("--estimator", choices=online, default="isam2", help="estimator (default isam2)")
    p.add_argument("--config", default=None, metavar="FILE", help="estimator config (default: configs/estimators)")
    p.set_defaults(func=run)


def run(args) -> int:
    name = args.estimator
    files = {name: args.config} if args.config else {}
    cfg = load_run_configs([name], overrides_of(args), args.profile, files, default=name)
    return run_command(args, cfg, "track", "metrics.json")
