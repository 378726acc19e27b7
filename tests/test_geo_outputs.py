"""Global poses out: <row>.geo.csv, <row>.cov.csv and trajectories.geojson, read back with a GIS reader and
round-tripped to the local frame with pyproj."""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import replace

import numpy as np
import pytest
from pyproj import Transformer

from geoloc.geo import GeoAnchor
from geoloc.io.generic_csv import write_generic_drive
from geoloc.io.geo_outputs import COV_COLUMNS, GEO_COLUMNS, geo_rows
from geoloc.io.tum import read_tum
from runners.cli import main
from tests.test_cli_estimators import FAST, _sim_drive

pyogrio = pytest.importorskip("pyogrio")

ANCHOR = GeoAnchor(49.0069, 8.4037, 115.0)


def _local_from_latlon(lat, lon) -> np.ndarray:
    """The local frame's definition (geoloc.geo), written out: Web Mercator metres from the anchor, times
    cos(anchor latitude)."""
    to = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    x0, y0 = to.transform(ANCHOR.lon_deg, ANCHOR.lat_deg)
    x, y = to.transform(np.asarray(lon), np.asarray(lat))
    k = math.cos(math.radians(ANCHOR.lat_deg))
    return np.stack([(np.asarray(x) - x0) * k, (np.asarray(y) - y0) * k], axis=-1)


def test_geo_rows_anchor_bearing_and_sigmas():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, :2, 3] = [100.0, 0.0]  # 100 m east, facing east (bearing 90)
    yaw = math.radians(30.0)  # facing 30 deg north of east: bearing 60
    T[2, :2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    cov = np.tile(np.diag([0.04, 0.09, math.radians(2.0) ** 2]), (3, 1, 1))
    cov[2] = np.nan
    rows = geo_rows(ANCHOR, np.array([0.0, 1.0, 2.0]), T, cov)
    assert rows[0, 1] == pytest.approx(ANCHOR.lat_deg, abs=1e-12) and rows[0, 2] == pytest.approx(ANCHOR.lon_deg)
    np.testing.assert_allclose(_local_from_latlon(rows[1, 1], rows[1, 2]), [100.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rows[:, 3], [90.0, 90.0, 60.0])
    np.testing.assert_allclose(rows[0, 4:], [0.2, 0.3, 2.0])
    assert np.isnan(rows[2, 4:]).all()


def test_compare_writes_geo_outputs_a_gis_reads(tmp_path):
    drive = replace(_sim_drive(), anchor=ANCHOR)
    write_generic_drive(tmp_path / "drive", drive)
    out = tmp_path / "out"
    assert main(["compare", str(tmp_path / "drive"), *FAST, "--out", str(out), "--no-progress"]) == 0
    info = pyogrio.read_info(out / "trajectories.geojson")
    assert info["geometry_type"] == "LineString" and info["crs"] in ("EPSG:4326", "OGC:CRS84")
    meta, _, geometry, fields = pyogrio.raw.read(out / "trajectories.geojson", return_fids=False)
    names = list(fields[meta["fields"].tolist().index("name")])
    assert "ground_truth" in names and "batch" in names and "ekf" in names
    for name, wkb in zip(names, geometry, strict=True):
        lonlat = _linestring_from_wkb(wkb)
        assert np.all(np.abs(lonlat[:, 0] - ANCHOR.lon_deg) < 0.1) and np.all(
            np.abs(lonlat[:, 1] - ANCHOR.lat_deg) < 0.1
        )
        xy = _local_from_latlon(lonlat[:, 1], lonlat[:, 0])
        if name == "ground_truth":
            ref = drive.ground_truth.T_world_body[:, :2, 3]
        else:
            ref = read_tum(out / f"{name}.tum").T_world_body[:, :2, 3]
        np.testing.assert_allclose(xy, ref, atol=0.01)  # 1 cm
    for row in ("ekf", "batch", "isam2_online"):
        with open(out / f"{row}.geo.csv", newline="") as f:
            recs = list(csv.reader(f))
        assert tuple(recs[0]) == GEO_COLUMNS
        vals = np.array([[float(v) if v else np.nan for v in r] for r in recs[1:]])
        tum = read_tum(out / f"{row}.tum")
        np.testing.assert_allclose(vals[:, 0], tum.t_s, atol=1e-6)
        np.testing.assert_allclose(_local_from_latlon(vals[:, 1], vals[:, 2]), tum.T_world_body[:, :2, 3], atol=0.01)
        assert np.all((vals[:, 3] >= 0) & (vals[:, 3] < 360))
        with open(out / f"{row}.cov.csv", newline="") as f:
            cov = list(csv.reader(f))
        assert tuple(cov[0]) == COV_COLUMNS and len(cov) == len(recs)
        if row == "ekf":  # sigmas from the covariance, finite and positive
            c = np.array([[float(v) for v in r] for r in cov[1:]])
            assert np.all(vals[:, 4:] > 0)
            np.testing.assert_allclose(vals[:, 4], np.sqrt(c[:, 1]), rtol=1e-3, atol=1e-4)
            np.testing.assert_allclose(vals[:, 6], np.degrees(np.sqrt(c[:, 6])), rtol=1e-3, atol=1e-4)


def _linestring_from_wkb(wkb: bytes) -> np.ndarray:
    """(N, 2) coordinates of a 2-D WKB LineString (byte order, type 2, count, then x y doubles)."""
    order = "<" if wkb[0] == 1 else ">"
    kind, n = np.frombuffer(wkb[1:9], f"{order}u4")
    assert kind == 2, f"WKB type {kind}, expected a LineString"
    return np.frombuffer(wkb[9 : 9 + 16 * int(n)], f"{order}f8").reshape(-1, 2)


def test_drive_without_anchor_says_so(tmp_path, caplog):
    write_generic_drive(tmp_path / "drive", _sim_drive())
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING):
        assert main(["smooth", str(tmp_path / "drive"), "--out", str(out), "batch.covariance=false"]) == 0
    assert "no geo anchor" in caplog.text
    assert (out / "batch.tum").is_file() and (out / "batch.cov.csv").is_file()
    assert not (out / "batch.geo.csv").exists() and not (out / "trajectories.geojson").exists()
