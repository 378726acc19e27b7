"""Fetching aerial tiles from a tile server (XYZ templates) or a WMS (GetMap 1.1.1 / 1.3.0) into a tile folder.

Only the tiles asked for are fetched (:func:`tiles_along_route`: the tiles within a margin of a drive's route), and
only those the folder lacks, so a rerun after an interruption or a failure fetches what is missing. Each request
is retried with exponential backoff on 429 (honouring ``Retry-After``), 5xx, time-outs and dropped connections;
requests are spaced by a rate limit and name geoloc in their User-Agent. A response becomes a tile only when it is
complete (its Content-Length read in full) and decodes as an image of the right size; it is re-encoded and written
atomically (:func:`geoloc.aerial.tiles.write_tile`), so the folder never holds a truncated tile. Tiles the server
does not have (404, 204) are reported as such, tiles that could not be fetched with the reason of their last try;
the layout is written at the end (the folder is then complete up to what the report lists).

WMS axis order: GetMap 1.1.1 takes ``SRS`` and a BBOX in (x, y) = (east, north) order always; 1.3.0 takes ``CRS``
and a BBOX in the CRS's own axis order, which for EPSG:4326 is (lat, lon). Requests use EPSG:3857 by default, the
tiles' own projection, so a response is the tile pixel for pixel; with EPSG:4326 the response (equally spaced in
latitude) is resampled onto the tile's Mercator rows.
"""

from __future__ import annotations

import email.utils
import http.client
import logging
import math
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar, Literal

import cv2
import numpy as np

from geoloc.aerial.coverage import route_latlon
from geoloc.aerial.importer import merged_layout
from geoloc.aerial.tiles import (
    LAYOUT_FILENAME,
    TileBounds,
    TileLayout,
    read_layout,
    tile_path,
    tile_pixel_latlon,
    tiles_covering,
    write_layout,
    write_tile,
)
from geoloc.geo import EARTH_RADIUS_M, mercator_from_latlon, tile_to_latlon
from geoloc.io.atomic import write_json_atomic
from geoloc.io.images import rgb8_and_valid
from geoloc.progress import progress_bar

__all__ = [
    "FetchConfig",
    "TileServer",
    "FetchReport",
    "tile_request_url",
    "tiles_along_route",
    "route_latlon",
    "fetch_tiles",
]

log = logging.getLogger("geoloc.tiles")
REPORT_FILENAME = "fetch_report.json"
_RETRY_STATUS = frozenset({408, 425, 429, 500, 502, 503, 504})
_ABSENT_STATUS = frozenset({204, 404})


def _user_agent() -> str:
    try:
        from importlib.metadata import version

        v = version("geoloc")
    except Exception:  # not installed as a distribution (a source tree on sys.path)
        v = "dev"
    return f"geoloc/{v} (aerial tiles for vehicle geo-localisation; python-urllib)"


