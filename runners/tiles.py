"""``geoloc tiles``: import orthophotos into an XYZ tile folder, fetch tiles from a server, export a GeoTIFF, crop
a tile folder. One module per kind of action (:mod:`runners.tiles_fetch`, :mod:`runners.tiles_files`,
:mod:`runners.tiles_crop`); the area arguments shared by fetch and export (a drive's route or a box) are here."""

from __future__ import annotations

import argparse
from pathlib import Path

from geoloc.aerial.fetch import route_latlon
from runners._argtypes import help_and_fail, positive_float


def register(subparsers) -> None:
    from runners import tiles_crop, tiles_fetch, tiles_files

    parser = subparsers.add_parser(
        "tiles",
        help="aerial tile folders: import an image, fetch, export, crop",
        description="Aerial imagery as a folder of XYZ Web Mercator tiles (docs/formats/tiles.md).",
    )
    parser.set_defaults(func=lambda args: help_and_fail(parser))
    sub = parser.add_subparsers(dest="tiles_command", metavar="ACTION")
    tiles_files.add_import(sub)
    tiles_fetch.add_fetch(sub)
    tiles_files.add_export(sub)
    tiles_crop.add_crop(sub)


def add_area_args(parser: argparse.ArgumentParser, margin_m: float) -> None:
    """--drive DRIVE [--sequence] [--margin-m] or --bbox S,W,N,E (read back by :func:`route_of`)."""
    area = parser.add_mutually_exclusive_group(required=True)
    area.add_argument("--drive", type=Path, metavar="DRIVE", help="around this drive's route")
    area.add_argument("--bbox", metavar="S,W,N,E", help="this box (degrees)")
    parser.add_argument("--sequence", default=None, help="the drive's sequence (a KITTI-360 root with several)")
    parser.add_argument("--margin-m", type=positive_float, default=margin_m,
                        help=f"around the route (default {margin_m:g} m)")  # fmt: skip


def route_of(args: argparse.Namespace):
    """(lat_deg, lon_deg) of --drive's route, or None with --bbox."""
    if args.drive is None:
        return None
    from geoloc.io.drive import open_drive

    return route_latlon(open_drive(args.drive, args.sequence))


def bbox_of(text: str) -> tuple[float, float, float, float]:
    try:
        s, w, n, e = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--bbox {text!r}: expected four numbers S,W,N,E (degrees)") from None
    if not (-85.05 < s < n < 85.05 and -180 <= w < e <= 180):
        raise ValueError(f"--bbox {text!r}: need south < north within +-85.05 and west < east within +-180")
    return s, w, n, e
