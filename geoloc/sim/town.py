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
"""

from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, field
from enum import IntEnum
from typing import ClassVar

import cv2
import numpy as np

from geoloc.config import load_config
from geoloc.geo import GeoAnchor
from geoloc.geometry import rot_z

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
]

#: Bumped whenever the same (seed, config) would produce a different town.
GENERATOR_VERSION = "town-2"
STYLES = ("urban", "suburban", "rural")


@dataclass
class TownConfig:
    """Parameters of a town style (schema of ``configs/sim/town_<style>.yaml``).

    Distances in metres, probabilities in [0, 1], densities per hectare.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "size_m": ">=100",
        "anchor_lat_deg": "(-85.05, 85.05)",
        "anchor_lon_deg": "[-180, 180]",
        "block_spacing_m": ">=40",
        "node_jitter_frac": ">=0",
        "edge_drop_frac": "[0, 1]",
        "curve_sigma_frac": ">=0",
        "arterial_every": ">=0",
        "lane_width_m": ">0",
        "arterial_lanes": ">=1",
        "local_lanes": ">=1",
        "parking_lane_prob": "[0, 1]",
        "parking_lane_width_m": ">0",
        "sidewalk_width_m": ">=0",
        "curb_width_m": ">=0",
        "centre_line_solid_prob": "[0, 1]",
        "crosswalk_prob": "[0, 1]",
        "building_fill_prob": "[0, 1]",
        "building_frontage_min_m": ">0",
        "building_frontage_max_m": ">0",
        "building_depth_min_m": ">0",
        "building_depth_max_m": ">0",
        "building_gap_min_m": ">=0",
        "building_gap_max_m": ">=0",
        "building_setback_min_m": ">=0",
        "building_setback_max_m": ">=0",
        "building_height_min_m": "[3, 40]",
        "building_height_max_m": "[3, 40]",
        "gabled_prob": "[0, 1]",
        "floor_height_m": ">0",
        "second_row_prob": "[0, 1]",
        "parking_lot_prob": "[0, 1]",
        "street_light_spacing_m": ">=0",
        "street_tree_spacing_m": ">=0",
        "street_tree_prob": "[0, 1]",
        "garden_tree_prob": "[0, 1]",
        "park_tree_density_per_ha": ">=0",
        "hedge_prob": "[0, 1]",
        "driveway_prob": "[0, 1]",
        "field_fraction": "[0, 1]",
        "field_size_min_m": ">0",
        "field_size_max_m": ">0",
        "parked_occupancy": "[0, 1]",
        "moving_vehicles_per_km2": ">=0",
    }

    style: str = "suburban"
    size_m: float = 1000.0
    anchor_lat_deg: float = 49.0
    anchor_lon_deg: float = 8.4
    # road network: a jittered grid of intersections joined by curved roads
    block_spacing_m: float = 130.0
    node_jitter_frac: float = 0.15
    edge_drop_frac: float = 0.15
    curve_sigma_frac: float = 0.06
    arterial_every: int = 4
    lane_width_m: float = 3.25
    arterial_lanes: int = 4
    local_lanes: int = 2
    parking_lane_prob: float = 0.5
    parking_lane_width_m: float = 2.2
    sidewalk_width_m: float = 2.5
    curb_width_m: float = 0.2
    centre_line_solid_prob: float = 0.2
    edge_lines: bool = False
    crosswalk_prob: float = 0.4
    # buildings along the roads
    building_fill_prob: float = 0.8
    building_frontage_min_m: float = 9.0
    building_frontage_max_m: float = 16.0
    building_depth_min_m: float = 8.0
    building_depth_max_m: float = 13.0
    building_gap_min_m: float = 4.0
    building_gap_max_m: float = 10.0
    building_setback_min_m: float = 4.0
    building_setback_max_m: float = 8.0
    building_height_min_m: float = 5.5
    building_height_max_m: float = 10.0
    gabled_prob: float = 0.8
    floor_height_m: float = 2.9
    second_row_prob: float = 0.3
    parking_lot_prob: float = 0.04
    # vegetation
    street_light_spacing_m: float = 35.0
    street_tree_spacing_m: float = 16.0
    street_tree_prob: float = 0.6
    garden_tree_prob: float = 0.6
    park_tree_density_per_ha: float = 6.0
    hedge_prob: float = 0.5
    driveway_prob: float = 0.0
    # ground
    field_fraction: float = 0.0
    field_size_min_m: float = 50.0
    field_size_max_m: float = 140.0
    # vehicles (used by the World per epoch)
    parked_occupancy: float = 0.55
    moving_vehicles_per_km2: float = 40.0


def load_town_config(style: str, overrides: tuple[str, ...] | list[str] = ()) -> TownConfig:
    """Loads ``configs/sim/town_<style>.yaml`` with ``key=value`` overrides.

    Raises:
        ValueError: for an unknown style (or a config error naming the file and key).
    """
    if style not in STYLES:
        raise ValueError(f"town style {style!r}: expected one of {STYLES}")
    cfg = load_config(TownConfig, f"sim/town_{style}.yaml", list(overrides))
    _validate(cfg, f"configs/sim/town_{style}.yaml")
    return cfg


