"""A world's solid objects as the ray-casting kernels read them: the builder of the primitives' flat arrays, the
planes of boxes, gabled houses and cars, and the cell lists of a uniform grid."""

from __future__ import annotations

import math

import numpy as np

from geoloc.sim import raycast as rc


class _PrimBuilder:
    """Collects primitives into the flat arrays the kernels read."""

    def __init__(self) -> None:
        self.kind: list[int] = []
        self.geo: list[list[float]] = []
        self.shade: list[int] = []
        self.material: list[int] = []
        self.rgb: list[np.ndarray] = []
        self.rgb2: list[np.ndarray] = []
        self.aux: list[list[float]] = []
        self.bbox: list[tuple[float, float, float, float, float]] = []
        self.planes: list[np.ndarray] = []
        self.plane_kind: list[np.ndarray] = []
        self.plane_aux: list[np.ndarray] = []
        self.n_planes = 0

    def _add(self, kind, geo, shade, material, rgb, rgb2, aux, bbox) -> None:
        self.kind.append(kind)
        self.geo.append(list(geo) + [0.0] * (8 - len(geo)))
        self.shade.append(shade)
        self.material.append(int(material))
        self.rgb.append(np.asarray(rgb, np.float32))
        self.rgb2.append(np.asarray(rgb2, np.float32))
        a = [0.0] * 8
        for k, v in aux.items():
            a[k] = v
        self.aux.append(a)
        self.bbox.append(bbox)

    def poly(self, planes, kinds, paux, shade, material, rgb, rgb2, aux, bbox) -> None:
        self._add(rc.KIND_POLY, [self.n_planes, len(planes)], shade, material, rgb, rgb2, aux, bbox)
        self.planes.append(planes)
        self.plane_kind.append(kinds)
        self.plane_aux.append(paux)
        self.n_planes += len(planes)

    def cylinder(self, cx, cy, r, z0, z1, material, rgb, aux) -> None:
        self._add(
            rc.KIND_CYL,
            [cx, cy, r, z0, z1],
            rc.SHADE_PLAIN,
            material,
            rgb,
            rgb,
            aux,
            (cx - r, cy - r, cx + r, cy + r, z1),
        )

    def ellipsoid(self, cx, cy, cz, rxy, rz, material, rgb, aux) -> None:
        self._add(
            rc.KIND_ELL,
            [cx, cy, cz, rxy, rz],
            rc.SHADE_CANOPY,
            material,
            rgb,
            rgb,
            aux,
            (cx - rxy, cy - rxy, cx + rxy, cy + rxy, cz + rz),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        p = len(self.kind)
        return {
            "kind": np.asarray(self.kind, np.int8).reshape(p),
            "geo": np.asarray(self.geo, np.float64).reshape(p, 8),
            "shade": np.asarray(self.shade, np.int8).reshape(p),
            "material": np.asarray(self.material, np.uint8).reshape(p),
            "rgb": np.asarray(self.rgb, np.float32).reshape(p, 3),
            "rgb2": np.asarray(self.rgb2, np.float32).reshape(p, 3),
            "aux": np.asarray(self.aux, np.float64).reshape(p, 8),
            "bbox": np.asarray(self.bbox, np.float64).reshape(p, 5),
            "planes": np.concatenate(self.planes).astype(np.float64) if self.planes else np.zeros((0, 4)),
            "plane_kind": np.concatenate(self.plane_kind).astype(np.int8) if self.planes else np.zeros(0, np.int8),
            "plane_aux": np.concatenate(self.plane_aux).astype(np.float64) if self.planes else np.zeros((0, 2)),
        }


def _box_planes(cx, cy, yaw, half_l, half_w, z0, z1, top_kind=rc.FACE_TOP, side_kind=rc.FACE_SIDE):
    """Planes (6, 4), kinds (6,), wall (u0, length) (6, 2) of an oriented box; corners (4, 2)."""
    c, s = math.cos(yaw), math.sin(yaw)
    a = np.array([c, s])
    b = np.array([-s, c])
    ctr = np.array([cx, cy])
    corners = np.array(
        [
            ctr - half_l * a - half_w * b,
            ctr + half_l * a - half_w * b,
            ctr + half_l * a + half_w * b,
            ctr - half_l * a + half_w * b,
        ]
    )
    planes, kinds, paux = [], [], []
    for n2, h, _, ho in (
        (a, half_l, b, half_w),
        (-a, half_l, b, half_w),
        (b, half_w, a, half_l),
        (-b, half_w, a, half_l),
    ):
        planes.append([n2[0], n2[1], 0.0, float(n2 @ ctr) + h])
        kinds.append(side_kind)
        t = np.array([-n2[1], n2[0]])
        paux.append([float(t @ ctr) - ho, 2.0 * ho])
    planes.append([0.0, 0.0, 1.0, z1])
    kinds.append(top_kind)
    paux.append([0.0, 0.0])
    planes.append([0.0, 0.0, -1.0, -z0])
    kinds.append(rc.FACE_BOTTOM)
    paux.append([0.0, 0.0])
    return np.array(planes), np.array(kinds, np.int8), np.array(paux), corners


def _gabled_planes(cx, cy, yaw, half_l, half_w, eave, ridge):
    """A box of walls up to the ridge cut by two roof planes sloping from the ridge (along yaw) to the eaves."""
    planes, kinds, paux, corners = _box_planes(cx, cy, yaw, half_l, half_w, 0.0, ridge)
    keep = kinds != rc.FACE_TOP
    planes, kinds, paux = planes[keep], kinds[keep], paux[keep]
    c, s = math.cos(yaw), math.sin(yaw)
    b = np.array([-s, c])
    ctr = np.array([cx, cy])
    rise = ridge - eave
    roof = []
    for sign in (1.0, -1.0):
        n = np.array([sign * rise * b[0], sign * rise * b[1], half_w])
        n /= np.linalg.norm(n)
        p_eave = np.array([*(ctr + sign * half_w * b), eave])
        roof.append([n[0], n[1], n[2], float(n @ p_eave)])
    planes = np.vstack([planes, roof])
    kinds = np.concatenate([kinds, [rc.FACE_TOP, rc.FACE_TOP]]).astype(np.int8)
    paux = np.vstack([paux, [[0.0, 0.0], [0.0, 0.0]]])
    return planes, kinds, paux, corners


#: Plane kinds of a car's two parts: the body (4 sides, top, bottom) and the glass cabin (4 glass, top, bottom).
_CAR_KINDS = np.array(
    [[rc.FACE_SIDE] * 4 + [rc.FACE_TOP, rc.FACE_BOTTOM], [rc.FACE_GLASS] * 4 + [rc.FACE_TOP, rc.FACE_BOTTOM]], np.int8
)


def _car_planes(xy_m: np.ndarray, yaw_rad: np.ndarray, size_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planes of cars: a body box and a glass cabin with sloped windscreens (kinds: ``_CAR_KINDS``).

    Args:
        xy_m: (V, 2) centres; yaw_rad: (V,); size_m: (V, 3) length, width, height.

    Returns:
        planes (V, 2, 6, 4) as ``n . p <= d`` rows, and the parts' top heights (V, 2).
    """
    n = len(yaw_rad)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    a = np.stack([c, s], 1)
    b = np.stack([-s, c], 1)
    length, width, height = size_m[:, 0], size_m[:, 1], size_m[:, 2]
    body_top = 0.55 * height
    out = np.zeros((n, 2, 6, 4))

    def box(part, ctr, hl, hw, z0, z1):
        for k, (nv, h) in enumerate(((a, hl), (-a, hl), (b, hw), (-b, hw))):
            out[:, part, k, :2] = nv
            out[:, part, k, 3] = np.einsum("ij,ij->i", nv, ctr) + h
        out[:, part, 4, 2], out[:, part, 4, 3] = 1.0, z1
        out[:, part, 5, 2], out[:, part, 5, 3] = -1.0, -z0

    box(0, xy_m, 0.5 * length, 0.5 * width, np.full(n, 0.18), body_top)
    cab_ctr = xy_m - (0.05 * length)[:, None] * a
    box(1, cab_ctr, 0.3 * length, 0.45 * width, body_top, height)
    for k, sign, tilt in ((0, 1.0, math.radians(55.0)), (1, -1.0, math.radians(35.0))):  # windscreens
        nv = np.column_stack([sign * a * math.cos(tilt), np.full(n, math.sin(tilt))])
        base = np.column_stack([cab_ctr + (sign * 0.36 * length)[:, None] * a, body_top])
        out[:, 1, k, :3] = nv
        out[:, 1, k, 3] = np.einsum("ij,ij->i", nv, base)
    return out, np.stack([body_top, height], 1)


def _csr_cells(i0: np.ndarray, i1: np.ndarray, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell lists of items covering inclusive cell rectangles.

    Args:
        i0, i1: (P, 2) first and last cell (column, row) of each item.
        nx, ny: grid size.

    Returns:
        start (nx * ny + 1,) int64 and items int32: cell c (= row * nx + column) lists
        ``items[start[c]:start[c + 1]]`` in increasing item order.
    """
    wx = i1[:, 0] - i0[:, 0] + 1
    count = wx * (i1[:, 1] - i0[:, 1] + 1)
    items_a = np.repeat(np.arange(len(i0)), count)
    k = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)  # index within the item's cells
    cells_a = (i0[items_a, 1] + k // wx[items_a]) * nx + i0[items_a, 0] + k % wx[items_a]
    order = np.argsort(cells_a, kind="stable")
    counts = np.bincount(cells_a[order], minlength=nx * ny)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), items_a[order].astype(np.int32)


_EMPTY_DYNAMIC = (
    np.zeros((0, 6)),
    np.zeros((0, 4)),
    np.zeros(0, np.int8),
    np.zeros((0, 3), np.float32),
    np.zeros((0, 3), np.float32),
)
