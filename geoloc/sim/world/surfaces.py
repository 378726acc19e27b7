"""How a world's surfaces look to the sensors: :class:`Material` and its lidar reflectance, each ground class's
material, texture and height, and the season palettes of the ground and the tree canopies."""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from geoloc.sim.town import GroundClass


class Material(IntEnum):
    """Material of a ray hit (``RayHits.material``, uint8). ``NONE``: no hit (sky)."""

    NONE = 0
    ROAD = 1
    MARKING = 2
    SIDEWALK = 3
    CURB = 4
    GRASS = 5
    FIELD = 6
    PARKING = 7
    GRAVEL = 8
    BUILDING_WALL = 9
    WINDOW = 10
    ROOF = 11
    TREE_CANOPY = 12
    TREE_TRUNK = 13
    HEDGE = 14
    VEHICLE = 15
    VEHICLE_WINDOW = 16
    POLE = 17


#: Lidar reflectance per material (before noise and incidence), in [0, 1].
REFLECTANCE = {
    Material.NONE: 0.0,
    Material.ROAD: 0.12,
    Material.MARKING: 0.75,
    Material.SIDEWALK: 0.28,
    Material.CURB: 0.35,
    Material.GRASS: 0.42,
    Material.FIELD: 0.40,
    Material.PARKING: 0.15,
    Material.GRAVEL: 0.30,
    Material.BUILDING_WALL: 0.45,
    Material.WINDOW: 0.05,
    Material.ROOF: 0.25,
    Material.TREE_CANOPY: 0.38,
    Material.TREE_TRUNK: 0.30,
    Material.HEDGE: 0.36,
    Material.VEHICLE: 0.55,
    Material.VEHICLE_WINDOW: 0.08,
    Material.POLE: 0.5,
}

_CLASS_MATERIAL = {
    GroundClass.PAVING: Material.SIDEWALK,
    GroundClass.GRASS: Material.GRASS,
    GroundClass.DRY_GRASS: Material.GRASS,
    GroundClass.FIELD_WHEAT: Material.FIELD,
    GroundClass.FIELD_SOIL: Material.FIELD,
    GroundClass.FIELD_GREEN: Material.FIELD,
    GroundClass.FIELD_RAPESEED: Material.FIELD,
    GroundClass.ROAD: Material.ROAD,
    GroundClass.ROAD_PATCH: Material.ROAD,
    GroundClass.MARKING: Material.MARKING,
    GroundClass.SIDEWALK: Material.SIDEWALK,
    GroundClass.CURB: Material.CURB,
    GroundClass.PARKING: Material.PARKING,
    GroundClass.GRAVEL: Material.GRAVEL,
}
_CLASS_NOISE = {  # relative brightness variation of the ground texture
    GroundClass.PAVING: 0.1,
    GroundClass.GRASS: 0.22,
    GroundClass.DRY_GRASS: 0.2,
    GroundClass.FIELD_WHEAT: 0.12,
    GroundClass.FIELD_SOIL: 0.18,
    GroundClass.FIELD_GREEN: 0.15,
    GroundClass.FIELD_RAPESEED: 0.12,
    GroundClass.ROAD: 0.12,
    GroundClass.ROAD_PATCH: 0.08,
    GroundClass.MARKING: 0.05,
    GroundClass.SIDEWALK: 0.12,
    GroundClass.CURB: 0.06,
    GroundClass.PARKING: 0.12,
    GroundClass.GRAVEL: 0.25,
}
#: Height of the raised ground classes (sidewalk and curb top), metres.
CURB_HEIGHT_M = 0.15

# Season palettes: linear RGB of ground classes; "summer" is the drive's season.
_SUMMER = {
    GroundClass.PAVING: (0.52, 0.50, 0.47),
    GroundClass.GRASS: (0.20, 0.33, 0.12),
    GroundClass.DRY_GRASS: (0.42, 0.40, 0.24),
    GroundClass.FIELD_WHEAT: (0.58, 0.49, 0.26),
    GroundClass.FIELD_SOIL: (0.34, 0.26, 0.18),
    GroundClass.FIELD_GREEN: (0.22, 0.36, 0.12),
    GroundClass.FIELD_RAPESEED: (0.33, 0.36, 0.16),
    GroundClass.ROAD: (0.19, 0.19, 0.20),
    GroundClass.ROAD_PATCH: (0.12, 0.12, 0.13),
    GroundClass.MARKING: (0.82, 0.82, 0.78),
    GroundClass.SIDEWALK: (0.47, 0.45, 0.43),
    GroundClass.CURB: (0.62, 0.61, 0.60),
    GroundClass.PARKING: (0.27, 0.27, 0.28),
    GroundClass.GRAVEL: (0.42, 0.39, 0.34),
}
_SEASON_GROUND = {
    "summer": {},
    "spring": {
        GroundClass.GRASS: (0.24, 0.42, 0.13),
        GroundClass.FIELD_WHEAT: (0.22, 0.40, 0.13),
        GroundClass.FIELD_RAPESEED: (0.78, 0.70, 0.12),
        GroundClass.FIELD_GREEN: (0.28, 0.44, 0.15),
        GroundClass.FIELD_SOIL: (0.40, 0.31, 0.21),
    },
    "autumn": {
        GroundClass.GRASS: (0.27, 0.32, 0.14),
        GroundClass.FIELD_WHEAT: (0.50, 0.44, 0.31),
        GroundClass.FIELD_RAPESEED: (0.36, 0.28, 0.19),
        GroundClass.FIELD_GREEN: (0.30, 0.31, 0.14),
        GroundClass.FIELD_SOIL: (0.30, 0.23, 0.16),
    },
    "early_spring": {
        GroundClass.GRASS: (0.30, 0.33, 0.18),
        GroundClass.FIELD_WHEAT: (0.27, 0.33, 0.16),
        GroundClass.FIELD_RAPESEED: (0.25, 0.34, 0.14),
        GroundClass.FIELD_GREEN: (0.36, 0.30, 0.20),
        GroundClass.FIELD_SOIL: (0.37, 0.29, 0.21),
    },
}
_AERIAL_SEASONS = ("spring", "autumn", "early_spring")


def _canopy_colour(rgb: np.ndarray, season: str, conifer: bool, rng: np.random.Generator) -> np.ndarray:
    if conifer or season == "summer":
        return rgb
    if season == "spring":
        return np.clip(rgb * np.array([1.25, 1.35, 1.0]), 0, 1)
    if season == "autumn":
        turn = rng.uniform(0.2, 0.9)
        return np.clip((1 - turn) * rgb + turn * np.array([0.50, 0.30, 0.08]) * rng.uniform(0.7, 1.2), 0, 1)
    return np.array([0.30, 0.26, 0.22]) * rng.uniform(0.85, 1.15)  # bare branches in early spring
