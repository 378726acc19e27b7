"""Object kernels: a ray's nearest hit of a convex polytope, a vertical cylinder or an ellipsoid, and the 2-D grid
walk (a DDA that jumps over coarse blocks the ray passes above) that finds its nearest primitive."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from geoloc.sim.raycast.constants import _FM, BLOCK_OBJ, FAR, KIND_CYL, KIND_POLY


@njit(cache=True, fastmath=_FM, inline="always")
def _hit_poly(ox, oy, oz, dx, dy, dz, planes, q0, nq, tmax):
    """Nearest entry of a ray into a convex polytope ``n . p <= d``; returns (t, plane index) or (FAR, -1)."""
    t0 = 0.0
    t1 = tmax
    face = -1
    for q in range(q0, q0 + nq):
        nx = planes[q, 0]
        ny = planes[q, 1]
        nz = planes[q, 2]
        dist = planes[q, 3] - (nx * ox + ny * oy + nz * oz)
        den = nx * dx + ny * dy + nz * dz
        if abs(den) < 1e-12:
            if dist < 0.0:
                return FAR, -1
            continue
        t = dist / den
        if den < 0.0:
            if t > t0:
                t0 = t
                face = q
        elif t < t1:
            t1 = t
        if t0 > t1:
            return FAR, -1
    if face < 0:
        return FAR, -1
    return t0, face


@njit(cache=True, fastmath=_FM)
def _hit_cyl(ox, oy, oz, dx, dy, dz, g, tmax):
    """Vertical cylinder g = (cx, cy, r, z0, z1); returns (t, face) with face 0 side, 1 top."""
    cx = g[0]
    cy = g[1]
    r = g[2]
    z0 = g[3]
    z1 = g[4]
    px = ox - cx
    py = oy - cy
    a = dx * dx + dy * dy
    best = FAR
    face = -1
    if a > 1e-12:
        b = px * dx + py * dy
        c = px * px + py * py - r * r
        disc = b * b - a * c
        if disc >= 0.0:
            t = (-b - math.sqrt(disc)) / a
            if t > 0.0 and t < tmax:
                z = oz + t * dz
                if z >= z0 and z <= z1:
                    best = t
                    face = 0
    if dz < 0.0 and oz > z1:
        t = (z1 - oz) / dz
        if t < best and t < tmax:
            hx = px + t * dx
            hy = py + t * dy
            if hx * hx + hy * hy <= r * r:
                best = t
                face = 1
    return best, face


@njit(cache=True, fastmath=_FM)
def _hit_ell(ox, oy, oz, dx, dy, dz, g, tmax):
    """Ellipsoid g = (cx, cy, cz, r_xy, r_z); returns (t, 0) or (FAR, -1)."""
    s = g[3] / g[4]
    px = ox - g[0]
    py = oy - g[1]
    pz = (oz - g[2]) * s
    ez = dz * s
    a = dx * dx + dy * dy + ez * ez
    b = px * dx + py * dy + pz * ez
    c = px * px + py * py + pz * pz - g[3] * g[3]
    disc = b * b - a * c
    if disc < 0.0:
        return FAR, -1
    t = (-b - math.sqrt(disc)) / a
    if t <= 0.0 or t >= tmax:
        return FAR, -1
    return t, 0


@njit(cache=True, fastmath=_FM)
def _hit_prim(p, ox, oy, oz, dx, dy, dz, kind, geo, planes, tmax):
    k = kind[p]
    if k == KIND_POLY:
        return _hit_poly(ox, oy, oz, dx, dy, dz, planes, np.int64(geo[p, 0]), np.int64(geo[p, 1]), tmax)
    if k == KIND_CYL:
        return _hit_cyl(ox, oy, oz, dx, dy, dz, geo[p], tmax)
    return _hit_ell(ox, oy, oz, dx, dy, dz, geo[p], tmax)


@njit(cache=True, fastmath=_FM)
def _objects_nearest(
    ox, oy, oz, dx, dy, dz, tmax, grid_meta, cell_start, cell_items, cell_ztop, coarse_ztop, kind, geo, planes
):
    """Nearest primitive along the ray within (0, tmax) by a 2-D DDA over the coarse grid.

    Returns (t, primitive, face).
    """
    gx0 = grid_meta[0]
    gy0 = grid_meta[1]
    cs = grid_meta[2]
    nx = np.int64(grid_meta[3])
    ny = np.int64(grid_meta[4])
    zmax = grid_meta[5]
    best = tmax
    best_p = -1
    best_f = -1
    # clip the ray to the grid's box (x, y) and to z <= zmax
    ta = 0.0
    tb = tmax
    if dz > 1e-12:
        tz = (zmax - oz) / dz
        if tz < tb:
            tb = tz
    elif dz < -1e-12:
        if oz > zmax:
            ta = max(ta, (zmax - oz) / dz)
        tb = min(tb, -oz / dz)  # every object stands on the ground (z >= 0)
    elif oz > zmax:
        return FAR, -1, -1
    gx1 = gx0 + nx * cs
    gy1 = gy0 + ny * cs
    if abs(dx) > 1e-12:
        t1 = (gx0 - ox) / dx
        t2 = (gx1 - ox) / dx
        if t1 > t2:
            t1, t2 = t2, t1
        ta = max(ta, t1)
        tb = min(tb, t2)
    elif ox < gx0 or ox >= gx1:
        return FAR, -1, -1
    if abs(dy) > 1e-12:
        t1 = (gy0 - oy) / dy
        t2 = (gy1 - oy) / dy
        if t1 > t2:
            t1, t2 = t2, t1
        ta = max(ta, t1)
        tb = min(tb, t2)
    elif oy < gy0 or oy >= gy1:
        return FAR, -1, -1
    if ta >= tb:
        return FAR, -1, -1
    sx = ox + ta * dx
    sy = oy + ta * dy
    ix = min(max(np.int64(math.floor((sx - gx0) / cs)), 0), nx - 1)
    iy = min(max(np.int64(math.floor((sy - gy0) / cs)), 0), ny - 1)
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    if abs(dx) > 1e-12:
        nxt = gx0 + (ix + (1 if dx > 0 else 0)) * cs
        tmx = (nxt - ox) / dx
        tdx = cs / abs(dx)
    else:
        tmx = FAR
        tdx = FAR
    if abs(dy) > 1e-12:
        nxt = gy0 + (iy + (1 if dy > 0 else 0)) * cs
        tmy = (nxt - oy) / dy
        tdy = cs / abs(dy)
    else:
        tmy = FAR
        tdy = FAR
    t_in = ta
    mb0 = -1
    mb1 = -1
    mb2 = -1
    mb3 = -1
    bcs = cs * BLOCK_OBJ
    nbx = coarse_ztop.shape[1]
    cur_b = -1
    while True:
        # coarse blocks of BLOCK_OBJ x BLOCK_OBJ cells: jump over a block that the ray passes above
        b = (iy // BLOCK_OBJ) * nbx + ix // BLOCK_OBJ
        if b != cur_b:
            bx = ix // BLOCK_OBJ
            by = iy // BLOCK_OBJ
            tbx = FAR
            if dx > 1e-12:
                tbx = (gx0 + (bx + 1) * bcs - ox) / dx
            elif dx < -1e-12:
                tbx = (gx0 + bx * bcs - ox) / dx
            tby = FAR
            if dy > 1e-12:
                tby = (gy0 + (by + 1) * bcs - oy) / dy
            elif dy < -1e-12:
                tby = (gy0 + by * bcs - oy) / dy
            t_bx = min(tbx, tby, tb)
            if min(oz + dz * t_in, oz + dz * t_bx) > coarse_ztop[by, bx]:
                if t_bx >= tb:
                    break
                t_in = t_bx
                tj = t_bx + 1e-7
                ix = np.int64(math.floor((ox + tj * dx - gx0) / cs))
                iy = np.int64(math.floor((oy + tj * dy - gy0) / cs))
                if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                    break
                if abs(dx) > 1e-12:
                    tmx = (gx0 + (ix + (1 if dx > 0 else 0)) * cs - ox) / dx
                if abs(dy) > 1e-12:
                    tmy = (gy0 + (iy + (1 if dy > 0 else 0)) * cs - oy) / dy
                continue
            cur_b = b
        t_out = min(tmx, tmy, tb)
        c = iy * nx + ix
        s0 = cell_start[c]
        s1 = cell_start[c + 1]
        if s1 > s0:
            z_lo = min(oz + dz * t_in, oz + dz * t_out)
            if z_lo <= cell_ztop[c]:
                for k in range(s0, s1):
                    p = cell_items[k]
                    # mailbox: a primitive spanning several cells is tested once per ray
                    if p == mb0 or p == mb1 or p == mb2 or p == mb3:
                        continue
                    mb3 = mb2
                    mb2 = mb1
                    mb1 = mb0
                    mb0 = p
                    t, f = _hit_prim(p, ox, oy, oz, dx, dy, dz, kind, geo, planes, best)
                    if t < best:
                        best = t
                        best_p = p
                        best_f = f
        if best <= t_out or t_out >= tb:
            break
        t_in = t_out
        if tmx < tmy:
            ix += step_x
            tmx += tdx
            if ix < 0 or ix >= nx:
                break
        else:
            iy += step_y
            tmy += tdy
            if iy < 0 or iy >= ny:
                break
    if best_p < 0:
        return FAR, -1, -1
    return best, best_p, best_f
