"""Global poses out: per-row CSVs of latitude, longitude and bearing with their 1-sigma uncertainties, local-frame
covariances, and one GeoJSON of every trajectory.

- ``<row>.geo.csv``: ``t_s,lat_deg,lon_deg,bearing_deg,sigma_east_m,sigma_north_m,sigma_bearing_deg``. Latitude and
  longitude are WGS84 through the drive's anchor (:class:`geoloc.geo.LocalFrame`: east and north of the local
  frame are metres at the anchor), the bearing is :func:`geoloc.geo.yaw_rad_to_bearing_deg` of the yaw, the sigmas
  are the square roots of the estimator's covariance diagonal (east = x, north = y, bearing = yaw in degrees);
  empty where the estimator gives none (a NaN covariance).
- ``<row>.cov.csv``: ``t_s`` and the upper triangle of the (x_m, y_m, yaw_rad) covariance in the local frame
  (TUM files carry no covariance): ``cov_x_x_m2,cov_x_y_m2,cov_x_yaw_m_rad,cov_y_y_m2,cov_y_yaw_m_rad,
  cov_yaw_yaw_rad2``.
- ``trajectories.geojson`` (RFC 7946): a FeatureCollection with one LineString per row and one for the ground
  truth, coordinates ``[lon_deg, lat_deg]`` (WGS84, RFC 7946's order) with 9 decimals (0.1 mm); properties
  ``name``, ``kind`` (``estimate`` or ``ground_truth``), ``t_start_s``, ``t_end_s``, ``poses``.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from geoloc.geo import GeoAnchor, LocalFrame, yaw_rad_to_bearing_deg
from geoloc.geometry import xy_yaw_of_T
from geoloc.io.atomic import write_bytes_atomic, write_text_atomic

__all__ = ["GEO_COLUMNS", "COV_COLUMNS", "geo_rows", "write_geo_csv", "write_cov_csv", "write_geojson"]

GEO_COLUMNS = ("t_s", "lat_deg", "lon_deg", "bearing_deg", "sigma_east_m", "sigma_north_m", "sigma_bearing_deg")
COV_COLUMNS = ("t_s", "cov_x_x_m2", "cov_x_y_m2", "cov_x_yaw_m_rad", "cov_y_y_m2", "cov_y_yaw_m_rad",
               "cov_yaw_yaw_rad2")  # fmt: skip
_TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def geo_rows(anchor: GeoAnchor | None, t_s: np.ndarray, T_world_body: np.ndarray, cov_xy_yaw: np.ndarray | None = None):
    """The columns of :data:`GEO_COLUMNS` for a trajectory, shape (N, 7) float64 (NaN sigmas where unknown).

    Args:
        anchor: the drive's geo anchor (origin of the local ``world`` frame); None: NaN latitude and longitude.
        t_s: shape (N,).
        T_world_body: shape (N, 4, 4).
        cov_xy_yaw: shape (N, 3, 3) covariance of (x_m, y_m, yaw_rad), or None.
    """
    t_s = np.asarray(t_s, np.float64)
    xy_yaw = xy_yaw_of_T(np.asarray(T_world_body, np.float64)).reshape(-1, 3)
    out = np.full((len(t_s), 7), np.nan)
    out[:, 0] = t_s
    if anchor is not None:
        out[:, 1], out[:, 2] = LocalFrame(anchor).to_geo(xy_yaw[:, 0], xy_yaw[:, 1])
    out[:, 3] = yaw_rad_to_bearing_deg(xy_yaw[:, 2])
    if cov_xy_yaw is not None and len(cov_xy_yaw):
        diag = np.diagonal(np.asarray(cov_xy_yaw, np.float64), axis1=1, axis2=2)
        with np.errstate(invalid="ignore"):
            sig = np.sqrt(np.where(diag >= 0, diag, np.nan))
        out[:, 4], out[:, 5], out[:, 6] = sig[:, 0], sig[:, 1], np.degrees(sig[:, 2])
    return out


def _csv(columns: Sequence[str], rows: np.ndarray, formats: Sequence[str]) -> bytes:
    buf = io.StringIO()
    buf.write(",".join(columns) + "\n")
    for row in rows:
        buf.write(",".join("" if not math.isfinite(v) else f % v for f, v in zip(formats, row, strict=True)) + "\n")
    return buf.getvalue().encode()


def write_geo_csv(path: str | Path, anchor: GeoAnchor, t_s, T_world_body, cov_xy_yaw=None) -> Path:
    """Writes ``<row>.geo.csv`` (module docstring) atomically; returns its path."""
    rows = geo_rows(anchor, t_s, T_world_body, cov_xy_yaw)
    fmts = ("%.6f", "%.10f", "%.10f", "%.5f", "%.4f", "%.4f", "%.4f")
    write_bytes_atomic(path, _csv(GEO_COLUMNS, rows, fmts))
    return Path(path)


def write_cov_csv(path: str | Path, t_s, cov_xy_yaw) -> Path:
    """Writes ``<row>.cov.csv`` (module docstring) atomically; returns its path."""
    cov = np.asarray(cov_xy_yaw, np.float64).reshape(-1, 3, 3)
    rows = np.column_stack([np.asarray(t_s, np.float64), *[cov[:, i, j] for i, j in _TRIU]])
    write_bytes_atomic(path, _csv(COV_COLUMNS, rows, ("%.6f",) + ("%.9g",) * 6))
    return Path(path)


def write_geojson(
    path: str | Path, anchor: GeoAnchor, lines: Sequence[tuple[str, str, np.ndarray, np.ndarray]]
) -> Path:
    """Writes ``trajectories.geojson`` (module docstring) atomically; returns its path.

    Args:
        path: the file.
        anchor: the drive's geo anchor.
        lines: (name, kind, t_s (N,), T_world_body (N, 4, 4)) per trajectory; kind ``estimate`` or
            ``ground_truth``. Trajectories with fewer than two poses are left out (a LineString needs two).
    """
    frame = LocalFrame(anchor)
    features = []
    for name, kind, t_s, T in lines:
        if len(t_s) < 2:
            continue
        xy = np.asarray(T, np.float64)[:, :2, 3]
        lat, lon = frame.to_geo(xy[:, 0], xy[:, 1])
        coords = [[round(float(a), 9), round(float(b), 9)] for a, b in zip(lon, lat, strict=True)]
        props = {"name": name, "kind": kind, "t_start_s": float(t_s[0]), "t_end_s": float(t_s[-1]), "poses": len(t_s)}
        features.append(
            {"type": "Feature", "properties": props, "geometry": {"type": "LineString", "coordinates": coords}}
        )
    doc = {"type": "FeatureCollection", "features": features}
    write_text_atomic(path, json.dumps(doc, separators=(",", ":")) + "\n")
    return Path(path)
