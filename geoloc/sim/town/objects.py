"""What the town generator places beside the roads: buildings (with roof structures), parking lots and kerbside
slots, trees, hedges, street lights and crop fields with hedgerows, and the palettes they are coloured from."""

from __future__ import annotations

import math

import numpy as np

from geoloc.sim.town.config import TownConfig
from geoloc.sim.town.geometry import _Occupancy, _point_at, _rect_corners, polyline_lengths_m
from geoloc.sim.town.model import (
    LAYER_FIELD,
    LAYER_MARKING,
    LAYER_SIDEWALK,
    Building,
    GroundClass,
    GroundFeature,
    Hedge,
    RoadGraph,
    Tree,
)
from geoloc.sim.town.roads import node_radius_m

# ------------------------------------------------------------------ palettes (linear RGB in [0, 1])

_WALL_RGB = np.array(
    [
        [0.85, 0.82, 0.76],
        [0.80, 0.76, 0.66],
        [0.88, 0.86, 0.82],
        [0.75, 0.72, 0.70],
        [0.78, 0.66, 0.52],
        [0.62, 0.36, 0.28],
        [0.70, 0.74, 0.76],
        [0.86, 0.80, 0.62],
        [0.55, 0.55, 0.56],
    ]
)
_ROOF_GABLED_RGB = np.array(
    [[0.55, 0.22, 0.14], [0.45, 0.20, 0.15], [0.25, 0.24, 0.25], [0.62, 0.32, 0.20], [0.35, 0.22, 0.18]]
)
_ROOF_FLAT_RGB = np.array(
    [[0.42, 0.42, 0.41], [0.55, 0.54, 0.52], [0.30, 0.30, 0.31], [0.35, 0.42, 0.26], [0.62, 0.60, 0.57]]
)
_CANOPY_RGB = np.array([[0.16, 0.30, 0.10], [0.20, 0.34, 0.12], [0.13, 0.25, 0.10], [0.22, 0.33, 0.15]])
_FIELD_CLASSES = (GroundClass.FIELD_WHEAT, GroundClass.FIELD_SOIL, GroundClass.FIELD_GREEN, GroundClass.FIELD_RAPESEED)

# ------------------------------------------------------------------ placement


def _make_fields(
    cfg: TownConfig, rng: np.random.Generator, bounds, occ_field: _Occupancy
) -> tuple[list[GroundFeature], list[Hedge]]:
    """A patchwork of crop parcels over the whole area (roads, verges and yards are drawn over it), with
    hedgerows along some parcel edges."""
    out: list[GroundFeature] = []
    hedges: list[Hedge] = []
    x0, y0, x1, y1 = bounds[0] - 40, bounds[1] - 40, bounds[2] + 40, bounds[3] + 40
    y = y0
    while y < y1:
        h = rng.uniform(cfg.field_size_min_m, cfg.field_size_max_m)
        x = x0
        while x < x1:
            w = rng.uniform(cfg.field_size_min_m, cfg.field_size_max_m)
            if rng.random() < cfg.field_fraction:
                cls = _FIELD_CLASSES[int(rng.integers(len(_FIELD_CLASSES)))]
                poly = np.array([[x + 1, y + 1], [x + w - 1, y + 1], [x + w - 1, y + h - 1], [x + 1, y + h - 1]])
                rows = (0.0 if w > h else 0.5 * math.pi) + rng.normal(0.0, 0.05)
                out.append(GroundFeature(cls, poly, 0.0, LAYER_FIELD, stripe_angle_rad=float(rows)))
                occ_field.fill(poly)
            if rng.random() < cfg.hedge_prob:
                hedges.append(_hedge(rng, np.array([[x, y], [x + w, y]]), hedgerow=True))
            x += w
        y += h
    return out, hedges


