"""Routes along a town's road graph, for right-hand traffic.

A route is a random walk over the :class:`~geoloc.sim.town.RoadGraph`: at every intersection it takes one of the
other roads (going straight is preferred, roads driven recently are avoided, a U-turn only at a dead end). Each
road is driven in its right-hand lane (:meth:`RoadGraph.lane_centreline`), cut back before the intersections,
and consecutive lanes are joined by a quadratic Bezier turn whose control point is where the two lanes' tangents
meet, so the polyline has no kinks; :func:`geoloc.sim.motion.motion_along_path` then smooths it further and
drives it with speeds, stops and turns. Some intersections become stops (``stops_m``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoloc.sim.town import RoadGraph, node_radius_m, polyline_lengths_m, sub_polyline

__all__ = ["RouteConfig", "Route", "plan_route"]


@dataclass
class RouteConfig:
    """How routes are chosen.

    Attributes:
        straight_bias: preference for the straightest continuation at an intersection (0 = any road alike).
        revisit_penalty: divides the weight of a road by ``1 + revisit_penalty * times driven``.
        intersection_stop_prob: probability of stopping before an intersection of three or more roads.
        stop_before_m: a stop is this far before the end of the incoming lane.
        lane: driving lane, 0 = next to the centreline (clipped to the lanes a road has).
        turn_clearance_m: extra cut-back of the lanes beyond the intersection's radius.
        uturn_radius_m: turning radius of a U-turn at a dead end (a turning bulb of three arcs).
        dead_end_penalty: divides the weight of a road that leads into a dead end.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "straight_bias": ">=0",
        "revisit_penalty": ">=0",
        "intersection_stop_prob": "[0, 1]",
        "stop_before_m": ">=0",
        "lane": ">=0",
        "turn_clearance_m": ">=0",
        "uturn_radius_m": ">0",
        "dead_end_penalty": ">0",
    }

    straight_bias: float = 1.5
    revisit_penalty: float = 3.0
    intersection_stop_prob: float = 0.25
    stop_before_m: float = 2.0
    lane: int = 0
    turn_clearance_m: float = 1.5
    uturn_radius_m: float = 6.0
    dead_end_penalty: float = 20.0


@dataclass(frozen=True, eq=False)
class Route:
    """A planned route.

    Attributes:
        path_xy_m: lane-centre polyline in the world frame, direction of travel, shape (M, 2).
        edges: road indices in driving order.
        forward: per road, driven from its node ``i`` to ``j``.
        nodes: the intersections passed, ``len(edges) + 1`` (start node of the first road first).
        turn_rad: signed heading change at each passed intersection (left positive), ``len(edges) - 1``.
        intersection_s_m: arc length along ``path_xy_m`` of each passed intersection, shape (len(edges) - 1,).
        stops_m: arc lengths where the vehicle stops (before some intersections), shape (S,).
    """

    path_xy_m: np.ndarray
    edges: tuple[int, ...]
    forward: tuple[bool, ...]
    nodes: tuple[int, ...]
    turn_rad: np.ndarray
    intersection_s_m: np.ndarray
    stops_m: np.ndarray

    @property
    def length_m(self) -> float:
        return float(polyline_lengths_m(self.path_xy_m)[-1])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _uturn(p0: np.ndarray, d0: np.ndarray, p1: np.ndarray, radius_m: float) -> np.ndarray:
    """A U-turn from p0 (heading d0) into the opposite lane at p1, as a turning bulb of three arcs.

    A right arc, a left arc of about 280 degrees and a right arc again, all of ``radius_m``, so the curvature never
    exceeds ``1 / radius_m`` however close the lanes are. Interior points, about 1 m apart.
    """
    left = np.array([-d0[1], d0[0]])
    gap = max(float(np.dot(p1 - p0, left)), 0.5)
    r = radius_m
    alpha = float(np.arccos(np.clip((0.5 * gap + r) / (2.0 * r), -1.0, 1.0)))

    def arc(centre: np.ndarray, a0: float, sweep: float) -> np.ndarray:
        n = max(int(np.ceil(abs(sweep) * r)), 2)
        a = a0 + sweep * np.linspace(0.0, 1.0, n + 1)
        return centre + r * np.stack([np.cos(a), np.sin(a)], axis=1)

    # local frame: x along d0, y towards the other lane; the bulb is symmetric about y = gap / 2
    first = arc(np.array([0.0, -r]), np.pi / 2, -alpha)
    loop = arc(np.array([2.0 * r * np.sin(alpha), 0.5 * gap]), np.arctan2(-np.cos(alpha), -np.sin(alpha)),
               np.pi + 2.0 * alpha)  # fmt: skip
    last = arc(np.array([0.0, gap + r]), -np.pi / 2 + alpha, -alpha)
    local = np.vstack([first[1:], loop[1:], last[1:-1]])
    pts = p0 + local[:, :1] * d0 + local[:, 1:] * left
    # the lanes may end a little apart along d0: spread that offset over the turn
    return pts + np.linspace(0.0, 1.0, len(pts))[:, None] * (p1 - (p0 + gap * left))


