"""Numba kernels of the world's ray casting (used by :class:`geoloc.sim.world.World`; no public API here).

The scene is (a) a ground raster of surface classes (0.1 m cells) whose heights are 0 or the curb height, hit
analytically at its height planes and walked with a 2-D DDA only inside the thin height band, where curb faces
are, crossing blocks of 16 x 16 cells without a raised cell in one step; lane markings are exact segments in a
2 m grid, tested where a ray meets flat ground; (b) solid primitives (convex polytopes given by planes, vertical
cylinders, ellipsoids) listed in a uniform 2-D grid and traversed with a 2-D DDA (Amanatides-Woo), nearest hit
first, skipping blocks of 8 x 8 cells that the ray passes above; (c) a short list of dynamic polytopes (moving
vehicles at the query time), tested against every ray.

Conventions: distances along unit directions; inside the kernels a large finite number (``FAR``) stands for "no
hit" (fastmath is on without its no-NaN/no-Inf assumptions); a miss is written as ``inf``. Parallel over rays
with ``prange``; compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

FAR = 1e30
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}  # fastmath without nnan/ninf

# primitive kinds
KIND_POLY, KIND_CYL, KIND_ELL = 0, 1, 2
# polytope plane kinds
FACE_SIDE, FACE_TOP, FACE_BOTTOM, FACE_GLASS = 0, 1, 2, 3
# coarse levels: object-grid cells per block side, ground-raster cells per block side
BLOCK_OBJ, BLOCK_GROUND = 8, 16
# per-primitive shading rules
SHADE_PLAIN, SHADE_BUILDING, SHADE_CANOPY, SHADE_VEHICLE = 0, 1, 2, 3


@njit(cache=True, fastmath=_FM, inline="always")
def _hash01(ix, iy, seed):
    """A hash of two integers to [0, 1)."""
    h = (ix * 374761393 + iy * 668265263 + seed * 2246822519) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=True, fastmath=_FM)
def _vnoise(x, y, seed):
    """Smooth value noise in [-1, 1] with unit feature size."""
    fx0 = math.floor(x)
    fy0 = math.floor(y)
    ix = np.int64(fx0)
    iy = np.int64(fy0)
    fx = x - fx0
    fy = y - fy0
    sx = fx * fx * (3.0 - 2.0 * fx)
    sy = fy * fy * (3.0 - 2.0 * fy)
    a = _hash01(ix, iy, seed)
    b = _hash01(ix + 1, iy, seed)
    c = _hash01(ix, iy + 1, seed)
    d = _hash01(ix + 1, iy + 1, seed)
    return 2.0 * ((a + (b - a) * sx) * (1.0 - sy) + (c + (d - c) * sx) * sy) - 1.0


@njit(cache=True, fastmath=_FM)
def ground_tone(x, y, cls, noise_amp, seed, gmeta, stripe):
    """Brightness factor of the ground at (x, y) for surface class ``cls``: multi-scale noise around 1, and the
    rows of crop fields (``noise_amp[cls, 1]``) along the direction stored in the coarse ``stripe`` raster."""
    a = noise_amp[cls, 0]
    n = 0.45 * _vnoise(x * 0.05, y * 0.05, seed + 11) + 0.3 * _vnoise(x * 0.5, y * 0.5, seed + 13)
    n += 0.25 * (2.0 * _hash01(np.int64(math.floor(x * 10.0)), np.int64(math.floor(y * 10.0)), seed + 17) - 1.0)
    tone = 1.0 + a * n
    b = noise_amp[cls, 1]
    if b > 0.0:
        sres = gmeta[6]
        ix = np.int64(math.floor((x - gmeta[0]) / sres))
        iy = np.int64(math.floor((y - gmeta[1]) / sres))
        if ix >= 0 and iy >= 0 and ix < np.int64(gmeta[7]) and iy < np.int64(gmeta[8]):
            code = stripe[iy, ix]
            if code < 255:
                ang = code * (math.pi / 255.0)
                u = (x * math.cos(ang) + y * math.sin(ang)) * (2.0 * math.pi / 2.4)
                tone += b * math.sin(u) * (0.7 + 0.3 * _vnoise(x * 0.1, y * 0.1, seed + 23))
    return tone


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


@njit(cache=True, fastmath=_FM)
def _ground_hit(ox, oy, oz, dx, dy, dz, tmax, gmeta, gcls, raised, cls_height):
    """First hit of the ground (heights per class, vertical faces between cells) within (0, tmax).

    Returns (t, cls, normal axis code): code 0 up, 1 -x face, 2 +x face, 3 -y face, 4 +y face.
    """
    x0 = gmeta[0]
    y0 = gmeta[1]
    res = gmeta[2]
    w = np.int64(gmeta[3])
    h = np.int64(gmeta[4])
    hmax = gmeta[5]
    # the part of the ray inside the height band [0, hmax] of the ground: [ta, tb]
    if dz < -1e-12:
        t_zero = -oz / dz
        if t_zero <= 0.0:
            return FAR, 0, 0
        ta = (hmax - oz) / dz if oz > hmax else 0.0
        tb = min(t_zero, tmax)
    elif dz > 1e-12:
        if oz >= hmax or oz < 0.0:
            return FAR, 0, 0
        t_zero = FAR
        ta = 0.0
        tb = min((hmax - oz) / dz, tmax)
    else:
        if oz >= hmax or oz < 0.0:
            return FAR, 0, 0
        t_zero = FAR
        ta = 0.0
        tb = tmax
    if ta >= tb:
        return FAR, 0, 0
    sx = ox + ta * dx
    sy = oy + ta * dy
    ix = np.int64(math.floor((sx - x0) / res))
    iy = np.int64(math.floor((sy - y0) / res))
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    if abs(dx) > 1e-12:
        tmx = (x0 + (ix + (1 if dx > 0 else 0)) * res - ox) / dx
        tdx = res / abs(dx)
    else:
        tmx = FAR
        tdx = FAR
    if abs(dy) > 1e-12:
        tmy = (y0 + (iy + (1 if dy > 0 else 0)) * res - oy) / dy
        tdy = res / abs(dy)
    else:
        tmy = FAR
        tdy = FAR
    t_in = ta
    code = 0
    first = True
    bres = res * BLOCK_GROUND
    while True:
        if ix < 0 or iy < 0 or ix >= w or iy >= h:
            # outside the raster the ground is flat grass at z = 0
            if t_zero <= tmax:
                return t_zero, 0, 0
            return FAR, 0, 0
        bx = ix // BLOCK_GROUND
        by = iy // BLOCK_GROUND
        if raised[by, bx] == 0:
            # a block without raised cells: the ray meets it only at z = 0; else jump to the block's exit
            tbx = FAR
            cx = 0
            if dx > 1e-12:
                tbx = (x0 + (bx + 1) * bres - ox) / dx
                cx = 1
            elif dx < -1e-12:
                tbx = (x0 + bx * bres - ox) / dx
                cx = 2
            tby = FAR
            cy = 0
            if dy > 1e-12:
                tby = (y0 + (by + 1) * bres - oy) / dy
                cy = 3
            elif dy < -1e-12:
                tby = (y0 + by * bres - oy) / dy
                cy = 4
            t_bx = min(tbx, tby)
            if t_zero <= t_bx:
                if t_zero > tmax:
                    return FAR, 0, 0
                jx = min(max(np.int64(math.floor((ox + t_zero * dx - x0) / res)), bx * BLOCK_GROUND), w - 1)
                jy = min(max(np.int64(math.floor((oy + t_zero * dy - y0) / res)), by * BLOCK_GROUND), h - 1)
                return t_zero, gcls[jy, jx], 0
            if t_bx > tb:
                return FAR, 0, 0
            code = cx if tbx <= tby else cy
            t_in = t_bx
            first = False
            tj = t_bx + 1e-7
            ix = np.int64(math.floor((ox + tj * dx - x0) / res))
            iy = np.int64(math.floor((oy + tj * dy - y0) / res))
            if abs(dx) > 1e-12:
                tmx = (x0 + (ix + (1 if dx > 0 else 0)) * res - ox) / dx
            if abs(dy) > 1e-12:
                tmy = (y0 + (iy + (1 if dy > 0 else 0)) * res - oy) / dy
            continue
        c = gcls[iy, ix]
        hc = cls_height[c]
        z_in = oz + dz * t_in
        if z_in <= hc and not first:
            return t_in, c, code
        t_top = (hc - oz) / dz if dz < -1e-12 else FAR
        t_out = min(tmx, tmy)
        if t_top <= t_out:
            if t_top > tmax:
                return FAR, 0, 0
            return max(t_top, t_in), c, 0
        if t_out > tb:
            return FAR, 0, 0
        first = False
        t_in = t_out
        if tmx < tmy:
            ix += step_x
            tmx += tdx
            code = 1 if dx > 0 else 2
        else:
            iy += step_y
            tmy += tdy
            code = 3 if dy > 0 else 4


@njit(cache=True, fastmath=_FM)
def marking_at(x, y, mk_meta, mk_start, mk_items, mk_seg):
    """Whether (x, y) lies on a lane marking: within half a width of one of the marking segments listed in its
    cell of the marking grid (butt ends), so marking edges are exact at any distance."""
    ix = np.int64(math.floor((x - mk_meta[0]) / mk_meta[2]))
    iy = np.int64(math.floor((y - mk_meta[1]) / mk_meta[2]))
    nx = np.int64(mk_meta[3])
    if ix < 0 or iy < 0 or ix >= nx or iy >= np.int64(mk_meta[4]):
        return False
    c = iy * nx + ix
    for k in range(mk_start[c], mk_start[c + 1]):
        q = mk_items[k]
        ax = mk_seg[q, 0]
        ay = mk_seg[q, 1]
        ux = mk_seg[q, 2] - ax
        uy = mk_seg[q, 3] - ay
        ll = ux * ux + uy * uy
        px = x - ax
        py = y - ay
        t = (px * ux + py * uy) / ll if ll > 0.0 else 0.0
        if t < 0.0 or t > 1.0:
            continue
        ex = px - t * ux
        ey = py - t * uy
        hw = mk_seg[q, 4]
        if ex * ex + ey * ey <= hw * hw:
            return True
    return False


@njit(cache=True, fastmath=_FM, parallel=True)
def cast_rays(
    origins,
    dirs,
    max_range,
    gmeta,
    gcls,
    raised,
    stripe,
    cls_height,
    cls_rgb,
    cls_material,
    cls_reflect,
    cls_noise,
    grid_meta,
    cell_start,
    cell_items,
    cell_ztop,
    coarse_ztop,
    kind,
    geo,
    planes,
    plane_kind,
    plane_aux,
    prim_shade,
    prim_material,
    prim_rgb,
    prim_rgb2,
    prim_aux,
    dyn_geo,
    dyn_planes,
    dyn_plane_kind,
    dyn_rgb,
    dyn_rgb2,
    material_table,
    seed,
    mk_meta,
    mk_start,
    mk_items,
    mk_seg,
    out_t,
    out_p,
    out_n,
    out_rgb,
    out_mat,
    out_refl,
):
    """Casts every ray; writes nearest hits into the ``out_*`` arrays (``out_t = inf`` for none).

    ``origins`` is (N, 3), or (1, 3) for one origin shared by all N rays of ``dirs``.

    ``material_table`` rows: (window material, roof material, glass albedo r, g, b, window reflectance,
    vehicle glass material, vehicle glass reflectance) and per-material reflectance in ``cls_reflect`` for ground.
    """
    n = dirs.shape[0]
    one_origin = 1 if origins.shape[0] == 1 else 0
    n_dyn = dyn_geo.shape[0]
    for r in prange(n):
        ro = np.int64(0) if one_origin == 1 else np.int64(r)
        ox = origins[ro, 0]
        oy = origins[ro, 1]
        oz = origins[ro, 2]
        dx = dirs[r, 0]
        dy = dirs[r, 1]
        dz = dirs[r, 2]
        tmax = max_range
        best_t = FAR
        best_p = -1
        best_f = -1
        best_dyn = False
        # moving vehicles (few): bounding-sphere reject, then polytope
        for v in range(n_dyn):
            cx = dyn_geo[v, 2] - ox
            cy = dyn_geo[v, 3] - oy
            cz = dyn_geo[v, 4] - oz
            rad = dyn_geo[v, 5]
            tc = cx * dx + cy * dy + cz * dz
            d2 = cx * cx + cy * cy + cz * cz - tc * tc
            if d2 > rad * rad or tc + rad < 0.0 or tc - rad > min(tmax, best_t):
                continue
            t, f = _hit_poly(ox, oy, oz, dx, dy, dz, dyn_planes, np.int64(dyn_geo[v, 0]), np.int64(dyn_geo[v, 1]), tmax)
            if t < best_t:
                best_t = t
                best_p = v
                best_f = f
                best_dyn = True
        lim = min(tmax, best_t)
        t, p, f = _objects_nearest(
            ox, oy, oz, dx, dy, dz, lim, grid_meta, cell_start, cell_items, cell_ztop, coarse_ztop, kind, geo, planes
        )
        if t < best_t:
            best_t = t
            best_p = p
            best_f = f
            best_dyn = False
        lim = min(tmax, best_t)
        tg, gc, code = _ground_hit(ox, oy, oz, dx, dy, dz, lim, gmeta, gcls, raised, cls_height)
        if tg < FAR and tg <= lim:
            hx = ox + tg * dx
            hy = oy + tg * dy
            hz = oz + tg * dz
            if cls_height[gc] == 0.0 and marking_at(hx, hy, mk_meta, mk_start, mk_items, mk_seg):
                gc = np.int64(mk_meta[5])
            out_t[r] = tg
            out_p[r, 0] = hx
            out_p[r, 1] = hy
            out_p[r, 2] = hz
            nx_ = 0.0
            ny_ = 0.0
            nz_ = 0.0
            if code == 0:
                nz_ = 1.0
            elif code == 1:
                nx_ = -1.0
            elif code == 2:
                nx_ = 1.0
            elif code == 3:
                ny_ = -1.0
            else:
                ny_ = 1.0
            out_n[r, 0] = nx_
            out_n[r, 1] = ny_
            out_n[r, 2] = nz_
            tone = ground_tone(hx, hy, gc, cls_noise, seed, gmeta, stripe)
            for ch in range(3):
                out_rgb[r, ch] = min(max(cls_rgb[gc, ch] * tone, 0.0), 1.0)
            out_mat[r] = cls_material[gc]
            out_refl[r] = min(max(cls_reflect[gc] * (0.85 + 0.15 * tone), 0.0), 1.0)
            continue
        if best_p < 0:
            out_t[r] = np.inf
            for ch in range(3):
                out_p[r, ch] = np.inf
                out_n[r, ch] = 0.0
                out_rgb[r, ch] = 0.0
            out_mat[r] = 0
            out_refl[r] = 0.0
            continue
        hx = ox + best_t * dx
        hy = oy + best_t * dy
        hz = oz + best_t * dz
        out_t[r] = best_t
        out_p[r, 0] = hx
        out_p[r, 1] = hy
        out_p[r, 2] = hz
        if best_dyn:
            out_n[r, 0] = dyn_planes[best_f, 0]
            out_n[r, 1] = dyn_planes[best_f, 1]
            out_n[r, 2] = dyn_planes[best_f, 2]
            if dyn_plane_kind[best_f] == FACE_GLASS:
                for ch in range(3):
                    out_rgb[r, ch] = dyn_rgb2[best_p, ch]
                out_mat[r] = np.uint8(material_table[6])
                out_refl[r] = material_table[7]
            else:
                for ch in range(3):
                    out_rgb[r, ch] = dyn_rgb[best_p, ch]
                out_mat[r] = np.uint8(material_table[8])
                out_refl[r] = material_table[9]
            continue
        k = kind[best_p]
        shade = prim_shade[best_p]
        mat = prim_material[best_p]
        refl = prim_aux[best_p, 5]
        cr = prim_rgb[best_p, 0]
        cg = prim_rgb[best_p, 1]
        cb = prim_rgb[best_p, 2]
        if k == KIND_POLY:
            nx_ = planes[best_f, 0]
            ny_ = planes[best_f, 1]
            nz_ = planes[best_f, 2]
            pk = plane_kind[best_f]
            if shade == SHADE_BUILDING:
                if pk == FACE_TOP:
                    cr = prim_rgb2[best_p, 0]
                    cg = prim_rgb2[best_p, 1]
                    cb = prim_rgb2[best_p, 2]
                    mat = np.uint8(material_table[1])
                    tone = 1.0 + 0.08 * _vnoise(hx * 2.0, hy * 2.0, seed + 5)
                    cr *= tone
                    cg *= tone
                    cb *= tone
                elif pk == FACE_SIDE:
                    # facade windows: columns along the wall, rows per storey
                    u = -ny_ * hx + nx_ * hy - plane_aux[best_f, 0]
                    wall_len = plane_aux[best_f, 1]
                    floor_h = prim_aux[best_p, 0]
                    win_w = prim_aux[best_p, 1]
                    win_h = prim_aux[best_p, 2]
                    spacing = prim_aux[best_p, 3]
                    top = prim_aux[best_p, 4]
                    n_col = math.floor((wall_len - 1.0) / spacing)
                    if n_col >= 1.0:
                        margin = 0.5 * (wall_len - n_col * spacing)
                        uu = u - margin
                        col = math.floor(uu / spacing)
                        fu = uu - col * spacing
                        storey = math.floor(hz / floor_h)
                        fz = hz - storey * floor_h
                        shop = prim_aux[best_p, 6] > 0.5 and storey == 0
                        ww = spacing - 0.5 if shop else win_w
                        z_lo = 0.3 if shop else 0.9
                        z_hi = floor_h - 0.4 if shop else 0.9 + win_h
                        if (
                            col >= 0
                            and col < n_col
                            and abs(fu - 0.5 * spacing) <= 0.5 * ww
                            and fz >= z_lo
                            and fz <= z_hi
                            and hz < top - 0.6
                        ):
                            cr = material_table[2]
                            cg = material_table[3]
                            cb = material_table[4]
                            mat = np.uint8(material_table[0])
                            refl = material_table[5]
                            # some windows are lit or have curtains
                            hsh = _hash01(np.int64(col), np.int64(storey), seed + np.int64(best_f))
                            if hsh > 0.8:
                                cr *= 1.8
                                cg *= 1.7
                                cb *= 1.4
            elif shade == SHADE_VEHICLE and pk == FACE_GLASS:
                cr = prim_rgb2[best_p, 0]
                cg = prim_rgb2[best_p, 1]
                cb = prim_rgb2[best_p, 2]
                mat = np.uint8(material_table[6])
                refl = material_table[7]
        elif k == KIND_CYL:
            if best_f == 1:
                nx_ = 0.0
                ny_ = 0.0
                nz_ = 1.0
            else:
                nx_ = hx - geo[best_p, 0]
                ny_ = hy - geo[best_p, 1]
                nn = math.sqrt(nx_ * nx_ + ny_ * ny_) + 1e-12
                nx_ /= nn
                ny_ /= nn
                nz_ = 0.0
        else:
            s = geo[best_p, 3] / geo[best_p, 4]
            nx_ = hx - geo[best_p, 0]
            ny_ = hy - geo[best_p, 1]
            nz_ = (hz - geo[best_p, 2]) * s * s
            nn = math.sqrt(nx_ * nx_ + ny_ * ny_ + nz_ * nz_) + 1e-12
            nx_ /= nn
            ny_ /= nn
            nz_ /= nn
        if shade == SHADE_CANOPY or shade == SHADE_PLAIN:
            tone = 1.0 + prim_aux[best_p, 7] * (
                0.6 * _vnoise(hx * 1.7 + hz, hy * 1.7 - hz, seed + 3) + 0.4 * _vnoise(hx * 6.0, hy * 6.0 + hz, seed)
            )
            cr *= tone
            cg *= tone
            cb *= tone
        out_n[r, 0] = nx_
        out_n[r, 1] = ny_
        out_n[r, 2] = nz_
        out_rgb[r, 0] = min(max(cr, 0.0), 1.0)
        out_rgb[r, 1] = min(max(cg, 0.0), 1.0)
        out_rgb[r, 2] = min(max(cb, 0.0), 1.0)
        out_mat[r] = mat
        out_refl[r] = min(max(refl, 0.0), 1.0)


@njit(cache=True, fastmath=_FM, parallel=True)
def ground_lookup(
    xy,
    gmeta,
    gcls,
    stripe,
    cls_height,
    cls_rgb,
    cls_noise,
    seed,
    mk_meta,
    mk_start,
    mk_items,
    mk_seg,
    out_cls,
    out_h,
    out_rgb,
):
    """Ground class (markings included), height and albedo at points xy (N, 2) (outside the raster: grass at
    z = 0)."""
    x0 = gmeta[0]
    y0 = gmeta[1]
    res = gmeta[2]
    w = np.int64(gmeta[3])
    h = np.int64(gmeta[4])
    for r in prange(xy.shape[0]):
        x = xy[r, 0]
        y = xy[r, 1]
        ix = np.int64(math.floor((x - x0) / res))
        iy = np.int64(math.floor((y - y0) / res))
        c = 0
        if ix >= 0 and iy >= 0 and ix < w and iy < h:
            c = gcls[iy, ix]
        if cls_height[c] == 0.0 and marking_at(x, y, mk_meta, mk_start, mk_items, mk_seg):
            c = np.int64(mk_meta[5])
        out_cls[r] = c
        out_h[r] = cls_height[c]
        tone = ground_tone(x, y, c, cls_noise, seed, gmeta, stripe)
        for ch in range(3):
            out_rgb[r, ch] = min(max(cls_rgb[c, ch] * tone, 0.0), 1.0)


@njit(cache=True, parallel=True)
def raised_blocks(gcls, cls_raised, block):
    """(ceil(H / block), ceil(W / block)) uint8: 1 where a block of the ground raster has a raised cell."""
    h, w = gcls.shape
    hb = (h + block - 1) // block
    wb = (w + block - 1) // block
    out = np.zeros((hb, wb), np.uint8)
    for by in prange(hb):
        for y in range(by * block, min((by + 1) * block, h)):
            for x in range(w):
                if cls_raised[gcls[y, x]]:
                    out[by, x // block] = 1
    return out
