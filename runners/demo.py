"""``geoloc demo [--out DIR]``: the main job on the built-in default: a town no model has seen, two minutes of
driving, tracked from cameras, lidar and IMU by every estimator with the shipped model (geoloc.experiment.demo)."""

from __future__ import annotations


def register(subparsers) -> None:
    from geoloc.experiment.demo import DEMO_SEED

    p = subparsers.add_parser(
        "demo",
        help="geo-track a freshly simulated drive with every estimator (the main job, about 5 minutes)",
        description="Simulate a town and drive no model has seen, register its frames in the closed loop of the "
        "EKF and iSAM2 with the shipped model, smooth the drive in batch (and again after re-registering), print "
        "the error table and write comparison.json, the TUM files and pictures.",
    )
    p.add_argument("--out", default="runs/demo", metavar="DIR", help="output folder (default runs/demo)")
    p.add_argument("--seed", type=int, default=DEMO_SEED, help=f"town seed (default {DEMO_SEED}, never trained on)")
    p.add_argument("--style", choices=("urban", "suburban", "rural"), default="suburban", help="town style")
    p.add_argument("--duration-s", type=float, default=120.0, metavar="T", help="drive length, seconds")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from geoloc.experiment.demo import run_demo

    result = run_demo(args.out, args.seed, args.style, args.duration_s, progress=not args.no_progress)
    files = (
        "comparison.json, <row>.geo.csv (lat, lon, bearing), trajectories.geojson, <row>.tum, <row>.cov.csv, "
        "aerial.png, errors.png, registration.png"
    )
    print(f"\nwritten to {args.out} in {result['wall_s']['total']:.0f} s: {files}")
    return 0
