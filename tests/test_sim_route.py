"""Route planning on a generated town's road graph: right-hand lanes, smooth turns, stops, lengths."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.sim.motion import SpeedProfileConfig, motion_along_path
from geoloc.sim.route import RouteConfig, plan_route
from geoloc.sim.town import generate_town, load_town_config, polyline_lengths_m


@pytest.fixture(scope="module")
def town():
    return generate_town(3, load_town_config("suburban", ["size_m=500"]))


def _signed_offsets(roads, path_xy_m, node_clearance_m):
    """Lateral offset of path points from their nearest road centreline (left positive, along the travel
    direction), and that road's half width; points near intersections are left out."""
    d = np.gradient(path_xy_m, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    far = np.min(np.linalg.norm(path_xy_m[:, None] - roads.nodes_m[None], axis=2), axis=1) > node_clearance_m
    offsets, half_widths = [], []
    centre_pts = np.vstack([e.centreline_m for e in roads.edges])
    centre_edge = np.concatenate([np.full(len(e.centreline_m), k) for k, e in enumerate(roads.edges)])
    for p, t in zip(path_xy_m[far], d[far], strict=True):
        k = int(np.argmin(np.linalg.norm(centre_pts - p, axis=1)))
        c = roads.edges[centre_edge[k]].centreline_m
        j = int(np.argmin(np.linalg.norm(c - p, axis=1)))
        tan = c[min(j + 1, len(c) - 1)] - c[max(j - 1, 0)]
        tan /= np.linalg.norm(tan)
        nrm = np.array([-tan[1], tan[0]])
        off = float(np.dot(p - c[j], nrm))
        offsets.append(off if np.dot(tan, t) > 0 else -off)
        half_widths.append(0.5 * roads.edges[centre_edge[k]].width_m)
    return np.array(offsets), np.array(half_widths)


def test_route_keeps_right_on_the_road(town):
    route = plan_route(town.roads, 2000.0, np.random.default_rng(0))
    assert route.length_m >= 2000.0
    pts = route.path_xy_m[:: max(len(route.path_xy_m) // 400, 1)]
    offsets, half = _signed_offsets(town.roads, pts, node_clearance_m=25.0)
    assert len(offsets) > 100
    # right-hand traffic: in the right half of the carriageway, near the first lane's centre
    assert np.all(offsets < 0.0)
    assert np.all(-offsets < half)
    lane_w = np.median([e.lane_width_m for e in town.roads.edges])
    assert np.median(-offsets) == pytest.approx(0.5 * lane_w, abs=0.3)


def test_route_turns_are_smooth_and_go_both_ways(town):
    route = plan_route(town.roads, 4000.0, np.random.default_rng(1))
    assert len(route.edges) == len(route.forward) == len(route.nodes) - 1
    assert len(route.turn_rad) == len(route.intersection_s_m) == len(route.edges) - 1
    assert np.all(np.diff(route.intersection_s_m) > 0)
    assert (route.turn_rad > np.deg2rad(45)).any() and (route.turn_rad < -np.deg2rad(45)).any()
    # consecutive roads share their intersection
    for a, fa, b, fb in zip(route.edges, route.forward, route.edges[1:], route.forward[1:], strict=False):
        ea, eb = town.roads.edges[a], town.roads.edges[b]
        assert (ea.j if fa else ea.i) == (eb.i if fb else eb.j)
    # no kinks: resampled at 1 m, the heading turns by less than 25 degrees per metre
    s = polyline_lengths_m(route.path_xy_m)
    ss = np.arange(0.0, s[-1], 1.0)
    p = np.stack([np.interp(ss, s, route.path_xy_m[:, 0]), np.interp(ss, s, route.path_xy_m[:, 1])], axis=1)
    heading = np.unwrap(np.arctan2(*np.diff(p, axis=0).T[::-1]))
    assert np.abs(np.diff(heading)).max() < np.deg2rad(25)


def test_route_stops_before_intersections_and_is_deterministic(town):
    cfg = RouteConfig(intersection_stop_prob=1.0)
    a = plan_route(town.roads, 1500.0, np.random.default_rng(7), cfg)
    b = plan_route(town.roads, 1500.0, np.random.default_rng(7), cfg)
    np.testing.assert_array_equal(a.path_xy_m, b.path_xy_m)
    assert len(a.stops_m) >= 1
    gaps = a.intersection_s_m[None, :] - a.stops_m[:, None]
    assert np.all(np.min(np.where(gaps > 0, gaps, np.inf), axis=1) < 20.0)  # each stop just before a crossing
    none = plan_route(town.roads, 1500.0, np.random.default_rng(7), RouteConfig(intersection_stop_prob=0.0))
    assert len(none.stops_m) == 0


def test_route_drives_with_stops_and_speed_limits(town):
    route = plan_route(town.roads, 800.0, np.random.default_rng(2), RouteConfig(intersection_stop_prob=1.0))
    speed_cfg = SpeedProfileConfig(stop_spacing_m=0.0)
    motion = motion_along_path(
        route.path_xy_m, speed_cfg, np.random.default_rng(3), rate_hz=10.0, stops_m=route.stops_m
    )
    v = motion.speed_mps
    assert v.max() <= speed_cfg.max_speed_mps + 1e-6
    moving = v > 0.1
    # standing still at the start, at least once on the way (a stop), and at the end
    assert (np.diff(moving.astype(int)) == 1).sum() >= 2
    assert motion.duration_s > route.length_m / speed_cfg.max_speed_mps


def test_route_rejects_bad_input(town):
    with pytest.raises(ValueError, match="length_m"):
        plan_route(town.roads, 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="start_edge"):
        plan_route(town.roads, 100.0, np.random.default_rng(0), start_edge=10_000)


@pytest.mark.parametrize("duration_s", [30.0, pytest.param(1800.0, marks=pytest.mark.slow)])
def test_drives_last_30_s_to_30_min_inside_the_town(duration_s):
    from geoloc.sim.drive import load_simulation_config, plan_drive

    cfg = load_simulation_config(None, [f"duration_s={duration_s}", "seed=2"])
    town = generate_town(cfg.seed, load_town_config(cfg.style))
    route, motion = plan_drive(town, cfg)
    assert motion.duration_s == pytest.approx(duration_s)
    np.testing.assert_allclose(np.diff(motion.t_s), 1.0 / cfg.imu.rate_hz, atol=1e-9)
    xmin, ymin, xmax, ymax = town.bounds_m
    xy = motion.position_world_m[:, :2]
    margin = 0.5 * cfg.speed.max_speed_mps  # border roads may bulge a little outside the bounds
    assert np.all(xy >= [xmin - 60 - margin, ymin - 60 - margin]) and np.all(xy <= [xmax + 60, ymax + 60])
    assert motion.speed_mps.max() <= cfg.speed.max_speed_mps + 1e-6
    assert route.length_m >= np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)) - 1.0


def test_uturns_at_dead_ends_keep_a_car_like_turning_radius():
    from geoloc.sim.town import RoadEdge, RoadGraph

    # one straight road between two dead ends: every intersection is a U-turn
    line = np.stack([np.linspace(0.0, 120.0, 61), np.zeros(61)], axis=1)
    edge = RoadEdge(0, 1, line, width_m=6.5, lanes=2, lane_width_m=3.25, parking_width_m=0.0,
                    sidewalk_width_m=2.0, arterial=False)  # fmt: skip
    roads = RoadGraph(nodes_m=np.array([[0.0, 0.0], [120.0, 0.0]]), edges=(edge,))
    cfg = RouteConfig(uturn_radius_m=6.0)
    route = plan_route(roads, 500.0, np.random.default_rng(0), cfg)
    assert len(route.turn_rad) >= 3
    np.testing.assert_allclose(np.abs(route.turn_rad), np.pi, atol=0.05)
    # discrete curvature at the polyline's vertices: turning angle over the mean length of the adjacent segments
    d = np.diff(route.path_xy_m, axis=0)
    seg = np.linalg.norm(d, axis=1)
    turn = np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0]))))
    curvature = turn / (0.5 * (seg[:-1] + seg[1:]))
    assert curvature.max() < 1.1 / cfg.uturn_radius_m
    p, heading = route.path_xy_m[:-1], np.arctan2(d[:, 1], d[:, 0])
    # right-hand traffic on the way out and back: eastwards below the centreline, westwards above it
    straight = (p[:, 0] > 20.0) & (p[:, 0] < 100.0)
    east, west = np.cos(heading) > 0.99, np.cos(heading) < -0.99
    assert (straight & east).sum() > 50 and (straight & west).sum() > 50
    assert np.all(p[straight & east, 1] < 0) and np.all(p[straight & west, 1] > 0)
