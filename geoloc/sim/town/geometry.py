"""Plane geometry of the town generator: polylines (arc length, normals, offsets, parts), oriented rectangles and
the coarse occupancy raster that placement checks use."""

from __future__ import annotations

import math

import cv2
import numpy as np

from geoloc.geometry import rot_z


def polyline_lengths_m(points_m: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex, (M,), starting at 0."""
    seg = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def polyline_normals(points_m: np.ndarray) -> np.ndarray:
    """Unit left normals at each vertex of a polyline (mean of the adjacent segments' normals), (M, 2)."""
    d = np.diff(points_m, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t = np.empty_like(points_m, dtype=np.float64)
    t[0], t[-1] = d[0], d[-1]
    t[1:-1] = d[:-1] + d[1:]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def offset_polyline(points_m: np.ndarray, offset_m: float) -> np.ndarray:
    """The polyline moved sideways by ``offset_m`` (positive = left of the direction of travel), (M, 2)."""
    return points_m + offset_m * polyline_normals(points_m)


def sub_polyline(points_m: np.ndarray, s0_m: float, s1_m: float) -> np.ndarray:
    """The part of a polyline between arc lengths s0 and s1 (interpolated ends), (M', 2)."""
    s = polyline_lengths_m(points_m)
    inner = (s > s0_m) & (s < s1_m)
    a = np.array([np.interp(s0_m, s, points_m[:, 0]), np.interp(s0_m, s, points_m[:, 1])])
    b = np.array([np.interp(s1_m, s, points_m[:, 0]), np.interp(s1_m, s, points_m[:, 1])])
    return np.vstack([a, points_m[inner], b])


def _point_at(points_m: np.ndarray, s_all: np.ndarray, s_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent at arc length ``s_m``."""
    k = int(np.clip(np.searchsorted(s_all, s_m) - 1, 0, len(points_m) - 2))
    d = points_m[k + 1] - points_m[k]
    seg = max(float(np.linalg.norm(d)), 1e-12)
    f = (s_m - s_all[k]) / seg
    return points_m[k] + f * d, d / seg


def _rect_corners(center: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle of ``size`` (length along ``yaw``, width) centred on ``center``."""
    hx, hy = 0.5 * size[0], 0.5 * size[1]
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ rot_z(yaw)[:2, :2].T + center


# ------------------------------------------------------------------ occupancy (placement checks only)


class _Occupancy:
    """A coarse boolean raster of the town, for "is this place free" tests while placing objects."""

    def __init__(self, bounds: tuple[float, float, float, float], res_m: float = 0.5):
        self.x0, self.y0 = bounds[0], bounds[1]
        self.res = res_m
        self.w = int(math.ceil((bounds[2] - bounds[0]) / res_m))
        self.h = int(math.ceil((bounds[3] - bounds[1]) / res_m))
        self.grid = np.zeros((self.h, self.w), np.uint8)

    def _px(self, pts: np.ndarray) -> np.ndarray:
        return np.round(((pts - [self.x0, self.y0]) / self.res) * 16).astype(np.int32)

    def stroke(self, pts: np.ndarray, width_m: float) -> None:
        th = max(1, int(round(width_m / self.res)))
        cv2.polylines(self.grid, [self._px(pts)], False, 1, thickness=th, lineType=cv2.LINE_8, shift=4)

    def fill(self, poly: np.ndarray) -> None:
        cv2.fillPoly(self.grid, [self._px(poly)], 1, lineType=cv2.LINE_8, shift=4)

    def free(self, poly: np.ndarray) -> bool:
        px = (poly - [self.x0, self.y0]) / self.res
        lo = np.floor(px.min(axis=0)).astype(int) - 1
        hi = np.ceil(px.max(axis=0)).astype(int) + 2
        if lo[0] < 0 or lo[1] < 0 or hi[0] > self.w or hi[1] > self.h:
            return False
        roi = self.grid[lo[1] : hi[1], lo[0] : hi[0]]
        mask = np.zeros_like(roi)
        cv2.fillPoly(mask, [np.round((px - lo) * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        return not np.any(roi & mask)

    def point_free(self, xy: np.ndarray) -> bool:
        c = int((xy[0] - self.x0) / self.res)
        r = int((xy[1] - self.y0) / self.res)
        return 0 <= c < self.w and 0 <= r < self.h and not self.grid[r, c]
