"""``geoloc tiles crop``: a tile folder cropped around a point to a PNG, the bearing up."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2

from geoloc.aerial import TileSource
from geoloc.io.atomic import write_bytes_atomic
from runners._argtypes import finite_float, positive_float, positive_int

log = logging.getLogger("geoloc.tiles")


def add_crop(sub) -> None:
    crop = sub.add_parser(
        "crop",
        help="crop a tile folder to a PNG",
        description="Crop a tile folder around a point; the bearing points up. Pixels without imagery are black.",
    )
    crop.add_argument("tiles", type=Path, metavar="DIR", help="tile folder")
    _add_pose_args(crop)
    crop.add_argument("--size-px", type=positive_int, default=512, help="crop width and height (default 512)")
    crop.add_argument("--out", type=Path, required=True, metavar="PNG", help="image to write")
    crop.set_defaults(func=_run_crop)


def _add_pose_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lat", type=finite_float, required=True, help="latitude of the centre, degrees")
    parser.add_argument("--lon", type=finite_float, required=True, help="longitude of the centre, degrees")
    parser.add_argument("--bearing-deg", type=finite_float, default=0.0, help="bearing of up, clockwise from north")
    parser.add_argument("--mpp", type=positive_float, default=0.5, help="metres per pixel (default 0.5)")


def _run_crop(args: argparse.Namespace) -> int:
    if args.out.is_dir():
        raise ValueError(f"{args.out}: is a folder; --out names the PNG file to write")
    crop = TileSource(args.tiles).crop(args.lat, args.lon, args.bearing_deg, args.mpp, args.size_px)
    ok, png = cv2.imencode(".png", cv2.cvtColor(crop.image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"{args.out}: cannot encode the crop as PNG")
    write_bytes_atomic(args.out, png.tobytes())
    log.info("%s: %d x %d px, %.1f %% with imagery", args.out, crop.width_px, crop.height_px, 100 * crop.valid.mean())
    return 0
