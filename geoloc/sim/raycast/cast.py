""":func:`cast_rays`, the kernel behind ``World.raycast``: each ray's nearest hit among the moving vehicles, the
objects and the ground, and its normal, colour (facade windows, glass, texture), material and reflectance."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from geoloc.sim.raycast.constants import (
    _FM,
    FACE_GLASS,
    FACE_SIDE,
    FACE_TOP,
    FAR,
    KIND_CYL,
    KIND_POLY,
    SHADE_BUILDING,
    SHADE_CANOPY,
    SHADE_PLAIN,
    SHADE_VEHICLE,
)
from geoloc.sim.raycast.ground import _ground_hit, _hash01, _vnoise, ground_tone, marking_at
from geoloc.sim.raycast.objects import _hit_poly, _objects_nearest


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
