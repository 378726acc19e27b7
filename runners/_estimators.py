"""The command-line glue shared by ``geoloc track|smooth|compare``: DRIVE, --out, --profile and the
``key=value`` overrides (in any order), and the body that runs a drive and writes its outputs. The library code
(estimators by name, profiles, run configs, inputs, evaluation, tables, outputs) is in :mod:`factors.runs`.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from pathlib import Path

from factors.runs import EstimatorRun, RunConfigs, RunInputs, format_table, write_outputs

__all__ = ["add_common_arguments", "overrides_of", "print_tables", "run_command"]

log = logging.getLogger("geoloc")


class _IntermixedParser(argparse.ArgumentParser):
    """Parses options and positionals in any order (``DRIVE --out OUT key=value``): argparse otherwise binds
    the optional positional list to the first positional chunk and rejects overrides given after an option."""

    _busy = False

    def parse_known_args(self, args=None, namespace=None):
        if self._busy:  # parse_known_intermixed_args calls back into parse_known_args
            return super().parse_known_args(args, namespace)
        self._busy = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._busy = False


def add_common_arguments(parser) -> None:
    """DRIVE, --out and the ``key=value`` overrides of track, smooth and compare (in any order)."""
    parser.__class__ = _IntermixedParser
    parser.add_argument("drive", metavar="DRIVE", help="drive folder (generic CSV, KITTI-360 or KITTI raw)")
    parser.add_argument("--out", required=True, metavar="OUT", help="output folder (created if needed)")
    parser.add_argument("--sequence", default=None, help="KITTI-360 sequence (when DRIVE is a KITTI-360 root)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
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
        help="config overrides; start.KEY (initial state, factors.runs.StartConfig), metrics.KEY "
        "(geoloc.metrics.MetricsConfig), measurements.KEY (factors.runs.MeasurementConfig) and "
        "validation.KEY (geoloc.estimation.validate.ValidationConfig) too",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="set_overrides", help="a config override"
    )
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


def overrides_of(args) -> list[str]:
    """The positional overrides and the --set ones, in that order."""
    return [*args.overrides, *args.set_overrides]


def print_tables(runs: Sequence[EstimatorRun], inputs: RunInputs) -> None:
    """Prints the metrics table, and the held-out one when there are held-out epochs."""
    print(format_table(runs))
    if len(inputs.held_out_t_s):
        print(f"\nheld-out epochs only ({len(inputs.held_out_t_s)}):")
        print(format_table(runs, held_out=True))


_NO_TILES = (
    "give a tile folder with --tiles DIR, made by `geoloc tiles fetch --drive DRIVE --url ... --out DIR` "
    "(a tile or WMS server) or `geoloc tiles import ORTHOPHOTO.tif --out DIR` (GeoTIFFs, world files)"
)


def _tiles_dir(args, drive) -> Path | None:
    """The aerial tile folder of a run: --tiles, else DRIVE/aerial when it exists."""
    if args.tiles is not None:
        if not Path(args.tiles).is_dir():
            raise FileNotFoundError(f"--tiles {args.tiles}: not a folder")
        return Path(args.tiles)
    default = Path(drive.root or args.drive) / "aerial"
    return default if default.is_dir() else None


def run_command(args, cfg: RunConfigs, command: str, json_name: str) -> int:
    """The body of ``geoloc track|smooth|compare``: runs ``cfg`` on ``args.drive`` (in the closed loop, or on the
    drive's measurements: ``--registration``), prints the tables and writes ``args.out`` (the trajectories,
    ``json_name``, the registrations of each loop, pictures) as one run (geoloc.io.run_folder: the folder is
    checked before any work, and replaced whole at the end). Returns the exit status 0."""
    from factors.runs import run_configs
    from geoloc.io.drive import open_drive
    from geoloc.io.run_folder import output_folder

    with output_folder(args.out, f"geoloc {command}") as folder:
        drive = open_drive(args.drive, args.sequence)
        tiles = _tiles_dir(args, drive)
        mode = args.registration
        if args.registrations is not None:
            from dataclasses import replace

            from geoloc.io.generic_csv import read_measurements_csv

            drive = replace(drive, measurements=tuple(read_measurements_csv(args.registrations)))
            mode = "cached"
        elif args.odometry is not None:
            raise ValueError("--odometry: only with --registrations (a loop gives its own odometry)")
        elif mode == "auto":
            mode = "loop" if drive.frames and tiles is not None else "drive"
            if drive.frames and tiles is None:
                log.warning("%s: the drive has camera/lidar frames but no aerial tiles, so it is not registered "
                            "(the drive's own measurements are used); %s", args.drive, _NO_TILES)  # fmt: skip
        context = {"drive": drive.name, "command": command, "profile": cfg.profile, "registration": mode}
        motions = ()
        if mode == "cached":
            context["registrations"] = str(args.registrations)
            if args.odometry is not None:
                from geoloc.io.odometry_csv import read_motions_csv

                motions = read_motions_csv(args.odometry)
                context["odometry"] = str(args.odometry)
        if mode == "loop":
            from factors.closed_loop import run_closed_loop, write_motions, write_registrations
            from geoloc.aerial import TileSource
            from geoloc.aerial.coverage import require_tiles_cover
            from geoloc.model.registration import load_model

            if tiles is None:
                raise FileNotFoundError(f"{args.drive}: --registration loop needs aerial tiles; {_NO_TILES}")
            source = TileSource(tiles)
            require_tiles_cover(source, drive)  # imagery of another place: stop before any work
            model, info = (None, {}) if args.method == "ncc" else load_model(args.model)
            res = run_closed_loop(drive, model, source, cfg, cfg.tracking,
                                  second_pass=not args.no_second_pass, method=args.method,
                                  progress=not args.no_progress)  # fmt: skip
            inputs, runs = res.inputs, list(res.runs)
            for name, loop in res.loops.items():
                write_registrations(folder.staging / "registrations", name, loop.records)
                write_motions(folder.staging / "registrations", name, loop.motions)
            if res.second_pass:
                write_registrations(folder.staging / "registrations", "batch_2nd_pass", res.second_pass)
            context.update({"model": args.model or "shipped", "method": args.method, "model_info": info})
        else:
            inputs, runs = run_configs(drive, cfg, not args.no_progress, motions)
        print_tables(runs, inputs)
        write_outputs(folder.staging, runs, inputs, json_name, context, drive.anchor)
        folder.commit({"drive": str(args.drive), "profile": cfg.profile, "registration": mode})
    return 0
