"""The vehicles of a world's epoch: parked cars (:class:`Vehicles`) and traffic on closed lane paths
(:class:`MovingVehicles`), with their sizes and paints."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from geoloc.sim.town import RoadGraph, polyline_lengths_m

_CAR_RGB = np.array(
    [
        [0.85, 0.85, 0.84],  # white
        [0.05, 0.05, 0.06],  # black
        [0.30, 0.31, 0.33],  # dark grey
        [0.55, 0.56, 0.58],  # silver
        [0.10, 0.16, 0.38],  # blue
        [0.50, 0.06, 0.05],  # red
        [0.12, 0.22, 0.14],  # green
        [0.60, 0.45, 0.20],  # beige
    ]
)
_CAR_P = np.array([0.24, 0.2, 0.17, 0.15, 0.1, 0.07, 0.03, 0.04])
_GLASS_RGB = (0.09, 0.11, 0.13)


@dataclass(frozen=True, eq=False)
class Vehicles:
    """Parked vehicles of an epoch (oriented boxes standing on the ground).

    Attributes:
        xy_m: (V, 2) centres; yaw_rad: (V,) headings; size_m: (V, 3) length, width, height; rgb: (V, 3) paint.
    """

    xy_m: np.ndarray
    yaw_rad: np.ndarray
    size_m: np.ndarray
    rgb: np.ndarray


@dataclass(frozen=True, eq=False)
class MovingVehicles:
    """Vehicles driving along lane paths at constant speed.

    A vehicle's arc length at time t is ``(s0_m + speed_mps * t) mod length`` along its closed path (random
    walks over lane centrelines, closed by driving back the way it came), so it is defined for any t.

    Attributes:
        paths_m: per vehicle, (M, 2) its path polyline.
        s0_m, speed_mps: (V,) phase and speed.
        size_m: (V, 3) length, width, height; rgb: (V, 3) paint.
    """

    paths_m: tuple[np.ndarray, ...]
    s0_m: np.ndarray
    speed_mps: np.ndarray
    size_m: np.ndarray
    rgb: np.ndarray
    arc_m: tuple[np.ndarray, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arc_m", tuple(polyline_lengths_m(p) for p in self.paths_m))

    def poses_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions (V, 2) and headings (V,) of the vehicles at time ``t_s``."""
        xy = np.zeros((len(self.s0_m), 2))
        yaw = np.zeros(len(self.s0_m))
        for k, path in enumerate(self.paths_m):
            s = self.arc_m[k]
            length = s[-1]
            sk = (self.s0_m[k] + self.speed_mps[k] * t_s) % length
            i = int(np.clip(np.searchsorted(s, sk) - 1, 0, len(path) - 2))
            d = path[i + 1] - path[i]
            seg = max(float(np.hypot(*d)), 1e-9)
            xy[k] = path[i] + (sk - s[i]) / seg * d
            yaw[k] = math.atan2(d[1], d[0])
        return xy, yaw


def _car_looks(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sizes (n, 3) and paints (n, 3) of n cars (a few vans)."""
    van = rng.random(n) < 0.1
    length = np.where(van, rng.uniform(5.0, 6.0, n), rng.uniform(3.9, 4.9, n))
    width = np.where(van, rng.uniform(1.95, 2.1, n), rng.uniform(1.7, 1.9, n))
    height = np.where(van, rng.uniform(2.0, 2.5, n), rng.uniform(1.4, 1.6, n))
    rgb = _CAR_RGB[rng.choice(len(_CAR_RGB), size=n, p=_CAR_P)] * rng.uniform(0.9, 1.1, (n, 1))
    return np.column_stack([length, width, height]), np.clip(rgb, 0, 1).astype(np.float32)


def _random_lane_walk(roads: RoadGraph, rng: np.random.Generator, n_edges: int) -> np.ndarray:
    """A closed path: a random walk of lane centrelines and the same walk back (right-hand traffic)."""
    e = int(rng.integers(len(roads.edges)))
    fwd = bool(rng.random() < 0.5)
    steps: list[tuple[int, bool]] = []
    for _ in range(n_edges):
        steps.append((e, fwd))
        node = roads.edges[e].j if fwd else roads.edges[e].i
        nbrs = [(k, o) for k, o in roads.neighbours(node) if k != e] or roads.neighbours(node)
        k, _ = nbrs[int(rng.integers(len(nbrs)))]
        fwd = roads.edges[k].i == node
        e = k
    out = [roads.lane_centreline(k, f) for k, f in steps]
    out += [roads.lane_centreline(k, not f) for k, f in reversed(steps)]
    return np.vstack(out)