def _validate(cfg: TownConfig, where: str) -> None:
    if cfg.style not in STYLES:
        raise ValueError(f"{where}: style={cfg.style!r}: expected one of {STYLES}")
    if cfg.size_m < 100.0:
        raise ValueError(f"{where}: size_m={cfg.size_m}: must be at least 100")
    if cfg.block_spacing_m < 40.0:
        raise ValueError(f"{where}: block_spacing_m={cfg.block_spacing_m}: must be at least 40")
    if not 3.0 <= cfg.building_height_min_m <= cfg.building_height_max_m <= 40.0:
        raise ValueError(f"{where}: building heights must satisfy 3 <= min <= max <= 40")
    for name in ("edge_drop_frac", "parking_lane_prob", "crosswalk_prob", "building_fill_prob", "gabled_prob"):
        v = getattr(cfg, name)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{where}: {name}={v}: must be in [0, 1]")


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


# ------------------------------------------------------------------ polyline helpers


def polyline_lengths_m(points_m: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex, (M,), starting at 0."""
    seg = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def polyline_normals(points_m: np.ndarray) -> np.ndarray:
    """Unit left normals at each vertex of a polyline (mean of the adjacent segments' normals), (M, 2)."""
    d = np.diff(points_m, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t = np.empty_like(points_m, dtype=np.float64)
    t[0], t[-1] = d[0], d[-1]
    t[1:-1] = d[:-1] + d[1:]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def offset_polyline(points_m: np.ndarray, offset_m: float) -> np.ndarray:
    """The polyline moved sideways by ``offset_m`` (positive = left of the direction of travel), (M, 2)."""
    return points_m + offset_m * polyline_normals(points_m)


def sub_polyline(points_m: np.ndarray, s0_m: float, s1_m: float) -> np.ndarray:
    """The part of a polyline between arc lengths s0 and s1 (interpolated ends), (M', 2)."""
    s = polyline_lengths_m(points_m)
    inner = (s > s0_m) & (s < s1_m)
    a = np.array([np.interp(s0_m, s, points_m[:, 0]), np.interp(s0_m, s, points_m[:, 1])])
    b = np.array([np.interp(s1_m, s, points_m[:, 0]), np.interp(s1_m, s, points_m[:, 1])])
    return np.vstack([a, points_m[inner], b])


def _point_at(points_m: np.ndarray, s_all: np.ndarray, s_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent at arc length ``s_m``."""
    k = int(np.clip(np.searchsorted(s_all, s_m) - 1, 0, len(points_m) - 2))
    d = points_m[k + 1] - points_m[k]
    seg = max(float(np.linalg.norm(d)), 1e-12)
    f = (s_m - s_all[k]) / seg
    return points_m[k] + f * d, d / seg


def _rect_corners(center: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle of ``size`` (length along ``yaw``, width) centred on ``center``."""
    hx, hy = 0.5 * size[0], 0.5 * size[1]
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ rot_z(yaw)[:2, :2].T + center


# ------------------------------------------------------------------ occupancy (placement checks only)


class _Occupancy:
    """A coarse boolean raster of the town, for "is this place free" tests while placing objects."""

    def __init__(self, bounds: tuple[float, float, float, float], res_m: float = 0.5):
        self.x0, self.y0 = bounds[0], bounds[1]
        self.res = res_m
        self.w = int(math.ceil((bounds[2] - bounds[0]) / res_m))
        self.h = int(math.ceil((bounds[3] - bounds[1]) / res_m))
        self.grid = np.zeros((self.h, self.w), np.uint8)

    def _px(self, pts: np.ndarray) -> np.ndarray:
        return np.round(((pts - [self.x0, self.y0]) / self.res) * 16).astype(np.int32)

    def stroke(self, pts: np.ndarray, width_m: float) -> None:
        th = max(1, int(round(width_m / self.res)))
        cv2.polylines(self.grid, [self._px(pts)], False, 1, thickness=th, lineType=cv2.LINE_8, shift=4)

    def fill(self, poly: np.ndarray) -> None:
        cv2.fillPoly(self.grid, [self._px(poly)], 1, lineType=cv2.LINE_8, shift=4)

    def free(self, poly: np.ndarray) -> bool:
        px = (poly - [self.x0, self.y0]) / self.res
        lo = np.floor(px.min(axis=0)).astype(int) - 1
        hi = np.ceil(px.max(axis=0)).astype(int) + 2
        if lo[0] < 0 or lo[1] < 0 or hi[0] > self.w or hi[1] > self.h:
            return False
        roi = self.grid[lo[1] : hi[1], lo[0] : hi[0]]
        mask = np.zeros_like(roi)
        cv2.fillPoly(mask, [np.round((px - lo) * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        return not np.any(roi & mask)

    def point_free(self, xy: np.ndarray) -> bool:
        c = int((xy[0] - self.x0) / self.res)
        r = int((xy[1] - self.y0) / self.res)
        return 0 <= c < self.w and 0 <= r < self.h and not self.grid[r, c]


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


# ------------------------------------------------------------------ generation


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
