"""The data model of a town: ground classes and flat ground features, the road graph, buildings, trees, hedges,
parking slots and the :class:`Town` that holds them (the package, :mod:`geoloc.sim.town`, describes a town)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import IntEnum

import numpy as np

from geoloc.geo import GeoAnchor
from geoloc.sim.town.config import GENERATOR_VERSION, TownConfig
from geoloc.sim.town.geometry import _rect_corners, offset_polyline, polyline_lengths_m


class GroundClass(IntEnum):
    """Surface classes of the ground raster (more detailed than :class:`~geoloc.sim.world.Material`)."""

    GRASS = 0
    FIELD_WHEAT = 1
    FIELD_SOIL = 2
    FIELD_GREEN = 3
    FIELD_RAPESEED = 4
    ROAD = 5
    ROAD_PATCH = 6
    MARKING = 7
    SIDEWALK = 8
    CURB = 9
    PARKING = 10
    GRAVEL = 11
    DRY_GRASS = 12
    PAVING = 13


#: Draw layers of ground features (lower first).
LAYER_FIELD, LAYER_VERGE, LAYER_SIDEWALK, LAYER_CURB, LAYER_ROAD, LAYER_PATCH, LAYER_MARKING = range(7)


@dataclass(frozen=True, eq=False)
class GroundFeature:
    """A flat ground feature: a filled polygon or a stroked polyline of one class.

    Attributes:
        cls: the :class:`GroundClass`.
        points_m: polygon vertices or polyline points, (M, 2) world metres.
        width_m: stroke width for polylines; 0 for a filled polygon.
        layer: draw layer (features are drawn by increasing layer, stable within a layer).
        round_caps: strokes end in half discs (roads, so that they join at intersections); else square ends.
        stripe_angle_rad: direction of the rows of a crop field (tractor lines), NaN for none.
    """

    cls: int
    points_m: np.ndarray
    width_m: float
    layer: int
    round_caps: bool = False
    stripe_angle_rad: float = float("nan")


@dataclass(frozen=True, eq=False)
class RoadEdge:
    """A road between two intersections.

    Attributes:
        i, j: node indices (the centreline runs from node i to node j).
        centreline_m: (M, 2) world metres, first point at node i, last at node j.
        width_m: carriageway width kerb to kerb (lanes and parking lanes).
        lanes: number of driving lanes, both directions together (half each way).
        lane_width_m: width of one driving lane.
        parking_width_m: width of the parking lane on each side (0 for none).
        sidewalk_width_m: sidewalk on each side (0 for none; then there is no curb either).
        arterial: a main road.
    """

    i: int
    j: int
    centreline_m: np.ndarray
    width_m: float
    lanes: int
    lane_width_m: float
    parking_width_m: float
    sidewalk_width_m: float
    arterial: bool

    @property
    def length_m(self) -> float:
        """Length of the centreline."""
        return float(polyline_lengths_m(self.centreline_m)[-1])


@dataclass(frozen=True, eq=False)
class RoadGraph:
    """The road network: intersections (nodes) and roads (edges), for rendering and route planning.

    Attributes:
        nodes_m: (K, 2) world metres.
        edges: the roads; ``edges[e].i`` / ``.j`` index ``nodes_m``.
    """

    nodes_m: np.ndarray
    edges: tuple[RoadEdge, ...]

    def neighbours(self, node: int) -> list[tuple[int, int]]:
        """``(edge index, other node)`` for every road at ``node``."""
        out = []
        for k, e in enumerate(self.edges):
            if e.i == node:
                out.append((k, e.j))
            elif e.j == node:
                out.append((k, e.i))
        return out

    def lane_centreline(self, edge: int, forward: bool = True, lane: int = 0) -> np.ndarray:
        """Centreline of a driving lane for right-hand traffic.

        Args:
            edge: edge index.
            forward: travel from node ``i`` to node ``j`` (else from ``j`` to ``i``).
            lane: 0 is the lane next to the road's centreline, counting outwards.

        Returns:
            (M, 2) world metres, in the direction of travel, offset to the right of the road centreline by
            ``(lane + 0.5) * lane_width_m``.
        """
        e = self.edges[edge]
        per_dir = max(e.lanes // 2, 1)
        if not 0 <= lane < per_dir:
            raise ValueError(f"lane={lane}: edge {edge} has {per_dir} lane(s) per direction")
        pts = e.centreline_m if forward else e.centreline_m[::-1]
        return offset_polyline(pts, -(lane + 0.5) * e.lane_width_m)


@dataclass(frozen=True, eq=False)
class Building:
    """A building: an oriented rectangular footprint extruded to ``height_m``, flat or gabled roof.

    Attributes:
        center_m: (2,) footprint centre.
        size_m: (2,) footprint length along ``yaw_rad`` and width across it.
        yaw_rad: direction of the footprint's first axis (and of a gabled roof's ridge).
        eave_height_m: height of the walls.
        height_m: total height (ridge for gabled roofs; equals the eave height for flat roofs).
        roof: "flat" or "gabled".
        wall_rgb, roof_rgb: linear colours in [0, 1].
        floor_height_m: storey height (facade window rows).
        window_w_m, window_h_m, window_spacing_m: facade window pattern.
        shopfront: the ground floor has large shop windows.
        roof_boxes_m: (K, 6) structures on the roof (plant rooms and vents on flat roofs, chimneys on gabled
            ones): centre u along ``yaw_rad`` and v across it relative to ``center_m``, length, width, z bottom and
            z top.
    """

    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    eave_height_m: float
    height_m: float
    roof: str
    wall_rgb: np.ndarray
    roof_rgb: np.ndarray
    floor_height_m: float
    window_w_m: float
    window_h_m: float
    window_spacing_m: float
    shopfront: bool
    roof_boxes_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))

    def footprint_m(self) -> np.ndarray:
        """Corners of the footprint, (4, 2), counter-clockwise."""
        return _rect_corners(self.center_m, self.size_m, self.yaw_rad)


@dataclass(frozen=True, eq=False)
class Tree:
    """A tree: vertical cylinder trunk and an ellipsoid canopy floating over it.

    Attributes:
        xy_m: (2,) trunk position.
        trunk_radius_m: trunk radius.
        canopy_radius_m: horizontal semi-axis of the canopy.
        canopy_bottom_m, canopy_top_m: canopy height interval (the trunk reaches into the canopy's centre).
        canopy_rgb: summer colour in [0, 1] (the World's epoch shifts it).
        conifer: an evergreen (keeps its canopy in winter and spring).
    """

    xy_m: np.ndarray
    trunk_radius_m: float
    canopy_radius_m: float
    canopy_bottom_m: float
    canopy_top_m: float
    canopy_rgb: np.ndarray
    conifer: bool


@dataclass(frozen=True, eq=False)
class Hedge:
    """A hedge: a polyline of box segments.

    Attributes:
        points_m: (M, 2) the hedge's centreline.
        width_m, height_m: cross-section.
        rgb: summer colour.
    """

    points_m: np.ndarray
    width_m: float
    height_m: float
    rgb: np.ndarray


@dataclass(frozen=True, eq=False)
class ParkingSlots:
    """Places where a car may park (kerbside parking lanes and parking lots).

    Attributes:
        xy_m: (S, 2) slot centres.
        yaw_rad: (S,) heading of a car in the slot.
        in_lot: (S,) bool, the slot is in a parking lot (else kerbside).
    """

    xy_m: np.ndarray
    yaw_rad: np.ndarray
    in_lot: np.ndarray


@dataclass(frozen=True, eq=False)
class Town:
    """The vector description of a synthetic town (see the module docstring).

    Attributes:
        seed: generator seed.
        config: the style parameters.
        anchor: geographic anchor of the world frame's origin (the town's centre).
        bounds_m: (xmin, ymin, xmax, ymax) of the town area.
        roads, ground, buildings, trees, hedges, parking_slots: the content.
        poles_m: (P, 4) street light poles: x, y, radius, height.
        generator_version: :data:`GENERATOR_VERSION`.
    """

    seed: int
    config: TownConfig
    anchor: GeoAnchor
    bounds_m: tuple[float, float, float, float]
    roads: RoadGraph
    ground: tuple[GroundFeature, ...]
    buildings: tuple[Building, ...]
    trees: tuple[Tree, ...]
    hedges: tuple[Hedge, ...]
    parking_slots: ParkingSlots
    poles_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    generator_version: str = GENERATOR_VERSION
    stats: dict = field(default_factory=dict)

    def describe(self) -> dict:
        """A JSON-friendly summary (for ``town.json``): seed, style, anchor, version, counts."""
        return {
            "seed": self.seed,
            "style": self.config.style,
            "generator_version": self.generator_version,
            "anchor": {"lat_deg": self.anchor.lat_deg, "lon_deg": self.anchor.lon_deg, "alt_m": self.anchor.alt_m},
            "bounds_m": list(self.bounds_m),
            "config": asdict(self.config),
            "counts": dict(self.stats),
        }
