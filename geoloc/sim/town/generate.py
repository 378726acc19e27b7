"""The town generator: :func:`generate_town` makes the roads, their ground and everything beside them from one
random generator seeded by ``(seed, config)``."""

from __future__ import annotations

import zlib
from dataclasses import asdict

import numpy as np

from geoloc.geo import GeoAnchor
from geoloc.sim.town.config import TownConfig, _validate, load_town_config
from geoloc.sim.town.geometry import _Occupancy, _rect_corners
from geoloc.sim.town.model import LAYER_VERGE, GroundClass, GroundFeature, Hedge, ParkingSlots, Town
from geoloc.sim.town.objects import _hedge_box, _make_fields, _park_trees, _place_along_roads, _street_lights
from geoloc.sim.town.roads import _make_roads, _road_ground


def _seed_rng(seed: int, cfg: TownConfig) -> np.random.Generator:
    digest = zlib.crc32(repr(sorted(asdict(cfg).items())).encode())
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, digest, 0x70E4])


def generate_town(seed: int, config: TownConfig | str = "suburban") -> Town:
    """Generates a town.

    Args:
        seed: any integer; the town is a deterministic function of (seed, config).
        config: a :class:`TownConfig` or a style name (its YAML config is loaded).

    Returns:
        The :class:`Town`, centred on the world origin, anchored at the config's latitude/longitude.
    """
    cfg = load_town_config(config) if isinstance(config, str) else config
    _validate(cfg, "TownConfig")
    rng = _seed_rng(seed, cfg)
    half = 0.5 * cfg.size_m
    bounds = (-half, -half, half, half)
    roads = _make_roads(cfg, rng, half)
    ground: list[GroundFeature] = []
    occ_bounds = (-half - 40, -half - 40, half + 40, half + 40)
    occ_build = _Occupancy(occ_bounds)  # buildings, lots, tree trunks, road corridors with sidewalks
    occ_road = _Occupancy(occ_bounds)  # carriageways with curbs
    for e in roads.edges:
        outer = e.width_m + 2 * (cfg.curb_width_m + e.sidewalk_width_m)
        occ_build.stroke(e.centreline_m, outer + 0.4)
        occ_road.stroke(e.centreline_m, e.width_m + 2 * cfg.curb_width_m)

    occ_field = _Occupancy(occ_bounds)  # crop fields (no trees in them)
    field_hedges: list[Hedge] = []
    if cfg.field_fraction > 0:
        fields, field_hedges = _make_fields(cfg, rng, bounds, occ_field)
        ground += fields
    ground += _road_ground(cfg, rng, roads)
    buildings, hedges, trees, lots, slots = _place_along_roads(cfg, rng, roads, occ_build, occ_road)
    ground += lots
    if cfg.field_fraction > 0:  # farmyards: grass and gravel around the buildings, over the fields
        for b in buildings:
            yard = _rect_corners(b.center_m, b.size_m + 12.0, b.yaw_rad)
            ground.append(GroundFeature(GroundClass.GRASS, yard, 0.0, LAYER_VERGE))
            ground.append(
                GroundFeature(
                    GroundClass.GRAVEL, _rect_corners(b.center_m, b.size_m + 4.0, b.yaw_rad), 0.0, LAYER_VERGE
                )
            )
        # hedgerows stay out of roads and farmyards
        hedges += [h for h in field_hedges if occ_build.free(_hedge_box(h))]
    trees += _park_trees(cfg, rng, bounds, occ_build, occ_field)
    poles = _street_lights(cfg, rng, roads, occ_road, trees)
    ground.sort(key=lambda g: g.layer)
    slots_arr = (
        ParkingSlots(
            np.array([s[0] for s in slots], np.float64).reshape(-1, 2),
            np.array([s[1] for s in slots], np.float64),
            np.array([s[2] for s in slots], bool),
        )
        if slots
        else ParkingSlots(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool))
    )
    stats = {
        "nodes": len(roads.nodes_m),
        "edges": len(roads.edges),
        "buildings": len(buildings),
        "trees": len(trees),
        "hedges": len(hedges),
        "parking_slots": len(slots_arr.yaw_rad),
        "poles": len(poles),
        "road_length_m": round(sum(e.length_m for e in roads.edges), 1),
    }
    return Town(
        seed=int(seed),
        config=cfg,
        anchor=GeoAnchor(cfg.anchor_lat_deg, cfg.anchor_lon_deg),
        bounds_m=bounds,
        roads=roads,
        ground=tuple(ground),
        buildings=tuple(buildings),
        trees=tuple(trees),
        hedges=tuple(hedges),
        parking_slots=slots_arr,
        poles_m=poles,
        stats=stats,
    )
