"""``geoloc tiles import|export``: orthophoto files into a tile folder, a tile folder out as a GeoTIFF."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from geoloc.aerial import TileSource, import_georeferenced_image, import_orthophotos, native_zoom
from geoloc.aerial.coverage import route_bbox_deg
from geoloc.io.images import read_image
from runners._argtypes import finite_float, positive_float
from runners.tiles import add_area_args, bbox_of, route_of

log = logging.getLogger("geoloc.tiles")


def add_import(sub) -> None:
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


def add_export(sub) -> None:
    exp = sub.add_parser(
        "export",
        help="write a tile folder's imagery as a GeoTIFF in any CRS",
        description="Write the imagery of a tile folder around a drive's route or inside a box as a north-up "
        "GeoTIFF in a CRS of your choice (a UTM zone, a national grid), with an alpha band where there is none.",
    )
    exp.add_argument("tiles", type=Path, metavar="TILES", help="tile folder")
    add_area_args(exp, margin_m=60.0)
    exp.add_argument("--crs", required=True, help="target CRS, e.g. EPSG:32632 (UTM 32N) or EPSG:25832")
    exp.add_argument("--pixel-size", type=positive_float, default=0.25,
                     help="pixel size in the CRS's units (default 0.25: metres for UTM)")  # fmt: skip
    exp.add_argument("--out", type=Path, required=True, metavar="TIF", help="the GeoTIFF to write")
    exp.set_defaults(func=_run_export)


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


def _run_export(args: argparse.Namespace) -> int:
    from geoloc.aerial.export import export_geotiff

    route = route_of(args)
    bbox = bbox_of(args.bbox) if route is None else route_bbox_deg(*route, args.margin_m)
    path = export_geotiff(TileSource(args.tiles), args.out, args.crs, bbox, args.pixel_size)
    log.info("%s: %s, %g units per pixel", path, args.crs, args.pixel_size)
    return 0