@dataclass
class FetchConfig:
    """How politely and persistently to fetch.

    Attributes:
        rate_limit_per_s: at most this many requests a second (retries included).
        retries: tries after the first for a tile that fails with a retryable error.
        backoff_s: the wait before the first retry; doubled at each further one.
        max_backoff_s: the longest wait between tries (also caps a server's Retry-After).
        timeout_s: the time-out of one request (connect and each read).
        user_agent: the User-Agent header (names geoloc and its version).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "rate_limit_per_s": ">0",
        "retries": ">=0",
        "backoff_s": ">=0",
        "max_backoff_s": ">=0",
        "timeout_s": ">0",
    }

    rate_limit_per_s: float = 8.0
    retries: int = 4
    backoff_s: float = 1.0
    max_backoff_s: float = 30.0
    timeout_s: float = 20.0
    user_agent: str = field(default_factory=_user_agent)


@dataclass(frozen=True)
class TileServer:
    """Where tiles come from.

    Attributes:
        url: an XYZ template with ``{z}``, ``{x}``, ``{y}`` (or ``{-y}``, TMS rows from the south; ``{quadkey}``);
            or for a WMS the GetMap endpoint (its own query parameters are kept).
        kind: "xyz" or "wms".
        layers: WMS ``LAYERS``.
        version: WMS version, "1.1.1" or "1.3.0".
        crs: the CRS of WMS requests, "EPSG:3857" (the tiles' own) or "EPSG:4326".
        image_format: WMS ``FORMAT``.
        styles: WMS ``STYLES``.
    """

    url: str
    kind: Literal["xyz", "wms"] = "xyz"
    layers: str = ""
    version: str = "1.3.0"
    crs: str = "EPSG:3857"
    image_format: str = "image/jpeg"
    styles: str = ""

    def __post_init__(self):
        scheme = urllib.parse.urlsplit(self.url).scheme
        if scheme not in ("http", "https"):
            raise ValueError(f"TileServer.url={self.url!r}: expected an http:// or https:// address")
        if self.kind == "xyz":
            missing = [k for k in ("{z}", "{x}") if k not in self.url]
            if ("{y}" not in self.url and "{-y}" not in self.url and "{quadkey}" not in self.url) or (
                missing and "{quadkey}" not in self.url
            ):
                raise ValueError(f"TileServer.url={self.url!r}: an XYZ template needs {{z}}, {{x}} and {{y}}")
        elif self.kind == "wms":
            if not self.layers:
                raise ValueError("TileServer.layers: a WMS needs the layer names (--layers)")
            if self.version not in ("1.1.1", "1.3.0"):
                raise ValueError(f"TileServer.version={self.version!r}: expected 1.1.1 or 1.3.0")
            if self.crs not in ("EPSG:3857", "EPSG:4326"):
                raise ValueError(f"TileServer.crs={self.crs!r}: expected EPSG:3857 or EPSG:4326")
        else:
            raise ValueError(f"TileServer.kind={self.kind!r}: expected 'xyz' or 'wms'")


@dataclass(frozen=True)
class FetchReport:
    """What a fetch did.

    Attributes:
        fetched: tiles fetched and written.
        existing: tiles the folder already had (not requested).
        absent: tiles the server does not have (404 or 204), (x, y).
        failed: tiles that could not be fetched: (x, y, the reason of the last try).
        requests: HTTP requests made (retries included).
        elapsed_s: wall time.
    """

    fetched: int
    existing: int
    absent: tuple[tuple[int, int], ...]
    failed: tuple[tuple[int, int, str], ...]
    requests: int
    elapsed_s: float

    @property
    def complete(self) -> bool:
        return not self.failed

    def to_json_dict(self) -> dict:
        return {"fetched": self.fetched, "existing": self.existing, "absent": [list(t) for t in self.absent],
                "failed": [{"x": x, "y": y, "reason": r} for x, y, r in self.failed], "requests": self.requests,
                "elapsed_s": round(self.elapsed_s, 3)}  # fmt: skip


def _quadkey(x: int, y: int, z: int) -> str:
    return "".join(str(((x >> i) & 1) | (((y >> i) & 1) << 1)) for i in range(z - 1, -1, -1))


def _tile_bbox_latlon(x: int, y: int, z: int) -> tuple[float, float, float, float]:
    """(south, west, north, east) of tile (x, y), degrees."""
    lat, lon = tile_to_latlon(np.array([x, x + 1]), np.array([y + 1, y]), z)
    return float(lat[0]), float(lon[0]), float(lat[1]), float(lon[1])


def _tile_bbox_mercator(x: int, y: int, z: int) -> tuple[float, float, float, float]:
    """(min_x, min_y, max_x, max_y) of tile (x, y) in EPSG:3857 metres."""
    s, w, n, e = _tile_bbox_latlon(x, y, z)
    mx, my = mercator_from_latlon(np.array([s, n]), np.array([w, e]))
    return float(mx[0]), float(my[0]), float(mx[1]), float(my[1])


def tile_request_url(server: TileServer, x: int, y: int, z: int, tile_size_px: int = 256) -> str:
    """The URL that fetches tile (x, y) at zoom z."""
    if server.kind == "xyz":
        subs = {"{z}": str(z), "{x}": str(x), "{y}": str(y), "{-y}": str((1 << z) - 1 - y),
                "{quadkey}": _quadkey(x, y, z)}  # fmt: skip
        url = server.url
        for key, value in subs.items():
            url = url.replace(key, value)
        return url
    if server.crs == "EPSG:3857":
        bbox = _tile_bbox_mercator(x, y, z)  # east, north in both versions
    else:
        s, w, n, e = _tile_bbox_latlon(x, y, z)
        bbox = (s, w, n, e) if server.version == "1.3.0" else (w, s, e, n)  # 1.3.0: EPSG:4326 is lat, lon
    params = {
        "SERVICE": "WMS",
        "VERSION": server.version,
        "REQUEST": "GetMap",
        "LAYERS": server.layers,
        "STYLES": server.styles,
        ("CRS" if server.version == "1.3.0" else "SRS"): server.crs,
        "BBOX": ",".join(f"{v:.10f}".rstrip("0").rstrip(".") for v in bbox),
        "WIDTH": str(tile_size_px),
        "HEIGHT": str(tile_size_px),
        "FORMAT": server.image_format,
    }
    parts = urllib.parse.urlsplit(server.url)
    query = [(k, v) for k, v in urllib.parse.parse_qsl(parts.query) if k.upper() not in params]
    query += list(params.items())
    return urllib.parse.urlunsplit(parts._replace(query=urllib.parse.urlencode(query)))


def tiles_along_route(lat_deg: np.ndarray, lon_deg: np.ndarray, zoom: int, margin_m: float) -> list[tuple[int, int]]:
    """The tiles of ``zoom`` within ``margin_m`` of a route (a polyline of WGS84 points), sorted.

    The route is densified to steps of at most a quarter of the margin, and each point's square of half-width
    ``margin_m`` is covered; so every tile within ``margin_m`` of the route is included, and few beyond
    ``margin_m * sqrt(2)``."""
    lat, lon = np.asarray(lat_deg, np.float64).ravel(), np.asarray(lon_deg, np.float64).ravel()
    if lat.size == 0 or lat.shape != lon.shape or not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise ValueError("tiles_along_route: need a non-empty route of finite latitudes and longitudes")
    if not margin_m > 0:
        raise ValueError(f"tiles_along_route: margin_m={margin_m!r} must be > 0")
    pts = [(lat[0], lon[0])]
    for i in range(1, lat.size):
        dlon_rad = math.radians(lon[i] - lon[i - 1]) * math.cos(math.radians(lat[i]))
        d_m = EARTH_RADIUS_M * math.hypot(math.radians(lat[i] - lat[i - 1]), dlon_rad)
        n = max(1, math.ceil(d_m / (margin_m / 4.0)))
        for k in range(1, n + 1):
            pts.append((lat[i - 1] + (lat[i] - lat[i - 1]) * k / n, lon[i - 1] + (lon[i] - lon[i - 1]) * k / n))
    out: set[tuple[int, int]] = set()
    for la, lo in pts:
        dlat = math.degrees(margin_m / EARTH_RADIUS_M)
        dlon = math.degrees(margin_m / (EARTH_RADIUS_M * math.cos(math.radians(la))))
        out.update(tiles_covering(zoom, la - dlat, lo - dlon, la + dlat, lo + dlon).tiles())
    return sorted(out)


class _RateLimiter:
    def __init__(self, per_s: float, clock: Callable[[], float], sleep: Callable[[float], None]):
        self.interval_s, self.clock, self.sleep, self.next_s = 1.0 / per_s, clock, sleep, -math.inf

    def wait(self) -> None:
        now = self.clock()
        if now < self.next_s:
            self.sleep(self.next_s - now)
            now = self.next_s
        self.next_s = now + self.interval_s


class _Retry(Exception):
    """A retryable failure; ``after_s``: the server's Retry-After, if it sent one."""

    def __init__(self, reason: str, after_s: float | None = None):
        super().__init__(reason)
        self.after_s = after_s


class _Fatal(Exception):
    """A failure that retrying will not mend (a 403, a WMS ServiceException, a tile of the wrong size)."""


def _retry_after_s(value: str | None) -> float | None:
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        return max(0.0, when.timestamp() - time.time())


def _decode_tile(body: bytes, content_type: str, tile_size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(rgb (T, T, 3) uint8, valid (T, T) bool) of a response body; raises _Retry (undecodable: maybe cut) or
    _Fatal (an OGC exception, the wrong size)."""
    if "xml" in content_type or body.lstrip()[:1] == b"<":
        text = body.decode("utf-8", "replace")
        raise _Fatal(f"the server sent {content_type or 'XML'} instead of an image: {' '.join(text.split())[:200]}")
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise _Retry(f"the response ({len(body)} bytes, {content_type or 'no content type'}) is not a decodable image")
    if img.shape[:2] != (tile_size_px, tile_size_px):
        raise _Fatal(f"the tile is {img.shape[1]}x{img.shape[0]} px, expected {tile_size_px}x{tile_size_px} "
                     "(--tile-size-px)")  # fmt: skip
    try:
        return rgb8_and_valid(img)
    except ValueError as e:
        raise _Fatal(f"the tile's {e}") from None


def _latlon_rows_to_mercator(rgb: np.ndarray, valid: np.ndarray, x: int, y: int, z: int):
    """A WMS response in EPSG:4326 (rows equally spaced in latitude) resampled onto the tile's Mercator rows."""
    t = rgb.shape[0]
    s, _, n, _ = _tile_bbox_latlon(x, y, z)
    lat_rows, _ = tile_pixel_latlon(TileLayout(zoom=z, tile_size_px=t), x, y)
    # response row r is at latitude n - (r + 0.5) (n - s) / t; tile row i at lat_rows[i]
    src_v = ((n - lat_rows) / (n - s) * t - 0.5).astype(np.float32)
    map_v = np.repeat(src_v[:, None], t, axis=1)
    map_u = np.repeat(np.arange(t, dtype=np.float32)[None, :], t, axis=0)
    rgba = np.dstack([rgb, np.where(valid, np.uint8(255), np.uint8(0))])
    out = cv2.remap(rgba, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(out[..., :3]), out[..., 3] == 255


def fetch_tiles(
    server: TileServer,
    tiles: Iterable[tuple[int, int]] | TileBounds,
    out_dir: str | Path,
    zoom: int,
    *,
    fmt: str = "jpg",
    tile_size_px: int = 256,
    attribution: str = "",
    config: FetchConfig | None = None,
    progress: bool = True,
    opener: Callable[..., http.client.HTTPResponse] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> FetchReport:
    """Fetches the tiles the folder lacks, writes them, then the layout and ``fetch_report.json``.

    Args:
        server: the tile server or WMS.
        tiles: the tiles (x, y) of ``zoom`` to have (e.g. :func:`tiles_along_route`).
        out_dir: the tile folder (created if needed; an existing one must have the same zoom, format and size).
        zoom: the tiles' zoom.
        fmt: the folder's tile format for a new folder ("jpg" or "png"); fetched tiles are re-encoded into it.
        tile_size_px: the tiles' size (and the WMS WIDTH and HEIGHT).
        attribution: credit line of the imagery (the server's terms usually require one).
        config: rate limit, retries, time-outs, User-Agent.
        progress: show a progress bar.
        opener: ``opener(request, timeout=...)`` for the HTTP requests (default ``urllib.request.urlopen``).
        clock, sleep: for the rate limit and the backoff (tests).

    Returns:
        The :class:`FetchReport` (also written to ``out_dir/fetch_report.json``).

    Raises:
        ValueError: the folder holds tiles of another zoom, format or size.
    """
    cfg = config or FetchConfig()
    out_dir = Path(out_dir)
    if (out_dir / LAYOUT_FILENAME).is_file():
        fmt = read_layout(out_dir).format  # fetched tiles are re-encoded into the folder's format
    layout = merged_layout(out_dir, TileLayout(zoom=zoom, format=fmt, tile_size_px=tile_size_px,
                                               attribution=attribution))  # fmt: skip
    todo = tiles.tiles() if isinstance(tiles, TileBounds) else sorted(set(tiles))
    opener = opener or urllib.request.urlopen
    limiter = _RateLimiter(cfg.rate_limit_per_s, clock, sleep)
    t0 = clock()
    fetched = existing = requests = 0
    absent: list[tuple[int, int]] = []
    failed: list[tuple[int, int, str]] = []
    written: TileBounds | None = None

    def once(url: str) -> tuple[np.ndarray, np.ndarray] | None:
        nonlocal requests
        limiter.wait()
        requests += 1
        req = urllib.request.Request(url, headers={"User-Agent": cfg.user_agent, "Accept": "image/*"})
        try:
            with opener(req, timeout=cfg.timeout_s) as resp:
                status = getattr(resp, "status", 200)
                if status in _ABSENT_STATUS:
                    return None
                body = resp.read()  # raises IncompleteRead when the connection ends before Content-Length
                content_type = resp.headers.get("Content-Type", "")
        except urllib.error.HTTPError as e:
            if e.code in _ABSENT_STATUS:
                return None
            if e.code in _RETRY_STATUS:
                raise _Retry(f"HTTP {e.code} {e.reason}", _retry_after_s(e.headers.get("Retry-After"))) from None
            raise _Fatal(f"HTTP {e.code} {e.reason}") from None
        except http.client.IncompleteRead as e:
            raise _Retry(f"the connection closed after {len(e.partial)} bytes of the tile") from None
        except TimeoutError:
            raise _Retry(f"no answer within {cfg.timeout_s:g} s") from None
        except (urllib.error.URLError, ConnectionError, http.client.HTTPException, OSError) as e:
            reason = getattr(e, "reason", e)
            raise _Retry(f"connection failed: {reason}") from None
        return _decode_tile(body, content_type, tile_size_px)

    for x, y in progress_bar(todo, desc=f"fetch z{zoom}", unit="tile", enabled=progress):
        if tile_path(out_dir, layout, x, y).is_file():
            existing += 1
            written = TileBounds(x, y, x, y).union(written)
            continue
        url = tile_request_url(server, x, y, zoom, tile_size_px)
        wait_s = cfg.backoff_s
        for attempt in range(cfg.retries + 1):
            try:
                result = once(url)
            except _Retry as e:
                if attempt == cfg.retries:
                    failed.append((x, y, f"{e} (after {cfg.retries + 1} tries)"))
                    break
                sleep(min(cfg.max_backoff_s, e.after_s if e.after_s is not None else wait_s))
                wait_s *= 2.0
                continue
            except _Fatal as e:
                failed.append((x, y, str(e)))
                break
            if result is None:
                absent.append((x, y))
            else:
                rgb, valid = result
                if server.kind == "wms" and server.crs == "EPSG:4326":
                    rgb, valid = _latlon_rows_to_mercator(rgb, valid, x, y, zoom)
                if write_tile(out_dir, layout, x, y, rgb, valid) is not None:
                    fetched += 1
                    written = TileBounds(x, y, x, y).union(written)
                else:
                    absent.append((x, y))  # an all-transparent tile: no imagery there
            break
    out_dir.mkdir(parents=True, exist_ok=True)
    if written is not None:
        write_layout(out_dir, replace(layout, bounds=written.union(layout.bounds)))
    report = FetchReport(fetched, existing, tuple(absent), tuple(failed), requests, clock() - t0)
    write_json_atomic(out_dir / REPORT_FILENAME, {"server": server.url, "zoom": zoom, **report.to_json_dict()})
    for x, y, reason in failed:
        log.warning("tile %d/%d/%d not fetched: %s", zoom, x, y, reason)
    return report
