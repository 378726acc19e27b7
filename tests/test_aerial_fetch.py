"""Fetching tiles from a tile server and a WMS: against an HTTP server the test starts on 127.0.0.1, serving
tiles, failing some requests (429, 503, a cut connection, a permanent 500), and vanishing mid-run."""

from __future__ import annotations

import http.server
import logging
import math
import threading
import urllib.parse
from pathlib import Path

import cv2
import numpy as np
import pytest

from geoloc.aerial import TileSource, import_georeferenced_image, read_layout, tile_pixel_latlon, tiles_covering
from geoloc.aerial.fetch import FetchConfig, TileServer, fetch_tiles, tile_request_url, tiles_along_route
from geoloc.aerial.tiles import TileLayout
from geoloc.geo import EARTH_RADIUS_M, latlon_to_tile
from runners.cli import main as cli_main
from tests.kitti_fixtures import write_kitti_raw_drive

LAT0, LON0 = 49.0069, 8.4037
ZOOM = 18
FAST = FetchConfig(rate_limit_per_s=1000.0, retries=3, backoff_s=0.01, max_backoff_s=0.05, timeout_s=2.0)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A PNG tile folder the server serves: random texture imported around (LAT0, LON0)."""
    out = tmp_path_factory.mktemp("source")
    img = np.random.default_rng(3).integers(0, 255, (300, 300, 3), dtype=np.uint8)
    import_georeferenced_image(img, LAT0, LON0, 0.0, 0.6, out, ZOOM, fmt="png", progress=False)
    return out


class _Handler(http.server.BaseHTTPRequestHandler):
    server_version = "TestTiles/1"

    def log_message(self, *args):  # quiet
        pass

    def do_GET(self):
        st = self.server.state
        st["requests"].append(self.path)
        st["agents"].add(self.headers.get("User-Agent", ""))
        path = urllib.parse.urlsplit(self.path).path
        plan = st["plan"].get(path)
        if plan:  # scripted failures, consumed one per request
            what = plan.pop(0) if len(plan) > 1 else plan[0]
            if what == "429":
                self.send_response(429)
                self.send_header("Retry-After", "0")
                self.end_headers()
                return
            if what in ("500", "503"):
                self.send_error(int(what))
                return
            if what == "cut":
                body = (st["source"] / path.lstrip("/")).read_bytes()
                self.send_response(200)
                self.send_header("Content-Type", "image/png")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body[: len(body) // 2])
                self.wfile.flush()
                self.close_connection = True
                return
        if path.startswith("/wms"):
            return self._wms()
        f = st["source"] / path.lstrip("/")
        if not f.is_file():
            self.send_error(404)
            return
        body = f.read_bytes()
        self.send_response(200)
        self.send_header("Content-Type", "image/png")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def _wms(self):
        """GetMap: an image of the box whose red is a linear ramp in latitude and green in longitude."""
        q = {k.upper(): v for k, v in urllib.parse.parse_qsl(urllib.parse.urlsplit(self.path).query)}
        self.server.state["wms"].append(q)
        version, crs = q["VERSION"], q.get("CRS") or q.get("SRS")
        if (version == "1.3.0") != ("CRS" in q) or q["REQUEST"] != "GetMap":
            body = b'<?xml version="1.0"?><ServiceExceptionReport><ServiceException>bad request</ServiceException>'
            self.send_response(200)
            self.send_header("Content-Type", "application/vnd.ogc.se_xml")
            self.end_headers()
            self.wfile.write(body)
            return
        a, b, c, d = (float(v) for v in q["BBOX"].split(","))
        w, h = int(q["WIDTH"]), int(q["HEIGHT"])
        if crs == "EPSG:4326":
            s, west, n, e = (a, b, c, d) if version == "1.3.0" else (b, a, d, c)
            lat = n - (np.arange(h) + 0.5) / h * (n - s)
            lon = west + (np.arange(w) + 0.5) / w * (e - west)
        else:  # EPSG:3857: rows equally spaced in Mercator y
            y = d - (np.arange(h) + 0.5) / h * (d - b)
            x = a + (np.arange(w) + 0.5) / w * (c - a)
            lat = np.degrees(2 * np.arctan(np.exp(y / EARTH_RADIUS_M)) - np.pi / 2)
            lon = np.degrees(x / EARTH_RADIUS_M)
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 2] = np.clip(128 + (lat[:, None] - LAT0) * 2e5, 0, 255)  # BGR: red from latitude
        img[..., 1] = np.clip(128 + (lon[None, :] - LON0) * 2e5, 0, 255)
        body = cv2.imencode(".png", img)[1].tobytes()
        self.send_response(200)
        self.send_header("Content-Type", "image/png")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


class _Server:
    def __init__(self, source: Path, plan: dict | None = None, port: int = 0):
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", port), _Handler)
        self.httpd.state = {"source": source, "plan": plan or {}, "requests": [], "agents": set(), "wms": []}
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    @property
    def state(self) -> dict:
        return self.httpd.state

    def url(self, template: str = "/{z}/{x}/{y}.png") -> str:
        return f"http://127.0.0.1:{self.port}{template}"

    def stop(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server(source):
    srv = _Server(source)
    yield srv
    srv.stop()


def _tiles(source: Path) -> list[tuple[int, int]]:
    return read_layout(source).bounds.tiles()


def _assert_same_tiles(a: Path, b: Path, tiles) -> None:
    la = read_layout(a)
    for x, y in tiles:
        ta = cv2.imread(str(a / str(la.zoom) / str(x) / f"{y}.png"), cv2.IMREAD_UNCHANGED)
        tb = cv2.imread(str(b / str(la.zoom) / str(x) / f"{y}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(ta, tb)


def test_xyz_fetch_copies_the_served_tiles_and_names_geoloc(server, source, tmp_path):
    tiles = _tiles(source)
    report = fetch_tiles(TileServer(server.url()), tiles, tmp_path / "t", ZOOM, fmt="png", config=FAST,
                         progress=False)  # fmt: skip
    assert report.complete and report.fetched == len(tiles) and report.requests == len(tiles)
    _assert_same_tiles(source, tmp_path / "t", tiles)
    assert all(a.startswith("geoloc/") for a in server.state["agents"])
    assert read_layout(tmp_path / "t").bounds == read_layout(source).bounds
    # a rerun fetches nothing
    n = len(server.state["requests"])
    again = fetch_tiles(TileServer(server.url()), tiles, tmp_path / "t", ZOOM, fmt="png", config=FAST,
                        progress=False)  # fmt: skip
    assert again.fetched == 0 and again.existing == len(tiles) and len(server.state["requests"]) == n


def test_retries_cut_connections_and_failures(source, tmp_path):
    tiles = _tiles(source)
    paths = [f"/{ZOOM}/{x}/{y}.png" for x, y in tiles]
    plan = {paths[0]: ["429", "429", "ok"], paths[1]: ["503", "ok"], paths[2]: ["cut", "ok"], paths[3]: ["500"]}
    srv = _Server(source, plan)
    try:
        outside = (tiles[-1][0] + 5, tiles[-1][1])  # not on the server: 404
        report = fetch_tiles(TileServer(srv.url()), [*tiles, outside], tmp_path / "t", ZOOM, fmt="png",
                             config=FAST, progress=False)  # fmt: skip
    finally:
        srv.stop()
    assert report.absent == (outside,)
    assert [(x, y) for x, y, _ in report.failed] == [tiles[3]]
    assert "HTTP 500" in report.failed[0][2] and "4 tries" in report.failed[0][2]
    assert report.fetched == len(tiles) - 1
    _assert_same_tiles(source, tmp_path / "t", [t for t in tiles if t != tiles[3]])  # the cut tile came whole
    assert not (tmp_path / "t" / str(ZOOM) / str(tiles[3][0]) / f"{tiles[3][1]}.png").exists()
    assert "HTTP 500" in (tmp_path / "t" / "fetch_report.json").read_text()


def test_server_vanishing_mid_run_then_resume(source, tmp_path):
    tiles = _tiles(source)
    srv = _Server(source)
    port = srv.port
    calls = {"n": 0}

    def sleep(s):  # the rate limiter's and backoff's waits: the server goes away after the 5th request
        calls["n"] += 1

    k = 5

    def opener(req, timeout):
        import urllib.request

        if len(srv.state["requests"]) >= k and srv.thread.is_alive():
            srv.stop()
        return urllib.request.urlopen(req, timeout=timeout)

    report = fetch_tiles(TileServer(srv.url()), tiles, tmp_path / "t", ZOOM, fmt="png", config=FAST,
                         progress=False, opener=opener, sleep=sleep)  # fmt: skip
    assert report.fetched == k and len(report.failed) == len(tiles) - k
    assert all("connection failed" in r for _, _, r in report.failed)
    back = _Server(source, port=port)
    try:
        again = fetch_tiles(TileServer(back.url()), tiles, tmp_path / "t", ZOOM, fmt="png", config=FAST,
                            progress=False)  # fmt: skip
    finally:
        back.stop()
    assert again.complete and again.existing == k and again.fetched == len(tiles) - k
    assert len(back.state["requests"]) == len(tiles) - k  # only what was missing
    _assert_same_tiles(source, tmp_path / "t", tiles)


def test_rate_limit_spaces_requests(server, source, tmp_path):
    now = {"t": 0.0}
    waits = []

    def sleep(s):
        waits.append(s)
        now["t"] += s

    cfg = FetchConfig(rate_limit_per_s=4.0, retries=0)
    tiles = _tiles(source)[:5]
    fetch_tiles(TileServer(server.url()), tiles, tmp_path / "t", ZOOM, config=cfg, progress=False,
                clock=lambda: now["t"], sleep=sleep)  # fmt: skip
    assert len(waits) == 4 and sum(waits) == pytest.approx(1.0)  # 5 requests at 4 a second take 1 s


@pytest.mark.parametrize("version,crs", [("1.1.1", "EPSG:3857"), ("1.3.0", "EPSG:3857"), ("1.1.1", "EPSG:4326"),
                                         ("1.3.0", "EPSG:4326")])  # fmt: skip
def test_wms_axis_order_and_rows(server, tmp_path, version, crs):
    wms = TileServer(server.url("/wms?map=ortho"), "wms", "ortho", version, crs, "image/png")
    tiles = tiles_covering(ZOOM, LAT0 - 2e-4, LON0 - 2e-4, LAT0 + 2e-4, LON0 + 2e-4).tiles()
    report = fetch_tiles(wms, tiles, tmp_path / "t", ZOOM, fmt="png", config=FAST, progress=False)
    assert report.complete and report.fetched == len(tiles)
    q = server.state["wms"][0]
    assert q["MAP"] == "ortho" and q["LAYERS"] == "ortho" and q["WIDTH"] == "256"
    assert ("CRS" if version == "1.3.0" else "SRS") in q
    layout = TileLayout(zoom=ZOOM, format="png")
    for x, y in tiles:
        rgb = TileSource(tmp_path / "t").read_tile(x, y)[0].astype(float)
        lat, lon = tile_pixel_latlon(layout, x, y)
        np.testing.assert_allclose(rgb[:, 128, 0], np.clip(128 + (lat - LAT0) * 2e5, 0, 255), atol=1.5)
        np.testing.assert_allclose(rgb[128, :, 1], np.clip(128 + (lon - LON0) * 2e5, 0, 255), atol=1.5)


def test_wms_exception_is_reported_not_written(server, tmp_path):
    url = tile_request_url(TileServer(server.url("/wms"), "wms", "x", "1.3.0"), 1, 1, 2)
    assert "CRS=EPSG%3A3857" in url and "SRS" not in url
    broken = TileServer(server.url("/wms"), "wms", "x", "1.1.1")

    def opener(req, timeout):  # a client that sends 1.3.0's CRS with 1.1.1: the server answers with XML
        import urllib.request

        return urllib.request.urlopen(req.full_url.replace("SRS=", "CRS="), timeout=timeout)

    report = fetch_tiles(broken, [(0, 0)], tmp_path / "t", 1, config=FAST, progress=False, opener=opener)
    assert len(report.failed) == 1 and "ServiceException" in report.failed[0][2]
    assert report.requests == 1  # not retried
    assert not list((tmp_path / "t").rglob("*.jpg"))


def test_tiles_along_route_cover_the_margin():
    lat = LAT0 + np.array([0.0, 0.002, 0.004])
    lon = LON0 + np.array([0.0, 0.003, 0.003])
    margin = 60.0
    got = set(tiles_along_route(lat, lon, ZOOM, margin))
    box = tiles_covering(ZOOM, lat.min() - 0.01, lon.min() - 0.01, lat.max() + 0.01, lon.max() + 0.01).tiles()

    def dist_m(x, y):  # tile centre's distance to the polyline (local metres)
        la, lo = _tile_centre(x, y)
        px = np.array([(lo - LON0) * math.cos(math.radians(LAT0)), la - LAT0]) * math.radians(1) * EARTH_RADIUS_M
        pts = np.stack([(lon - LON0) * math.cos(math.radians(LAT0)), lat - LAT0], 1) * math.radians(1) * EARTH_RADIUS_M
        best = np.inf
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            t = np.clip(np.dot(px - a, b - a) / np.dot(b - a, b - a), 0, 1)
            best = min(best, np.linalg.norm(px - (a + t * (b - a))))
        return best

    half_diag_m = 0.5 * math.sqrt(2) * 256 * TileLayout(zoom=ZOOM).ground_mpp(LAT0)
    for x, y in box:
        d = dist_m(x, y)
        if d < margin:
            assert (x, y) in got
        if d > margin * math.sqrt(2) + half_diag_m:
            assert (x, y) not in got
    assert len(got) < len(box) / 3


def _tile_centre(x, y):
    from geoloc.geo import global_px_to_latlon

    lat, lon = global_px_to_latlon(np.array([x * 256 + 128.0]), np.array([y * 256 + 128.0]), ZOOM, 256)
    return float(lat[0]), float(lon[0])


def test_cli_fetch_along_a_drive(server, tmp_path):
    drive = write_kitti_raw_drive(tmp_path / "raw", n=5, placeholder=True)
    tiles_dir = tmp_path / "tiles"
    code = cli_main(["tiles", "fetch", "--url", server.url("/missing/{z}/{x}/{y}.png"), "--drive", str(drive),
                     "--margin-m", "30", "--zoom", str(ZOOM), "--out", str(tiles_dir)])  # fmt: skip
    assert code == 0  # every tile absent on the server (404): nothing to retry
    assert server.state["requests"] and all(p.startswith("/missing/") for p in server.state["requests"])
    from geoloc.aerial.fetch import route_latlon
    from geoloc.io.drive import open_drive

    lat, lon = route_latlon(open_drive(drive))
    tx, ty = latlon_to_tile(lat, lon, ZOOM)
    assert {f"/missing/{ZOOM}/{int(a)}/{int(b)}.png" for a, b in zip(tx, ty, strict=True)} <= set(
        server.state["requests"]
    )
    failing = {f"/{ZOOM}/{x}/{y}.png": ["500"] for x, y in _tiles(server.state["source"])}
    plan_server = _Server(server.state["source"], failing)
    try:
        bbox = f"{LAT0 - 1e-4},{LON0 - 1e-4},{LAT0 + 1e-4},{LON0 + 1e-4}"
        args = ["--zoom", str(ZOOM), "--rate-limit", "1000", "--retries", "0", "--out", str(tmp_path / "t2")]
        code = cli_main(["tiles", "fetch", "--url", plan_server.url(), "--bbox", bbox, *args])
    finally:
        plan_server.stop()
    assert code == 1  # a tile could not be fetched: listed, exit 1
    assert "HTTP 500" in (tmp_path / "t2" / "fetch_report.json").read_text()


def test_bad_fetch_input_is_named(tmp_path, caplog):
    with pytest.raises(ValueError, match=r"needs \{z\}"):
        TileServer("http://127.0.0.1:1/{x}/{y}.png")
    with pytest.raises(ValueError, match="http"):
        TileServer("ftp://127.0.0.1/{z}/{x}/{y}.png")
    with pytest.raises(ValueError, match="layer"):
        TileServer("http://127.0.0.1:1/wms", "wms")
    with caplog.at_level(logging.ERROR):
        code = cli_main(["tiles", "fetch", "--url", "http://127.0.0.1:1/{z}/{x}/{y}.png", "--bbox", "49.1,8.3,49.0,8.4",
                         "--out", str(tmp_path / "t")])  # fmt: skip
    assert code == 1 and "--bbox" in caplog.text and "south < north" in caplog.text
    assert not (tmp_path / "t").exists()


def test_a_server_answering_html_is_reported(tmp_path):
    class Html(_Handler):
        def do_GET(self):
            body = b"<!DOCTYPE html><html><body>Please log in</body></html>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Html)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{httpd.server_address[1]}/{{z}}/{{x}}/{{y}}.png"
        report = fetch_tiles(TileServer(url), [(1, 1)], tmp_path / "t", 2, config=FAST, progress=False)
    finally:
        httpd.shutdown()
        httpd.server_close()
    assert len(report.failed) == 1 and "text/html instead of an image" in report.failed[0][2]
    assert "Please log in" in report.failed[0][2] and report.requests == 1
