"""The roads of a generated town: a jittered grid of intersections joined by curved roads, and the ground of every
road (sidewalks, curbs or verges, asphalt and repairs, lane markings, crosswalks and stop lines)."""

from __future__ import annotations

import math

import numpy as np

from geoloc.sim.town.config import TownConfig
from geoloc.sim.town.geometry import _point_at, offset_polyline, polyline_lengths_m, sub_polyline
from geoloc.sim.town.model import (
    LAYER_CURB,
    LAYER_MARKING,
    LAYER_PATCH,
    LAYER_ROAD,
    LAYER_SIDEWALK,
    LAYER_VERGE,
    GroundClass,
    GroundFeature,
    RoadEdge,
    RoadGraph,
)


def _make_roads(cfg: TownConfig, rng: np.random.Generator, half: float) -> RoadGraph:
    """A jittered grid of intersections; grid edges dropped at random while connected; curved (Bezier) roads."""
    sp = cfg.block_spacing_m
    n = int(math.ceil(2 * half / sp)) + 1
    ticks = (np.arange(n) - (n - 1) / 2) * sp
    gx, gy = np.meshgrid(ticks, ticks)  # gx[r, c]: column c, row r
    jit = rng.normal(0.0, cfg.node_jitter_frac * sp, size=(n, n, 2)).clip(-0.3 * sp, 0.3 * sp)
    jit[:, 0, 0] = jit[:, -1, 0] = 0.0  # keep the border nodes on the border
    jit[0, :, 1] = jit[-1, :, 1] = 0.0
    nodes = np.stack([gx, gy], axis=-1) + jit
    nodes = np.clip(nodes, -half - 0.5 * sp, half + 0.5 * sp)
    art_off = int(rng.integers(0, max(cfg.arterial_every, 1)))

    def idx(r: int, c: int) -> int:
        return r * n + c

    cand = []  # (a, b, arterial)
    for r in range(n):
        for c in range(n):
            if c + 1 < n:
                cand.append((idx(r, c), idx(r, c + 1), cfg.arterial_every > 0 and r % cfg.arterial_every == art_off))
            if r + 1 < n:
                cand.append((idx(r, c), idx(r + 1, c), cfg.arterial_every > 0 and c % cfg.arterial_every == art_off))
    flat = nodes.reshape(-1, 2)
    keep = np.ones(len(cand), bool)
    order = rng.permutation(len(cand))
    n_drop = int(cfg.edge_drop_frac * len(cand))
    dropped = 0
    for k in order:
        if dropped >= n_drop:
            break
        if cand[k][2]:
            continue
        keep[k] = False
        if _connected(len(flat), [cand[m] for m in range(len(cand)) if keep[m]]):
            dropped += 1
        else:
            keep[k] = True
    kept = [cand[m] for m in range(len(cand)) if keep[m]]
    used = sorted({a for a, _, _ in kept} | {b for _, b, _ in kept})
    remap = {old: new for new, old in enumerate(used)}
    nodes_m = flat[used]

    edges = []
    for a, b, arterial in kept:
        pa, pb = flat[a], flat[b]
        chord = pb - pa
        length = float(np.linalg.norm(chord))
        normal = np.array([-chord[1], chord[0]]) / length
        bend = float(np.clip(rng.normal(0.0, cfg.curve_sigma_frac), -0.25, 0.25)) * length
        ctrl = 0.5 * (pa + pb) + bend * normal
        m = max(int(math.ceil(length / 2.0)), 4) + 1
        t = np.linspace(0.0, 1.0, m)[:, None]
        centre = (1 - t) ** 2 * pa + 2 * (1 - t) * t * ctrl + t**2 * pb
        lane_w = cfg.lane_width_m * float(rng.uniform(0.93, 1.07))
        lanes = cfg.arterial_lanes if arterial else cfg.local_lanes
        parking = (not arterial) and rng.random() < cfg.parking_lane_prob
        park_w = cfg.parking_lane_width_m if parking else 0.0
        walk = cfg.sidewalk_width_m * (1.3 if arterial else 1.0) * float(rng.uniform(0.85, 1.15))
        edges.append(
            RoadEdge(
                i=remap[a],
                j=remap[b],
                centreline_m=centre,
                width_m=lanes * lane_w + 2 * park_w,
                lanes=lanes,
                lane_width_m=lane_w,
                parking_width_m=park_w,
                sidewalk_width_m=walk if cfg.sidewalk_width_m > 0 else 0.0,
                arterial=bool(arterial),
            )
        )
    return RoadGraph(nodes_m=nodes_m, edges=tuple(edges))


def _connected(n_nodes: int, edges: list[tuple[int, int, bool]]) -> bool:
    adj: dict[int, list[int]] = {}
    for a, b, _ in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    if not adj:
        return False
    start = next(iter(adj))
    seen = {start}
    stack = [start]
    while stack:
        u = stack.pop()
        for v in adj[u]:
            if v not in seen:
                seen.add(v)
                stack.append(v)
    return len(seen) == len(adj) and all(len(adj.get(k, [])) > 0 for k in adj)


def node_radius_m(roads: RoadGraph) -> np.ndarray:
    """Radius of each intersection's open area: half the widest incident road plus its sidewalk."""
    r = np.zeros(len(roads.nodes_m))
    for e in roads.edges:
        half = 0.5 * e.width_m + e.sidewalk_width_m
        r[e.i] = max(r[e.i], half)
        r[e.j] = max(r[e.j], half)
    return r