def _place_along_roads(cfg, rng, roads: RoadGraph, occ_build: _Occupancy, occ_road: _Occupancy):
    """Plots along both sides of every road: buildings (with hedges, garden trees, second rows) or parking lots;
    street trees and kerbside parking slots. Returns (buildings, hedges, trees, lot features, slots)."""
    buildings: list[Building] = []
    hedges: list[Hedge] = []
    trees: list[Tree] = []
    lots: list[GroundFeature] = []
    slots: list[tuple[np.ndarray, float, bool]] = []
    node_r = node_radius_m(roads)
    for e in roads.edges:
        c = e.centreline_m
        s_all = polyline_lengths_m(c)
        L = s_all[-1]
        s_lo, s_hi = node_r[e.i] + 4.0, L - node_r[e.j] - 4.0
        kerb = 0.5 * e.width_m + cfg.curb_width_m
        # kerbside parking slots
        if e.parking_width_m > 0:
            for side in (-1.0, 1.0):
                for s in np.arange(s_lo + 3.0, s_hi - 3.0, 6.0):
                    p, t = _point_at(c, s_all, s)
                    nrm = np.array([-t[1], t[0]])
                    xy = p + side * (0.5 * e.width_m - 0.5 * e.parking_width_m) * nrm
                    yaw = math.atan2(t[1], t[0]) + (0.0 if side < 0 else math.pi)
                    slots.append((xy, yaw, False))
        for side in (-1.0, 1.0):
            # street trees in the sidewalk
            if e.sidewalk_width_m > 1.5 and cfg.street_tree_spacing_m > 0 and rng.random() < cfg.street_tree_prob:
                for s in np.arange(s_lo + 2.0, s_hi - 2.0, cfg.street_tree_spacing_m):
                    p, t = _point_at(c, s_all, s + rng.uniform(-1.0, 1.0))
                    xy = p + side * (kerb + 0.9) * np.array([-t[1], t[0]])
                    if occ_road.point_free(xy):
                        trees.append(_tree(rng, xy, street=True))
            s = node_r[e.i] + 1.0 + rng.uniform(0.0, cfg.building_gap_max_m)
            s_end = L - node_r[e.j] - 1.0
            while s < s_end:
                front = rng.uniform(cfg.building_frontage_min_m, cfg.building_frontage_max_m)
                gap = rng.uniform(cfg.building_gap_min_m, cfg.building_gap_max_m)
                s_mid = s + 0.5 * front
                if s + front > s_end:
                    break
                p, t = _point_at(c, s_all, s_mid)
                nrm = side * np.array([-t[1], t[0]])
                yaw = math.atan2(t[1], t[0])
                base = kerb + e.sidewalk_width_m
                setback = rng.uniform(cfg.building_setback_min_m, cfg.building_setback_max_m)
                if rng.random() < cfg.parking_lot_prob:
                    depth = rng.uniform(22.0, 34.0)
                    lot_front = front + gap
                    center = p + nrm * (base + 1.0 + depth / 2) + t * 0.5 * gap
                    poly = _rect_corners(center, np.array([lot_front, depth]), yaw)
                    if occ_build.free(poly):
                        occ_build.fill(poly)
                        lots += _parking_lot(center, lot_front, depth, yaw, nrm, slots)
                    s += front + gap
                    continue
                if rng.random() < cfg.building_fill_prob:
                    depth = rng.uniform(cfg.building_depth_min_m, cfg.building_depth_max_m)
                    # where the full footprint collides (corners, curves), try smaller ones
                    for shrink in (1.0, 0.8, 0.6):
                        size = np.array([front * shrink, max(depth * shrink, cfg.building_depth_min_m * 0.6)])
                        center = p + nrm * (base + setback + size[1] / 2)
                        if occ_build.free(_rect_corners(center, size - 0.4, yaw)):
                            break
                    else:
                        s += front + gap
                        continue
                    b = _building(cfg, rng, center, size, yaw)
                    depth = size[1]
                    occ_build.fill(b.footprint_m())
                    buildings.append(b)
                    if setback > 5.5 and rng.random() < cfg.driveway_prob:
                        # a paved driveway from the sidewalk to the house, beside it a parking slot
                        along = rng.choice([-1.0, 1.0]) * (0.5 * size[0] - 2.0)
                        mid = p + t * along + nrm * (base + 0.5 * setback)
                        drive = _rect_corners(mid, np.array([setback, 3.0]), yaw + 0.5 * math.pi)
                        lots.append(GroundFeature(GroundClass.PAVING, drive, 0.0, LAYER_SIDEWALK))
                        slots.append((mid, math.atan2(nrm[1], nrm[0]), True))
                    elif setback > 2.5 and rng.random() < cfg.hedge_prob:
                        hp = p + nrm * (base + 0.8)
                        a, bb = hp - t * 0.5 * (front + gap - 1.0), hp + t * 0.5 * (front + gap - 1.0)
                        hedge_line = np.stack([a, bb])
                        if occ_road.free(_rect_corners(hp, np.array([front + gap, 1.0]), yaw)):
                            hedges.append(_hedge(rng, hedge_line))
                    if rng.random() < cfg.garden_tree_prob:
                        txy = center + nrm * (depth / 2 + rng.uniform(3.0, 7.0)) + t * rng.uniform(-3, 3)
                        if occ_build.point_free(txy):
                            trees.append(_tree(rng, txy, street=False))
                    if rng.random() < cfg.second_row_prob:
                        d2 = rng.uniform(cfg.building_depth_min_m, cfg.building_depth_max_m)
                        c2 = center + nrm * (depth / 2 + rng.uniform(6.0, 12.0) + d2 / 2)
                        b2 = _building(cfg, rng, c2, np.array([front * rng.uniform(0.6, 1.0), d2]), yaw)
                        if occ_build.free(_rect_corners(c2, b2.size_m + 1.0, yaw)):
                            occ_build.fill(b2.footprint_m())
                            buildings.append(b2)
                s += front + gap
    return buildings, hedges, trees, lots, slots


