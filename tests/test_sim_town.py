"""Procedural towns: determinism, styles, road graph for route planning, configs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from geoloc.config import ConfigError
from geoloc.sim.town import STYLES, GroundClass, generate_town, load_town_config, polyline_lengths_m


def small(style: str, size_m: float = 500.0):
    return dataclasses.replace(load_town_config(style), size_m=size_m)


@pytest.fixture(scope="module")
def towns():
    return {s: generate_town(7, small(s, 700.0)) for s in STYLES}


def test_same_seed_same_town_and_different_seed_differs():
    a = generate_town(3, small("suburban"))
    b = generate_town(3, small("suburban"))
    c = generate_town(4, small("suburban"))
    np.testing.assert_array_equal(a.roads.nodes_m, b.roads.nodes_m)
    assert len(a.roads.edges) == len(b.roads.edges)
    for ea, eb in zip(a.roads.edges, b.roads.edges, strict=True):
        np.testing.assert_array_equal(ea.centreline_m, eb.centreline_m)
    assert [x.center_m.tolist() + [x.height_m] for x in a.buildings] == [
        x.center_m.tolist() + [x.height_m] for x in b.buildings
    ]
    assert [t.xy_m.tolist() for t in a.trees] == [t.xy_m.tolist() for t in b.trees]
    np.testing.assert_array_equal(a.parking_slots.xy_m, b.parking_slots.xy_m)
    assert a.describe() == b.describe()
    assert not np.array_equal(a.roads.nodes_m, c.roads.nodes_m)


def test_default_town_is_a_square_kilometre_anchored_near_karlsruhe():
    cfg = load_town_config("rural")
    assert cfg.size_m >= 1000.0
    town = generate_town(1, cfg)
    x0, y0, x1, y1 = town.bounds_m
    assert x1 - x0 >= 1000.0 and y1 - y0 >= 1000.0
    assert town.anchor.lat_deg == pytest.approx(49.0) and town.anchor.lon_deg == pytest.approx(8.4)
    nodes = town.roads.nodes_m
    assert nodes[:, 0].min() <= x0 + 50 and nodes[:, 0].max() >= x1 - 50  # roads span the area


def test_styles_differ(towns):
    def built_fraction(t):
        area = (t.bounds_m[2] - t.bounds_m[0]) * (t.bounds_m[3] - t.bounds_m[1])
        return sum(float(np.prod(b.size_m)) for b in t.buildings) / area

    u, s, r = towns["urban"], towns["suburban"], towns["rural"]
    assert built_fraction(u) > 1.5 * built_fraction(s) > 1.5 * built_fraction(r) > 0
    mean_h = {k: np.mean([b.height_m for b in t.buildings]) for k, t in towns.items()}
    assert mean_h["urban"] > mean_h["suburban"] + 5.0
    gabled = {k: np.mean([b.roof == "gabled" for b in t.buildings]) for k, t in towns.items()}
    assert gabled["suburban"] > 0.5 > gabled["urban"]
    fields = {
        k: sum(
            g.cls
            in (GroundClass.FIELD_WHEAT, GroundClass.FIELD_SOIL, GroundClass.FIELD_GREEN, GroundClass.FIELD_RAPESEED)
            for g in t.ground
        )
        for k, t in towns.items()
    }
    assert fields["rural"] > 5 and fields["urban"] == 0
    assert all(e.sidewalk_width_m == 0 for e in r.roads.edges)
    assert all(e.sidewalk_width_m > 0 for e in u.roads.edges)
    assert max(e.lanes for e in u.roads.edges) == 4  # arterials
    assert len(u.hedges) < len(s.hedges)
    assert len(u.poles_m) > len(s.poles_m) / 2 > 0 and len(r.poles_m) == 0  # street lights in the sidewalks
    flat_boxes = [len(b.roof_boxes_m) for b in u.buildings if b.roof == "flat"]
    assert np.mean(flat_boxes) > 0.5  # plant rooms and vents on flat roofs
    assert any(g.cls == GroundClass.PAVING for g in s.ground)  # driveways
    assert s.parking_slots.in_lot.sum() > 50


def test_town_content_ranges(towns):
    for t in towns.values():
        for b in t.buildings:
            assert 3.0 <= b.height_m <= 40.0 and 2.5 <= b.eave_height_m <= b.height_m
            assert b.roof in ("flat", "gabled")
            assert np.all((b.wall_rgb >= 0) & (b.wall_rgb <= 1)) and np.all((b.roof_rgb >= 0) & (b.roof_rgb <= 1))
        for tr in t.trees:
            assert 0 < tr.trunk_radius_m < tr.canopy_radius_m
            assert 0 < tr.canopy_bottom_m < tr.canopy_top_m
    widths = [e.width_m for e in towns["urban"].roads.edges]
    assert max(widths) - min(widths) > 3.0  # varying widths
    kinds = {g.cls for g in towns["urban"].ground}
    assert {GroundClass.ROAD, GroundClass.MARKING, GroundClass.SIDEWALK, GroundClass.CURB} <= kinds


def test_roads_are_curved_and_meet_at_intersections(towns):
    roads = towns["suburban"].roads
    degree = np.bincount([e.i for e in roads.edges] + [e.j for e in roads.edges], minlength=len(roads.nodes_m))
    assert (degree >= 3).sum() > 5
    bends = []
    for e in roads.edges:
        c = e.centreline_m
        np.testing.assert_allclose(c[0], roads.nodes_m[e.i])
        np.testing.assert_allclose(c[-1], roads.nodes_m[e.j])
        bends.append(polyline_lengths_m(c)[-1] / np.linalg.norm(c[-1] - c[0]) - 1.0)
    assert max(bends) > 0.005  # some roads curve


def test_lane_centreline_is_right_of_the_direction_of_travel(towns):
    roads = towns["urban"].roads
    for k, e in enumerate(roads.edges[:20]):
        for fwd in (True, False):
            lane = roads.lane_centreline(k, forward=fwd)
            centre = e.centreline_m if fwd else e.centreline_m[::-1]
            m = len(lane) // 2
            t = centre[m + 1] - centre[m - 1]
            off = lane[m] - centre[m]
            assert t[0] * off[1] - t[1] * off[0] < 0  # to the right
            assert np.linalg.norm(off) == pytest.approx(0.5 * e.lane_width_m, rel=1e-3)
    arterial = next(k for k, e in enumerate(roads.edges) if e.lanes == 4)
    outer = roads.lane_centreline(arterial, lane=1)
    inner = roads.lane_centreline(arterial, lane=0)
    m = len(outer) // 2
    assert np.linalg.norm(outer[m] - inner[m]) == pytest.approx(roads.edges[arterial].lane_width_m, rel=1e-3)
    with pytest.raises(ValueError, match="lane"):
        roads.lane_centreline(arterial, lane=2)
    nb = roads.neighbours(roads.edges[0].i)
    assert (0, roads.edges[0].j) in nb


def test_config_errors_name_the_problem():
    with pytest.raises(ValueError, match="style"):
        load_town_config("metropolis")
    with pytest.raises(ConfigError, match="no_such_key"):
        load_town_config("urban", ["no_such_key=1"])
    with pytest.raises(ValueError, match="building heights"):
        generate_town(0, dataclasses.replace(load_town_config("urban"), building_height_max_m=60.0))
    cfg = load_town_config("urban", ["size_m=600"])
    assert cfg.size_m == 600.0 and cfg.style == "urban"
