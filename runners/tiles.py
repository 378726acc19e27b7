"""``geoloc tiles``: import orthophotos into an XYZ tile folder, fetch tiles from a server, crop a tile folder."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2

from geoloc.aerial import TileSource, import_georeferenced_image, import_orthophotos, native_zoom, tiles_covering
from geoloc.aerial.coverage import route_bbox_deg
from geoloc.aerial.fetch import FetchConfig, TileServer, fetch_tiles, route_latlon, tiles_along_route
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

    fetch = sub.add_parser(
        "fetch",
        help="fetch the tiles along a drive (or in a box) from a tile server or a WMS",
        description="Fetch the tiles a tile folder lacks from an XYZ tile server (--url with {z}/{x}/{y}) or a "
        "WMS (--wms URL --layers ...), along a drive's route plus a margin or inside a box. Resumable: a rerun "
        "fetches only what is missing. Retries with backoff on 429, 5xx and time-outs; rate-limited; what could "
        "not be fetched is listed (and in TILES/fetch_report.json), and the exit status is then 1.",
    )
    src = fetch.add_mutually_exclusive_group(required=True)
    src.add_argument("--url", help="XYZ template, e.g. https://server/{z}/{x}/{y}.jpg ({-y}: TMS rows; {quadkey})")
    src.add_argument("--wms", metavar="URL", help="WMS GetMap endpoint (with --layers)")
    fetch.add_argument("--layers", default="", help="WMS layer names")
    fetch.add_argument("--wms-version", choices=("1.1.1", "1.3.0"), default="1.3.0", help="WMS version")
    fetch.add_argument("--wms-crs", choices=("EPSG:3857", "EPSG:4326"), default="EPSG:3857",
                       help="CRS of the WMS requests (default EPSG:3857, the tiles' own)")  # fmt: skip
    fetch.add_argument("--image-format", default="image/jpeg", help="WMS FORMAT (default image/jpeg)")
    _add_area_args(fetch, margin_m=100.0)
    fetch.add_argument("--zoom", type=int, default=19, help="tile zoom (default 19: 0.2-0.3 m per pixel)")
    fetch.add_argument("--tile-size-px", type=positive_int, default=256, help="tile size (default 256)")
    fetch.add_argument("--rate-limit", type=positive_float, default=None, metavar="PER_S",
                       help=f"requests a second at most (default {FetchConfig.rate_limit_per_s:g})")  # fmt: skip
    fetch.add_argument("--retries", type=int, default=None, metavar="N",
                       help=f"tries after the first for a failing tile (default {FetchConfig.retries})")  # fmt: skip
    fetch.add_argument("--format", choices=("jpg", "png"), default="jpg", help="tile format of a new folder")
    fetch.add_argument("--attribution", default="", help="credit line of the imagery (as its terms ask)")
    fetch.add_argument("--out", type=Path, required=True, metavar="TILES", help="tile folder (created if needed)")
    fetch.set_defaults(func=_run_fetch)

    exp = sub.add_parser(
        "export",
        help="write a tile folder's imagery as a GeoTIFF in any CRS",
        description="Write the imagery of a tile folder around a drive's route or inside a box as a north-up "
        "GeoTIFF in a CRS of your choice (a UTM zone, a national grid), with an alpha band where there is none.",
    )
    exp.add_argument("tiles", type=Path, metavar="TILES", help="tile folder")
    _add_area_args(exp, margin_m=60.0)
    exp.add_argument("--crs", required=True, help="target CRS, e.g. EPSG:32632 (UTM 32N) or EPSG:25832")
    exp.add_argument("--pixel-size", type=positive_float, default=0.25,
                     help="pixel size in the CRS's units (default 0.25: metres for UTM)")  # fmt: skip
    exp.add_argument("--out", type=Path, required=True, metavar="TIF", help="the GeoTIFF to write")
    exp.set_defaults(func=_run_export)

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


def _add_area_args(parser: argparse.ArgumentParser, margin_m: float) -> None:
    """--drive DRIVE [--sequence] [--margin-m] or --bbox S,W,N,E (read back by :func:`_route`)."""
    area = parser.add_mutually_exclusive_group(required=True)
    area.add_argument("--drive", type=Path, metavar="DRIVE", help="around this drive's route")
    area.add_argument("--bbox", metavar="S,W,N,E", help="this box (degrees)")
    parser.add_argument("--sequence", default=None, help="the drive's sequence (a KITTI-360 root with several)")
    parser.add_argument("--margin-m", type=positive_float, default=margin_m,
                        help=f"around the route (default {margin_m:g} m)")  # fmt: skip


def _route(args: argparse.Namespace):
    """(lat_deg, lon_deg) of --drive's route, or None with --bbox."""
    if args.drive is None:
        return None
    from geoloc.io.drive import open_drive

    return route_latlon(open_drive(args.drive, args.sequence))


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


def _bbox(text: str) -> tuple[float, float, float, float]:
    try:
        s, w, n, e = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--bbox {text!r}: expected four numbers S,W,N,E (degrees)") from None
    if not (-85.05 < s < n < 85.05 and -180 <= w < e <= 180):
        raise ValueError(f"--bbox {text!r}: need south < north within +-85.05 and west < east within +-180")
    return s, w, n, e


def _run_fetch(args: argparse.Namespace) -> int:
    if args.url:
        server = TileServer(args.url)
    else:
        server = TileServer(args.wms, "wms", args.layers, args.wms_version, args.wms_crs, args.image_format)
    route = _route(args)
    if route is not None:
        tiles = tiles_along_route(*route, args.zoom, args.margin_m)
        where = f"{len(tiles)} tiles within {args.margin_m:g} m of {args.drive}"
    else:
        tiles = tiles_covering(args.zoom, *_bbox(args.bbox)).tiles()
        where = f"{len(tiles)} tiles in {args.bbox}"
    log.info("%s: %s at zoom %d", args.out, where, args.zoom)
    cfg = FetchConfig()
    if args.rate_limit is not None:
        cfg.rate_limit_per_s = args.rate_limit
    if args.retries is not None:
        if args.retries < 0:
            raise ValueError(f"--retries {args.retries}: must be >= 0")
        cfg.retries = args.retries
    report = fetch_tiles(server, tiles, args.out, args.zoom, fmt=args.format, tile_size_px=args.tile_size_px,
                         attribution=args.attribution, config=cfg, progress=True)  # fmt: skip
    log.info("%s: %d fetched, %d already there, %d not on the server, %d failed (%d requests, %.1f s)", args.out,
             report.fetched, report.existing, len(report.absent), len(report.failed), report.requests,
             report.elapsed_s)  # fmt: skip
    if report.failed:
        log.error("%d tiles could not be fetched (listed in %s); run the same command again to retry them",
                  len(report.failed), args.out / "fetch_report.json")  # fmt: skip
        return 1
    return 0


def _run_export(args: argparse.Namespace) -> int:
    from geoloc.aerial.export import export_geotiff

    route = _route(args)
    bbox = _bbox(args.bbox) if route is None else route_bbox_deg(*route, args.margin_m)
    path = export_geotiff(TileSource(args.tiles), args.out, args.crs, bbox, args.pixel_size)
    log.info("%s: %s, %g units per pixel", path, args.crs, args.pixel_size)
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
