"""Town styles: :class:`TownConfig` (schema of ``configs/sim/town_<style>.yaml``), its loading and validation, and
the generator's version."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from geoloc.config import load_config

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
