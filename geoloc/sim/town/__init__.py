"""Procedural towns: the vector description of a synthetic town, made from a seed and a style.

A :class:`Town` is pure geometry and colour in the ``world`` frame (metres, x east, y north, z up, ground at
z = 0), anchored at a :class:`~geoloc.geo.GeoAnchor`. It holds:

- ``roads``: a :class:`RoadGraph` (nodes, edges with centreline polylines, widths, lane counts) that the route
  planner uses (:meth:`RoadGraph.lane_centreline` gives right-hand-traffic lane centrelines);
- ``ground``: flat features in draw order (:class:`GroundFeature`: fields, parking lots, sidewalks, curbs,
  asphalt, lane markings, crosswalks, stop lines), rasterised by :mod:`geoloc.sim.world`;
- ``buildings``, ``trees``, ``hedges``: the solid objects;
- ``parking_slots``: where cars may park; which slots are taken (and by which car) depends on the epoch, so
  vehicles are made by the :class:`~geoloc.sim.world.World`, not here.

Everything is deterministic for ``(seed, config)``: one ``numpy.random.Generator`` seeded with both.
Styles are configured by :class:`TownConfig` (``configs/sim/town_<style>.yaml``).

Modules:

- :mod:`~geoloc.sim.town.config`: the styles' :class:`TownConfig`, :func:`load_town_config`, :data:`STYLES` and
  :data:`GENERATOR_VERSION`;
- :mod:`~geoloc.sim.town.geometry`: polyline helpers, oriented rectangles and the occupancy raster of placement;
- :mod:`~geoloc.sim.town.model`: the data model (:class:`GroundClass`, :class:`GroundFeature`, :class:`RoadGraph`,
  :class:`Building`, :class:`Tree`, :class:`Hedge`, :class:`ParkingSlots`, :class:`Town`);
- :mod:`~geoloc.sim.town.roads`: the road network and the ground features of the roads;
- :mod:`~geoloc.sim.town.objects`: buildings, parking, trees, hedges, street lights and fields beside the roads;
- :mod:`~geoloc.sim.town.generate`: :func:`generate_town`, which puts them together.
"""

from geoloc.sim.town.config import GENERATOR_VERSION, STYLES, TownConfig, load_town_config
from geoloc.sim.town.generate import generate_town
from geoloc.sim.town.geometry import offset_polyline, polyline_lengths_m, polyline_normals, sub_polyline
from geoloc.sim.town.model import (
    LAYER_CURB,
    LAYER_FIELD,
    LAYER_MARKING,
    LAYER_PATCH,
    LAYER_ROAD,
    LAYER_SIDEWALK,
    LAYER_VERGE,
    Building,
    GroundClass,
    GroundFeature,
    Hedge,
    ParkingSlots,
    RoadEdge,
    RoadGraph,
    Town,
    Tree,
)
from geoloc.sim.town.roads import node_radius_m

__all__ = [
    "GENERATOR_VERSION",
    "STYLES",
    "TownConfig",
    "GroundClass",
    "GroundFeature",
    "RoadEdge",
    "RoadGraph",
    "Building",
    "Tree",
    "Hedge",
    "ParkingSlots",
    "Town",
    "generate_town",
    "load_town_config",
    "polyline_normals",
    "offset_polyline",
    "polyline_lengths_m",
    "sub_polyline",
    "node_radius_m",
    "LAYER_FIELD",
    "LAYER_VERGE",
    "LAYER_SIDEWALK",
    "LAYER_CURB",
    "LAYER_ROAD",
    "LAYER_PATCH",
    "LAYER_MARKING",
]