def _connector(p0: np.ndarray, d0: np.ndarray, p1: np.ndarray, d1: np.ndarray, uturn_radius_m: float) -> np.ndarray:
    """Smooth curve from p0 (heading d0) to p1 (heading d1), interior points only, about 1 m apart."""
    gap = float(np.linalg.norm(p1 - p0))
    if float(np.dot(d0, d1)) < -0.9:
        return _uturn(p0, d0, p1, uturn_radius_m)
    cross = d0[0] * d1[1] - d0[1] * d1[0]
    if abs(cross) < 0.05:  # (nearly) straight on
        ctrl = 0.5 * (p0 + p1)
    else:
        # p0 + a d0 = p1 - b d1  ->  solve for a
        A = np.stack([d0, d1], axis=1)
        a, _ = np.linalg.solve(A, p1 - p0)
        ctrl = p0 + np.clip(a, 0.1 * gap, gap) * d0
    n = max(int(np.ceil(gap)), 2)
    t = np.linspace(0.0, 1.0, n + 1)[1:-1, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * ctrl + t**2 * p1


def plan_route(
    roads: RoadGraph,
    length_m: float,
    rng: np.random.Generator,
    cfg: RouteConfig | None = None,
    start_edge: int | None = None,
) -> Route:
    """Plans a random route of at least ``length_m`` along the roads.

    Args:
        roads: the town's road graph.
        length_m: minimum length of the route, metres.
        rng: random choices (start road and direction when not given, turns, stops).
        cfg: route preferences.
        start_edge: road to start on (in a random direction), or None for a random one.

    Returns:
        The route, starting at the beginning of the first road's lane (cut back from its intersection).

    Raises:
        ValueError: for an empty road graph, a bad start edge or a non-positive length.
    """
    cfg = cfg or RouteConfig()
    if not roads.edges:
        raise ValueError("plan_route: the road graph has no edges")
    if not length_m > 0:
        raise ValueError(f"plan_route: length_m must be positive, got {length_m}")
    if start_edge is not None and not 0 <= start_edge < len(roads.edges):
        raise ValueError(f"plan_route: start_edge={start_edge} outside [0, {len(roads.edges)})")
    radius = node_radius_m(roads) + cfg.turn_clearance_m
    neighbours = {k: roads.neighbours(k) for k in range(len(roads.nodes_m))}
    degree = {k: len(v) for k, v in neighbours.items()}

    e = int(rng.integers(len(roads.edges))) if start_edge is None else int(start_edge)
    fwd = bool(rng.random() < 0.5)
    edges, forward = [e], [fwd]
    visits = np.zeros(len(roads.edges))
    visits[e] += 1
    total = 0.0
    while True:
        edge = roads.edges[e]
        total += max(edge.length_m - radius[edge.i] - radius[edge.j], 1.0)
        if total >= length_m:
            break
        node = edge.j if fwd else edge.i
        options = [(k, other) for k, other in neighbours[node] if k != e] or [(e, node)]
        d_in = _unit(np.diff(roads.lane_centreline(e, fwd)[-2:], axis=0)[0])
        weights = []
        for k, _ in options:
            out_fwd = roads.edges[k].i == node
            d_out = _unit(np.diff(roads.lane_centreline(k, out_fwd)[:2], axis=0)[0])
            w = np.exp(cfg.straight_bias * float(np.dot(d_in, d_out))) / (1 + cfg.revisit_penalty * visits[k])
            far_node = roads.edges[k].j if out_fwd else roads.edges[k].i
            weights.append(w / cfg.dead_end_penalty if degree[far_node] == 1 else w)
        w = np.asarray(weights)
        k, _ = options[int(rng.choice(len(options), p=w / w.sum()))]
        fwd = roads.edges[k].i == node if k != e else not fwd
        e = k
        edges.append(e)
        forward.append(fwd)
        visits[e] += 1

    pieces, inter_s, stops, turns, nodes = [], [], [], [], []
    s_acc = 0.0
    prev_end = prev_dir = None
    for n_e, (k, f) in enumerate(zip(edges, forward, strict=True)):
        edge = roads.edges[k]
        lane = min(cfg.lane, max(edge.lanes // 2, 1) - 1)
        pts = roads.lane_centreline(k, f, lane)
        start_node, end_node = (edge.i, edge.j) if f else (edge.j, edge.i)
        if n_e == 0:
            nodes.append(start_node)
        nodes.append(end_node)
        length = float(polyline_lengths_m(pts)[-1])
        a = min(radius[start_node], 0.35 * length)
        b = max(length - min(radius[end_node], 0.35 * length), a + 1.0)
        lane_pts = sub_polyline(pts, a, b)
        if prev_end is not None:
            d_start = _unit(lane_pts[1] - lane_pts[0])
            conn = _connector(prev_end, prev_dir, lane_pts[0], d_start, cfg.uturn_radius_m)
            seg = np.vstack([prev_end, conn, lane_pts[0]])
            half = float(polyline_lengths_m(seg)[-1])
            inter_s.append(s_acc + 0.5 * half)
            turns.append(np.arctan2(prev_dir[0] * d_start[1] - prev_dir[1] * d_start[0], np.dot(prev_dir, d_start)))
            if degree[nodes[-2]] >= 3 and rng.random() < cfg.intersection_stop_prob:
                stops.append(max(s_acc - cfg.stop_before_m, 0.0))
            pieces.append(conn)
            s_acc += half
        pieces.append(lane_pts)
        s_acc += float(polyline_lengths_m(lane_pts)[-1])
        prev_end, prev_dir = lane_pts[-1], _unit(lane_pts[-1] - lane_pts[-2])
    path = np.vstack(pieces)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-6])
    return Route(
        path_xy_m=path[keep],
        edges=tuple(edges),
        forward=tuple(forward),
        nodes=tuple(nodes),
        turn_rad=np.asarray(turns, np.float64),
        intersection_s_m=np.asarray(inter_s, np.float64),
        stops_m=np.asarray(stops, np.float64),
    )