def _parking_lot(center, front, depth, yaw, nrm, slots) -> list[GroundFeature]:
    """A parking lot facing the road (``nrm`` points away from it): asphalt and two rows of stalls (appended to
    ``slots``)."""
    poly = _rect_corners(center, np.array([front, depth]), yaw)
    out = [GroundFeature(GroundClass.PARKING, poly, 0.0, LAYER_SIDEWALK)]
    t = np.array([math.cos(yaw), math.sin(yaw)])
    stall_w, stall_d = 2.5, 5.0
    n_stall = int((front - 2.0) // stall_w)
    xs = (np.arange(n_stall + 1) - n_stall / 2) * stall_w
    for row_off in (-0.5 * depth + 0.5 + stall_d / 2, 0.5 * depth - 0.5 - stall_d / 2):
        rc = center + nrm * row_off
        for x in xs:
            a = rc + t * x - nrm * stall_d / 2
            out.append(GroundFeature(GroundClass.MARKING, np.stack([a, a + nrm * stall_d]), 0.12, LAYER_MARKING))
        for x in xs[:-1] + stall_w / 2:
            slots.append((rc + t * x, math.atan2(nrm[1], nrm[0]), True))
    return out


def _building(cfg: TownConfig, rng: np.random.Generator, center, size, yaw) -> Building:
    """A building on a footprint: height, roof shape and rise, colours and window pattern drawn from the style."""
    lo, hi = cfg.building_height_min_m, cfg.building_height_max_m
    gabled = rng.random() < cfg.gabled_prob and size[1] < 16.0
    total = lo + (hi - lo) * float(rng.beta(1.6, 2.6))
    if gabled:
        rise = min(0.45 * size[1], max(total - 3.0, 1.5)) * float(rng.uniform(0.6, 1.0))
        eave = max(total - rise, 2.8)
        total = eave + rise
    else:
        eave = total
    floor_h = cfg.floor_height_m * float(rng.uniform(0.95, 1.1))
    roof_pal = _ROOF_GABLED_RGB if gabled else _ROOF_FLAT_RGB
    wall = _WALL_RGB[int(rng.integers(len(_WALL_RGB)))] * rng.uniform(0.9, 1.05, 3)
    roof = roof_pal[int(rng.integers(len(roof_pal)))] * rng.uniform(0.85, 1.1)
    return Building(
        center_m=np.asarray(center, np.float64),
        size_m=np.asarray(size, np.float64),
        yaw_rad=float(yaw),
        eave_height_m=float(eave),
        height_m=float(total),
        roof="gabled" if gabled else "flat",
        wall_rgb=np.clip(wall, 0, 1),
        roof_rgb=np.clip(roof, 0, 1),
        floor_height_m=floor_h,
        window_w_m=float(rng.uniform(0.9, 1.6)),
        window_h_m=float(rng.uniform(1.1, 1.6)),
        window_spacing_m=float(rng.uniform(2.6, 3.8)),
        shopfront=bool(cfg.style == "urban" and total > 9 and rng.random() < 0.5),
        roof_boxes_m=_roof_boxes(rng, size, eave, total, gabled),
    )


def _roof_boxes(rng: np.random.Generator, size: np.ndarray, eave_m: float, top_m: float, gabled: bool) -> np.ndarray:
    """Roof structures (see :class:`Building`): chimneys on gabled roofs, plant rooms and vents on flat ones."""
    hl, hw = 0.5 * size[0], 0.5 * size[1]
    out = []
    if gabled:
        if rng.random() < 0.6:
            v = rng.uniform(0.2, 0.6) * hw * rng.choice([-1.0, 1.0])
            roof_z = top_m - (top_m - eave_m) * abs(v) / hw
            out.append([rng.uniform(-0.7, 0.7) * hl, v, 0.6, 0.6, eave_m, roof_z + 1.0])
    else:
        for _ in range(min(int(rng.poisson(size[0] * size[1] / 150.0)), 5)):
            ln, wd = rng.uniform(1.0, 4.0), rng.uniform(1.0, 3.0)
            if ln > 2 * hl - 3.0 or wd > 2 * hw - 3.0:
                continue
            u = rng.uniform(-hl + 1.5 + ln / 2, hl - 1.5 - ln / 2)
            v = rng.uniform(-hw + 1.5 + wd / 2, hw - 1.5 - wd / 2)
            out.append([u, v, ln, wd, top_m, top_m + rng.uniform(0.6, 2.8)])
    return np.array(out, np.float64).reshape(-1, 6)


def _tree(rng: np.random.Generator, xy, street: bool) -> Tree:
    """A tree at xy: street trees are deciduous with a high crown; others vary more and may be conifers."""
    conifer = (not street) and rng.random() < 0.2
    r = float(rng.uniform(1.8, 3.5) if street else rng.uniform(1.5, 5.0))
    if conifer:
        r *= 0.6
    bottom = float(rng.uniform(2.0, 3.5) if street else rng.uniform(0.8, 3.0))
    top = bottom + 2.0 * r * float(rng.uniform(0.9, 1.3) if not conifer else rng.uniform(2.0, 3.0))
    rgb = _CANOPY_RGB[int(rng.integers(len(_CANOPY_RGB)))] * rng.uniform(0.85, 1.15, 3)
    return Tree(
        xy_m=np.asarray(xy, np.float64),
        trunk_radius_m=float(np.clip(0.06 * r + rng.uniform(0.0, 0.12), 0.1, 0.45)),
        canopy_radius_m=r,
        canopy_bottom_m=bottom,
        canopy_top_m=top,
        canopy_rgb=np.clip(rgb * (0.7 if conifer else 1.0), 0, 1),
        conifer=bool(conifer),
    )


def _hedge(rng: np.random.Generator, line: np.ndarray, hedgerow: bool = False) -> Hedge:
    rgb = np.array([0.14, 0.27, 0.10]) * rng.uniform(0.85, 1.15, 3)
    if hedgerow:  # field boundaries: wide, tall, ragged
        return Hedge(line, float(rng.uniform(1.5, 3.0)), float(rng.uniform(1.8, 3.5)), np.clip(rgb * 0.9, 0, 1))
    return Hedge(line, float(rng.uniform(0.6, 1.1)), float(rng.uniform(1.0, 1.9)), np.clip(rgb, 0, 1))


def _street_lights(
    cfg: TownConfig, rng: np.random.Generator, roads: RoadGraph, occ_road: _Occupancy, trees
) -> np.ndarray:
    """Street light poles in the sidewalks, alternating sides, clear of carriageways and tree trunks."""
    if cfg.street_light_spacing_m <= 0:
        return np.zeros((0, 4))
    node_r = node_radius_m(roads)
    trunks = np.array([t.xy_m for t in trees]).reshape(-1, 2)
    out = []
    for e in roads.edges:
        if e.sidewalk_width_m < 1.0:
            continue
        c = e.centreline_m
        s_all = polyline_lengths_m(c)
        side = rng.choice([-1.0, 1.0])
        for s in np.arange(node_r[e.i] + 3.0, s_all[-1] - node_r[e.j] - 3.0, cfg.street_light_spacing_m):
            p, t = _point_at(c, s_all, s)
            xy = p + side * (0.5 * e.width_m + cfg.curb_width_m + 0.4) * np.array([-t[1], t[0]])
            side = -side
            if occ_road.point_free(xy) and (len(trunks) == 0 or np.min(np.hypot(*(trunks - xy).T)) > 1.5):
                out.append([xy[0], xy[1], rng.uniform(0.07, 0.12), rng.uniform(6.0, 9.0)])
    return np.array(out, np.float64).reshape(-1, 4)


def _hedge_box(h: Hedge) -> np.ndarray:
    a, b = h.points_m[0], h.points_m[-1]
    d = b - a
    return _rect_corners(0.5 * (a + b), np.array([np.hypot(*d), h.width_m]), math.atan2(d[1], d[0]))


def _park_trees(cfg, rng, bounds, occ_build: _Occupancy, occ_field: _Occupancy) -> list[Tree]:
    """Trees in clumps on free ground (not on buildings, roads or crop fields)."""
    area_ha = (bounds[2] - bounds[0]) * (bounds[3] - bounds[1]) / 1e4
    n = int(rng.poisson(cfg.park_tree_density_per_ha * area_ha))
    out = []
    # trees grow in clumps: pick cluster centres, scatter around them
    centres = rng.uniform([bounds[0], bounds[1]], [bounds[2], bounds[3]], size=(max(n // 6, 1), 2))
    for _ in range(n):
        c = centres[int(rng.integers(len(centres)))]
        xy = c + rng.normal(0.0, 12.0, 2)
        if occ_build.point_free(xy) and occ_field.point_free(xy):
            out.append(_tree(rng, xy, street=False))
            occ_build.fill(_rect_corners(xy, np.array([1.5, 1.5]), 0.0))
    return out
