"""The command-line glue shared by ``geoloc track|smooth|compare``: DRIVE, --out, --profile and the
``key=value`` overrides (in any order), and the body that runs a drive and writes its outputs. The library code
(run configs, inputs, runs, evaluation, tables, outputs) is in :mod:`geoloc.experiment`.
"""

from __future__ import annotations

from geoloc.estimation.registry import estimator_names, get_spec
from geoloc.experiment.configs import RunConfigs
from geoloc.experiment.report import format_tables
from runners._argtypes import IntermixedParser

__all__ = [
    "add_common_arguments",
    "add_profile_and_overrides",
    "add_loop_arguments",
    "add_estimators_argument",
    "estimators_of",
    "overrides_of",
    "run_command",
]


def add_common_arguments(parser) -> None:
    """DRIVE, --out and the ``key=value`` overrides of track, smooth and compare (in any order)."""
    parser.__class__ = IntermixedParser
    parser.add_argument("drive", metavar="DRIVE", help="drive folder (generic CSV, KITTI-360 or KITTI raw)")
    parser.add_argument("--out", required=True, metavar="OUT", help="output folder (created if needed)")
    parser.add_argument("--sequence", default=None, help="KITTI-360 sequence (when DRIVE is a KITTI-360 root)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_profile_and_overrides(parser)
    add_loop_arguments(parser)


def add_profile_and_overrides(parser) -> None:
    """--profile, the positional ``key=value`` overrides and --set (read them with :func:`overrides_of`)."""
    parser.add_argument(
        "--profile",
        default=None,
        metavar="NAME|FILE",
        help="settings for a kind of drive: configs/profiles/NAME.yaml (e.g. gtsam_kitti) or a YAML file; "
        "command-line overrides come on top",
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="config overrides; start.KEY (initial state, geoloc.experiment.configs.StartConfig), metrics.KEY "
        "(geoloc.metrics.MetricsConfig), measurements.KEY (geoloc.experiment.configs.MeasurementConfig), "
        "validation.KEY (geoloc.estimation.validate.ValidationConfig) and tracking.KEY (the closed loop) too",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="set_overrides", help="a config override"
    )


def add_loop_arguments(parser, replays: bool = True) -> None:
    """The registration options of a closed loop: --registration, --tiles, --model, --method, --no-second-pass and,
    with ``replays``, --registrations and --odometry (an earlier loop's measurements)."""
    loop = parser.add_argument_group("registration in the loop (drives with images, lidar and aerial tiles)")
    loop.add_argument(
        "--registration",
        choices=("auto", "loop", "drive"),
        default="auto",
        help="loop: register the drive's frames in each estimator's closed loop (geoloc.tracking); drive: use the "
        "drive's own measurements (measurements.csv, GPS); auto (default): loop when the drive has frames and an "
        "aerial tile folder",
    )
    loop.add_argument("--tiles", default=None, metavar="DIR", help="aerial tile folder (default DRIVE/aerial)")
    loop.add_argument("--model", default=None, metavar="PATH|untrained", help="registration model (default: shipped)")
    loop.add_argument("--method", choices=("learned", "ncc"), default="learned", help="registration method")
    loop.add_argument(
        "--no-second-pass", action="store_true", help="batch: no re-registration around the smoothed trajectory"
    )
    if not replays:
        return
    loop.add_argument(
        "--registrations",
        default=None,
        metavar="CSV",
        help="measurements of an earlier loop (OUT/registrations/measurements_<loop>.csv): the estimators run on "
        "them instead of registering again (no networks)",
    )
    loop.add_argument(
        "--odometry",
        default=None,
        metavar="CSV",
        help="with --registrations: that loop's lidar odometry (OUT/registrations/odometry_<loop>.csv), as relative "
        "motions for the estimators that take them",
    )


def add_estimators_argument(parser) -> None:
    """--estimators: a comma-separated subset of the registered estimators (default: all)."""
    names = estimator_names()
    parser.add_argument(
        "--estimators", default=",".join(names), help=f"comma-separated subset (default {','.join(names)})"
    )


def estimators_of(args) -> list[str]:
    """The names of --estimators, each checked (an unknown name: an error listing the registered ones)."""
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    for n in names:
        get_spec(n)
    return names


def overrides_of(args) -> list[str]:
    """The positional overrides and the --set ones, in that order."""
    return [*args.overrides, *args.set_overrides]


def run_command(args, cfg: RunConfigs, command: str, json_name: str) -> int:
    """The body of ``geoloc track|smooth|compare``: runs ``cfg`` on ``args.drive``
    (geoloc.experiment.drive_run), prints the tables and writes ``args.out`` as one run (geoloc.io.run_folder: the
    folder is checked before any work, and replaced whole at the end). Returns the exit status 0."""
    from geoloc.experiment.drive_run import run_on_drive, write_drive_run
    from geoloc.io.drive import open_drive
    from geoloc.io.run_folder import output_folder

    with output_folder(args.out, f"geoloc {command}") as folder:
        drive = open_drive(args.drive, args.sequence)
        result = run_on_drive(drive, cfg, args.registration, tiles=args.tiles, model=args.model, method=args.method,
                              second_pass=not args.no_second_pass, registrations=args.registrations,
                              odometry=args.odometry, progress=not args.no_progress)  # fmt: skip
        print(format_tables(result.runs, result.inputs))
        write_drive_run(folder.staging, result, json_name, {"command": command})
        folder.commit({"drive": str(args.drive), "profile": cfg.profile, "registration": result.mode})
    return 0