def _road_ground(cfg: TownConfig, rng: np.random.Generator, roads: RoadGraph) -> list[GroundFeature]:
    """Sidewalks, curbs (or verges), asphalt, repairs, lane markings, crosswalks and stop lines of every road."""
    out: list[GroundFeature] = []
    node_r = node_radius_m(roads)
    degree = np.zeros(len(roads.nodes_m), int)
    for e in roads.edges:
        degree[e.i] += 1
        degree[e.j] += 1
    crosswalk_node = (degree >= 3) & (rng.random(len(degree)) < cfg.crosswalk_prob)
    for e in roads.edges:
        c = e.centreline_m
        L = e.length_m
        if e.sidewalk_width_m > 0:
            walk_w = e.width_m + 2 * (cfg.curb_width_m + e.sidewalk_width_m)
            out.append(GroundFeature(GroundClass.SIDEWALK, c, walk_w, LAYER_SIDEWALK, round_caps=True))
            out.append(GroundFeature(GroundClass.CURB, c, e.width_m + 2 * cfg.curb_width_m, LAYER_CURB, True))
        else:
            out.append(GroundFeature(GroundClass.GRASS, c, e.width_m + 6.0, LAYER_VERGE, round_caps=True))
            out.append(GroundFeature(GroundClass.GRAVEL, c, e.width_m + 1.0, LAYER_VERGE, round_caps=True))
        out.append(GroundFeature(GroundClass.ROAD, c, e.width_m, LAYER_ROAD, round_caps=True))
        # asphalt repairs
        for _ in range(int(rng.poisson(L / 120.0))):
            s = rng.uniform(0, L)
            ln = rng.uniform(3.0, 15.0)
            off = rng.uniform(-0.3, 0.3) * e.width_m
            seg = sub_polyline(c, max(s - ln / 2, 0), min(s + ln / 2, L))
            if len(seg) >= 2:
                w = rng.uniform(0.8, 0.5 * e.width_m)
                out.append(GroundFeature(GroundClass.ROAD_PATCH, offset_polyline(seg, off), w, LAYER_PATCH))
        # markings, kept out of intersections
        cw_len = 3.0
        s0 = node_r[e.i] + 0.5 + (cw_len + 2.0 if crosswalk_node[e.i] else 0.0)
        s1 = L - node_r[e.j] - 0.5 - (cw_len + 2.0 if crosswalk_node[e.j] else 0.0)
        if s1 - s0 < 8.0:
            continue
        inner = sub_polyline(c, s0, s1)
        per_dir = max(e.lanes // 2, 1)
        if e.arterial:  # double solid centre line
            for side in (-1, 1):
                out.append(GroundFeature(GroundClass.MARKING, offset_polyline(inner, side * 0.2), 0.15, LAYER_MARKING))
        elif rng.random() < cfg.centre_line_solid_prob:
            out.append(GroundFeature(GroundClass.MARKING, inner, 0.15, LAYER_MARKING))
        else:
            out += _dashes(inner, 0.0, 3.0, 6.0, 0.12)
        for k in range(1, per_dir):
            for side in (-1, 1):
                out += _dashes(inner, side * k * e.lane_width_m, 3.0, 6.0, 0.12)
        if cfg.edge_lines or e.parking_width_m > 0 or e.arterial:
            edge_off = 0.5 * e.lanes * e.lane_width_m + 0.1
            for side in (-1, 1):
                out.append(
                    GroundFeature(GroundClass.MARKING, offset_polyline(inner, side * edge_off), 0.12, LAYER_MARKING)
                )
        # crosswalks (zebra) and stop lines near intersections
        s_all = polyline_lengths_m(c)
        for node, s_cw, sign in ((e.i, node_r[e.i] + 1.0, 1.0), (e.j, L - node_r[e.j] - 1.0 - cw_len, -1.0)):
            if not crosswalk_node[node] or s_cw < 0 or s_cw + cw_len > L:
                continue
            p0, t0 = _point_at(c, s_all, s_cw)
            nrm = np.array([-t0[1], t0[0]])
            half_w = 0.5 * e.width_m - 0.2
            for off in np.arange(-half_w + 0.25, half_w - 0.2, 1.0):
                a = p0 + off * nrm
                out.append(GroundFeature(GroundClass.MARKING, np.stack([a, a + cw_len * t0]), 0.5, LAYER_MARKING))
            # stop line on the lane that arrives at this node (right-hand traffic)
            s_stop = s_cw - 1.0 if sign < 0 else s_cw + cw_len + 1.0
            ps, ts = _point_at(c, s_all, s_stop)
            ns = np.array([-ts[1], ts[0]]) * sign  # left of the arriving direction
            lane_half = 0.5 * e.lanes * e.lane_width_m
            a, b = ps - 0.1 * ns, ps - lane_half * ns
            out.append(GroundFeature(GroundClass.MARKING, np.stack([a, b]), 0.3, LAYER_MARKING))
    return out


def _dashes(line: np.ndarray, offset_m: float, dash_m: float, period_m: float, width_m: float) -> list[GroundFeature]:
    pts = offset_polyline(line, offset_m) if offset_m else line
    L = float(polyline_lengths_m(pts)[-1])
    out = []
    for s in np.arange(0.5 * (L % period_m), L - dash_m + 1e-9, period_m):
        out.append(GroundFeature(GroundClass.MARKING, sub_polyline(pts, s, s + dash_m), width_m, LAYER_MARKING))
    return out
