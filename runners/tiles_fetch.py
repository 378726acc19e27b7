"""``geoloc tiles fetch``: the tiles a folder lacks, from an XYZ tile server or a WMS (geoloc.aerial.fetch)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from geoloc.aerial import tiles_covering
from geoloc.aerial.fetch import FetchConfig, TileServer, fetch_tiles, tiles_along_route
from runners._argtypes import positive_float, positive_int
from runners.tiles import add_area_args, bbox_of, route_of

log = logging.getLogger("geoloc.tiles")


def add_fetch(sub) -> None:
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
    add_area_args(fetch, margin_m=100.0)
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


def _run_fetch(args: argparse.Namespace) -> int:
    if args.url:
        server = TileServer(args.url)
    else:
        server = TileServer(args.wms, "wms", args.layers, args.wms_version, args.wms_crs, args.image_format)
    route = route_of(args)
    if route is not None:
        tiles = tiles_along_route(*route, args.zoom, args.margin_m)
        where = f"{len(tiles)} tiles within {args.margin_m:g} m of {args.drive}"
    else:
        tiles = tiles_covering(args.zoom, *bbox_of(args.bbox)).tiles()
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
