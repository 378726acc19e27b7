"""Ground kernels: procedural texture noise (objects are shaded with it too), the ray walk through the ground
raster's height band, lane markings as exact segments, point lookups and the map of raised blocks."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from geoloc.sim.raycast.constants import _FM, BLOCK_GROUND, FAR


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
