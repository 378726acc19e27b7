"""``geoloc register``: single-frame registration of a drive's frames against its aerial tiles."""

from __future__ import annotations

import logging
from pathlib import Path

from geoloc.aerial import TileSource
from geoloc.aerial.coverage import require_tiles_cover
from geoloc.io.drive import open_drive
from geoloc.io.run_folder import output_folder
from geoloc.model.drive_registration import register_drive, write_registration_outputs
from geoloc.model.registration import Registrator, default_model_path, load_model
from runners._argtypes import positive_int

log = logging.getLogger("geoloc.register")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "register",
        help="register every K-th frame against the aerial tiles, the search centred on a perturbed prior",
        description="Registration of single frames (or of the last seconds of frames, --accumulate-s): the prior "
        "is the ground truth moved by a seeded uniform draw "
        "(within --prior-offset-m, within --prior-offset-deg), the aerial crop is centred and rotated on it, and "
        "the best hypothesis is written as OUT/measurements.csv (generic CSV drive format, world frame), "
        "OUT/registrations.csv and OUT/registration.json (recall, errors, frames/s, peak memory, model).",
    )
    parser.add_argument("drive", metavar="DRIVE", help="a drive folder with images, lidar and ground truth")
    parser.add_argument("--out", required=True, metavar="OUT", help="output folder")
    parser.add_argument("--tiles", default=None, metavar="DIR", help="aerial tile folder (default: DRIVE/aerial)")
    parser.add_argument("--sequence", default=None, help="KITTI-360 sequence, when the root holds several")
    parser.add_argument(
        "--model", default=None, metavar="PATH|untrained", help="model file (default: the shipped model)"
    )
    parser.add_argument("--method", choices=("learned", "ncc"), default="learned", help="learned model or NCC")
    parser.add_argument("--every-n", type=positive_int, default=1, metavar="K", help="register every K-th frame")
    parser.add_argument("--prior-offset-m", type=float, default=8.0, help="prior position offset radius, metres")
    parser.add_argument("--prior-offset-deg", type=float, default=5.0, help="prior yaw offset bound, degrees")
    parser.add_argument("--seed", type=int, default=0, help="seed of the prior draws")
    parser.add_argument("--accumulate-s", type=float, default=None, metavar="S",
                        help="accumulate the frames of the last S seconds into each registration, moved by the "
                        "ground truth's relative motion with an estimator-sized error (default: the model's own "
                        "accumulate_s; 0: single frames)")  # fmt: skip
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=_run)


def _run(args) -> int:
    with output_folder(args.out, "geoloc register") as folder:  # checked before any work, replaced whole at the end
        summary = _register(args, folder.staging)
        folder.commit({"drive": str(args.drive), "method": args.method})
    log.info(
        "%d frames registered: recall@1m %.1f %%, @3m %.1f %%, yaw@1deg %.1f %%, median %.2f m, %.1f frames/s",
        summary.get("frames", 0), 100 * summary.get("recall_1m", 0), 100 * summary.get("recall_3m", 0),
        100 * summary.get("recall_1deg", 0), summary.get("median_pos_err_m", float("nan")),
        summary.get("registration_frames_per_s", 0),
    )  # fmt: skip
    return 0


def _register(args, out: Path) -> dict:
    drive = open_drive(args.drive, sequence=args.sequence)
    tiles_dir = Path(args.tiles) if args.tiles else Path(args.drive) / "aerial"
    if not (tiles_dir / "layout.json").is_file():
        raise ValueError(f"{tiles_dir}: no aerial tile folder (layout.json); name one with --tiles")
    tiles = TileSource(tiles_dir)
    require_tiles_cover(tiles, drive)  # imagery of another place: stop before any work
    if args.method == "ncc" and args.model is None:  # NCC uses only the sizes: the shipped model's, or defaults
        model, info = load_model("untrained")
    else:
        model, info = load_model(args.model)
    model_name = args.model or str(default_model_path())
    registrator = Registrator(model if args.method == "learned" else None, model.cfg, args.method, device=args.device)
    reg = register_drive(
        drive, tiles, registrator, args.every_n, args.prior_offset_m, args.prior_offset_deg,
        args.seed, progress=not args.no_progress,
        info={"model": model_name if args.method == "learned" else None, "model_info": info},
        accumulate_s=model.cfg.accumulate_s if args.accumulate_s is None else args.accumulate_s,
    )  # fmt: skip
    return write_registration_outputs(out, reg)
