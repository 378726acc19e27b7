"""``geoloc tiles``: import orthophotos into an XYZ tile folder, fetch tiles from a server, crop a tile folder."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2

from geoloc.aerial import TileSource, import_georeferenced_image, import_orthophotos, native_zoom
from geoloc.io.atomic import write_bytes_atomic
from geoloc.io.images import read_image
from runners._argtypes import finite_float, help_and_fail, positive_float, positive_int

log = logging.getLogger("geoloc.tiles")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "tiles",
        help="aerial tile folders: import an image, crop",
        description="Aerial imagery as a folder of XYZ Web Mercator tiles (docs/formats/tiles.md).",
    )
    parser.set_defaults(func=lambda args: help_and_fail(parser))
    sub = parser.add_subparsers(dest="tiles_command", metavar="ACTION")

    imp = sub.add_parser(
        "import",
        help="write orthophotos (GeoTIFF, image + world file, or a plain image) into a tile folder",
        description="Write orthophotos into a tile folder, reprojected into its Web Mercator tiles and merged with "
        "the tiles already there (several files: a mosaic). The georeference comes from the file: a GeoTIFF in "
        "any CRS, or an image with a world file (.jgw/.pgw/.tfw/.wld) and its .prj or --crs. A plain image "
        "without one is placed by --lat, --lon, --bearing-deg and --mpp.",
    )
    imp.add_argument("images", type=Path, nargs="+", metavar="FILE", help="orthophoto files")
    imp.add_argument("--crs", default=None, help="the files' CRS (e.g. EPSG:25832), for world files without .prj")
    imp.add_argument("--lat", type=finite_float, default=None, help="plain image: latitude of the centre, degrees")
    imp.add_argument("--lon", type=finite_float, default=None, help="plain image: longitude of the centre, degrees")
    imp.add_argument("--bearing-deg", type=finite_float, default=0.0, help="plain image: bearing of up (default 0)")
    imp.add_argument("--mpp", type=positive_float, default=None, help="plain image: metres per pixel")
    imp.add_argument("--zoom", type=int, default=None,
                     help="tile zoom (default: the folder's, else the first file's native resolution)")  # fmt: skip
    imp.add_argument("--format", choices=("jpg", "png"), default="jpg", help="tile format (default jpg)")
    imp.add_argument("--attribution", default="", help="credit line of the imagery")
    imp.add_argument("--out", type=Path, required=True, metavar="DIR", help="tile folder (created if needed)")
    imp.set_defaults(func=_run_import)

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


def _run_import(args: argparse.Namespace) -> int:
    manual = [name for name in ("lat", "lon", "mpp") if getattr(args, name) is not None]
    if manual:
        if len(manual) < 3 or len(args.images) != 1:
            raise ValueError(
                "a plain image is placed by --lat, --lon and --mpp (and --bearing-deg), one file at a time"
            )
        image = read_image(args.images[0])
        zoom = native_zoom(args.lat, args.mpp) if args.zoom is None else args.zoom
        layout = import_georeferenced_image(
            image, args.lat, args.lon, args.bearing_deg, args.mpp, args.out, zoom, args.format, args.attribution
        )
    else:
        layout = import_orthophotos(
            args.images, args.out, args.zoom, crs=args.crs, fmt=args.format, attribution=args.attribution
        )
    log.info("%s: zoom %d, tiles %s", args.out, layout.zoom, layout.bounds)
    return 0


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
