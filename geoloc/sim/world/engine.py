"""The :class:`World`: a town made queryable at one epoch (its construction, ray casts and ground queries), with
its :class:`WorldConfig` and the :class:`RayHits` a ray cast returns; the package, :mod:`geoloc.sim.world`,
describes the epochs and the representation."""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from geoloc.geometry import unit_from_azimuth_elevation
from geoloc.sim import raycast as rc
from geoloc.sim.town import GroundClass, Town, polyline_lengths_m, polyline_normals
from geoloc.sim.world.primitives import (
    _CAR_KINDS,
    _EMPTY_DYNAMIC,
    _box_planes,
    _car_planes,
    _csr_cells,
    _gabled_planes,
    _PrimBuilder,
)
from geoloc.sim.world.surfaces import (
    _AERIAL_SEASONS,
    _CLASS_MATERIAL,
    _CLASS_NOISE,
    _SEASON_GROUND,
    _SUMMER,
    CURB_HEIGHT_M,
    REFLECTANCE,
    Material,
    _canopy_colour,
)
from geoloc.sim.world.vehicles import _GLASS_RGB, MovingVehicles, Vehicles, _car_looks, _random_lane_walk

EPOCHS = ("drive", "aerial")


@dataclass(frozen=True, eq=False)
class RayHits:
    """Nearest hits of a batch of rays (fresh arrays, owned by the caller).

    Attributes:
        range_m: (N,) float64 distance along the ray; ``np.inf`` where nothing was hit within the range.
        point_world_m: (N, 3) float64 hit points (``inf`` where no hit).
        normal_world: (N, 3) float32 unit surface normals at the hit (zero where no hit).
        albedo_rgb: (N, 3) float32 linear surface colour in [0, 1] (markings, windows, roof colour...).
        material: (N,) uint8 :class:`Material` (``NONE`` where no hit).
        reflectance: (N,) float32 lidar reflectance in [0, 1].
    """

    range_m: np.ndarray
    point_world_m: np.ndarray
    normal_world: np.ndarray
    albedo_rgb: np.ndarray
    material: np.ndarray
    reflectance: np.ndarray


@dataclass
class WorldConfig:
    """Resolution of the world's acceleration structures.

    Attributes:
        ground_res_m: cell size of the ground raster (markings are 0.12 m to 0.5 m wide).
        grid_cell_m: cell size of the object grid.
        margin_m: ground raster and grid extend this far beyond the town's bounds.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "ground_res_m": ">0",
        "grid_cell_m": ">0",
        "margin_m": ">=0",
    }

    ground_res_m: float = 0.1
    grid_cell_m: float = 4.0
    margin_m: float = 60.0


def _stable_seed(*parts) -> int:
    return zlib.crc32("/".join(map(str, parts)).encode())


class World:
    """A town at one epoch, with ray casting and ground queries (see the module docstring).

    Build it with :meth:`from_town`. Attributes of interest: ``town``, ``epoch``, ``season``,
    ``sun_dir_world`` (unit vector towards the sun), ``parked`` (:class:`Vehicles`), ``moving``
    (:class:`MovingVehicles`), ``snapshot_t_s`` (the time the aerial epoch is photographed at), ``bounds_m``.
    """

    def __init__(self) -> None:  # use from_town
        raise TypeError("use World.from_town(town, epoch, seed)")

    @classmethod
    def from_town(cls, town: Town, epoch: str = "drive", seed: int = 0, config: WorldConfig | None = None) -> World:
        """Builds the world of ``town`` at ``epoch`` (``"drive"`` or ``"aerial"``).

        Args:
            town: the town.
            epoch: which time the world shows; the aerial epoch has other cars, another season and sun.
            seed: varies the epoch's cars and season for the same town (deterministic).
            config: resolutions.
        """
        if epoch not in EPOCHS:
            raise ValueError(f"epoch={epoch!r}: expected one of {EPOCHS}")
        self = object.__new__(cls)
        self.town = town
        self.epoch = epoch
        self.seed = int(seed)
        self.config = config or WorldConfig()
        rng = np.random.default_rng([town.seed & 0xFFFFFFFF, _stable_seed(epoch), self.seed & 0xFFFFFFFF, 0x3D])
        # surface texture (asphalt grain, lawn patches, crop rows' waviness) differs between epochs: no pixel
        # pattern is shared between the drive and the orthophoto, only the structure is
        self._noise_seed = int(_stable_seed("noise", town.seed, epoch, self.seed) & 0xFFFF)
        if epoch == "drive":
            self.season = "summer"
            az, el = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(30.0, 60.0))
            self.snapshot_t_s = 0.0
        else:
            self.season = _AERIAL_SEASONS[int(rng.integers(len(_AERIAL_SEASONS)))]
            # flown near midday: sun roughly from the south
            az = math.radians(-90.0 + rng.uniform(-35.0, 35.0))
            el = math.radians({"spring": 52.0, "autumn": 34.0, "early_spring": 40.0}[self.season] + rng.uniform(-5, 5))
            self.snapshot_t_s = float(rng.uniform(0.0, 3600.0))
        self.sun_dir_world = unit_from_azimuth_elevation(az, el)
        self._build_ground_tables(rng)
        self._rasterise_ground()
        self.parked = self._make_parked(rng)
        self.moving = self._make_moving(rng)
        self._dyn_cache = None
        self._ego = None
        self._build_objects(rng)
        return self

    # ------------------------------------------------------------------ construction

    @property
    def max_height_m(self) -> float:
        """An upper bound of every object's height (the top of the object grid), metres."""
        return float(self._grid_meta[5])

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the town area (the raster extends ``config.margin_m`` beyond)."""
        return self.town.bounds_m

    def _build_ground_tables(self, rng: np.random.Generator) -> None:
        """Per ground class: the epoch's colour, height, material, reflectance, texture and crop-row contrast."""
        n = len(GroundClass)
        pal = dict(_SUMMER)
        pal.update(_SEASON_GROUND[self.season])
        rgb = np.zeros((n, 3), np.float32)
        for c in GroundClass:
            rgb[c] = pal.get(c, (0.5, 0.5, 0.5))
        if self.epoch == "aerial":
            # other years: asphalt aged or renewed, markings repainted or faded
            rgb[[GroundClass.ROAD, GroundClass.PARKING]] *= rng.uniform(0.8, 1.25)
            rgb[GroundClass.MARKING] *= rng.uniform(0.8, 1.0)
        self.cls_rgb = rgb
        self.cls_height = np.zeros(n, np.float64)
        self.cls_height[[GroundClass.SIDEWALK, GroundClass.CURB]] = CURB_HEIGHT_M
        self.cls_material = np.array([_CLASS_MATERIAL[GroundClass(c)] for c in range(n)], np.uint8)
        self.cls_reflect = np.array([REFLECTANCE[Material(m)] for m in self.cls_material], np.float32)
        self.cls_noise = np.zeros((n, 2), np.float64)  # (texture noise, crop row contrast)
        for c in range(n):
            self.cls_noise[c, 0] = _CLASS_NOISE[GroundClass(c)]
        self.cls_noise[[GroundClass.FIELD_WHEAT, GroundClass.FIELD_GREEN, GroundClass.FIELD_RAPESEED], 1] = 0.1
        self.cls_noise[GroundClass.FIELD_SOIL, 1] = 0.18

    def _rasterise_ground(self) -> None:
        """The ground class raster (cv2, in draw order), crop-row directions, raised blocks and the marking grid."""
        cfg = self.config
        x0, y0, x1, y1 = self.town.bounds_m
        m = cfg.margin_m
        # cover the town and its margin, and every feature (roads run past the town's edge), and its objects
        pts = [np.array([[x0 - m, y0 - m], [x1 + m, y1 + m]])] + [g.points_m for g in self.town.ground]
        pts += [b.footprint_m() for b in self.town.buildings] + [t.xy_m[None] for t in self.town.trees]
        allp = np.vstack(pts)
        lo = allp.min(axis=0) - 10.0
        hi = allp.max(axis=0) + 10.0
        self._gx0, self._gy0 = float(lo[0]), float(lo[1])
        res = cfg.ground_res_m
        w = int(math.ceil((hi[0] - lo[0]) / res))
        h = int(math.ceil((hi[1] - lo[1]) / res))
        if max(w, h) > 32000:
            raise ValueError(f"WorldConfig.ground_res_m={res}: ground raster {w}x{h} exceeds 32000 cells a side")
        img = np.full((h, w), int(GroundClass.GRASS), np.uint8)
        shift = 3
        one = 1 << shift
        for g in self.town.ground:
            if g.cls == GroundClass.MARKING and g.width_m > 0:
                continue  # lane markings are exact segments (see _index_markings), not raster cells
            # cv2 puts pixel centres at integer coordinates (cell i spans [x0 + i res, x0 + (i + 1) res)) and fills
            # the pixels whose centres lie on or inside a polygon: shrink outlines by half a pixel
            px = (g.points_m - [self._gx0, self._gy0]) / res - 0.5
            if g.width_m > 0:
                half = max(0.5 * g.width_m / res - 0.5, 0.3)
                nrm = polyline_normals(px)
                poly = np.vstack([px + half * nrm, (px - half * nrm)[::-1]])
                cv2.fillPoly(img, [np.round(poly * one).astype(np.int32)], int(g.cls), cv2.LINE_8, shift)
                if g.round_caps:
                    for end in (px[0], px[-1]):
                        c = tuple(int(v) for v in np.round(end * one))
                        cv2.circle(img, c, int(round(half * one)), int(g.cls), -1, cv2.LINE_8, shift)
            else:
                cv2.fillPoly(img, [np.round(px * one).astype(np.int32)], int(g.cls), cv2.LINE_8, shift)
        self.ground_cls = img
        # crop row directions on a coarse raster (255: no rows)
        sres = 1.0
        sw, sh = int(math.ceil(w * res / sres)), int(math.ceil(h * res / sres))
        stripe = np.full((sh, sw), 255, np.uint8)
        for g in self.town.ground:
            if g.width_m == 0 and math.isfinite(g.stripe_angle_rad):
                code = int(round((g.stripe_angle_rad % math.pi) / math.pi * 255.0)) % 255
                px = (g.points_m - [self._gx0, self._gy0]) / sres - 0.5
                cv2.fillPoly(stripe, [np.round(px * one).astype(np.int32)], code, cv2.LINE_8, shift)
        self._stripe = stripe
        # blocks of the raster that contain raised cells (the ray walk jumps over the others)
        self._raised = rc.raised_blocks(img, (self.cls_height > 0).astype(np.uint8), rc.BLOCK_GROUND)
        self._gmeta = np.array([self._gx0, self._gy0, res, w, h, CURB_HEIGHT_M, sres, sw, sh], np.float64)
        self._index_markings()

    def _index_markings(self, cell_m: float = 2.0) -> None:
        """The lane markings as segments (a, b, half width) listed in a grid of ``cell_m`` cells."""
        segs = []
        for g in self.town.ground:
            if g.cls == GroundClass.MARKING and g.width_m > 0:
                p = g.points_m
                segs.append(np.column_stack([p[:-1], p[1:], np.full(len(p) - 1, 0.5 * g.width_m)]))
        seg = np.vstack(segs) if segs else np.zeros((0, 5))
        seg = seg[np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > 1e-6]
        nx = int(math.ceil(self._gmeta[3] * self._gmeta[2] / cell_m))
        ny = int(math.ceil(self._gmeta[4] * self._gmeta[2] / cell_m))
        lo = np.minimum(seg[:, 0:2], seg[:, 2:4]) - seg[:, 4:5]
        hi = np.maximum(seg[:, 0:2], seg[:, 2:4]) + seg[:, 4:5]
        origin = np.array([self._gx0, self._gy0])
        i0 = np.clip(np.floor((lo - origin) / cell_m).astype(np.int64), 0, [nx - 1, ny - 1])
        i1 = np.clip(np.floor((hi - origin) / cell_m).astype(np.int64), 0, [nx - 1, ny - 1])
        self._mk_start, self._mk_items = _csr_cells(i0, i1, nx, ny)
        self._mk_seg = np.ascontiguousarray(seg, np.float64)
        self._mk_meta = np.array([self._gx0, self._gy0, cell_m, nx, ny, GroundClass.MARKING], np.float64)

    def _make_parked(self, rng: np.random.Generator) -> Vehicles:
        """The epoch's parked cars: a random subset of the parking slots, each with its own size and paint."""
        slots = self.town.parking_slots
        occ = self.town.config.parked_occupancy
        take = rng.random(len(slots.yaw_rad)) < occ
        n = int(take.sum())
        size, rgb = _car_looks(rng, n)
        jitter = rng.normal(0.0, 0.15, (n, 2))
        yaw = slots.yaw_rad[take] + rng.normal(0.0, 0.03, n)
        yaw = np.where(slots.in_lot[take] & (rng.random(n) < 0.5), yaw + math.pi, yaw)  # nose in or out
        return Vehicles(slots.xy_m[take] + jitter, yaw, size, rgb)

    def _make_moving(self, rng: np.random.Generator) -> MovingVehicles:
        """The epoch's traffic: closed lane paths, phases and speeds."""
        roads = self.town.roads
        x0, y0, x1, y1 = self.town.bounds_m
        n = int(round(self.town.config.moving_vehicles_per_km2 * (x1 - x0) * (y1 - y0) / 1e6))
        paths, s0, speed = [], [], []
        for _ in range(n):
            path = _random_lane_walk(roads, rng, n_edges=12)
            fwd = polyline_lengths_m(path)[-1]
            paths.append(path)
            s0.append(rng.uniform(0.0, fwd))
            speed.append(rng.uniform(5.0, 13.0))
        size, rgb = _car_looks(rng, n)
        return MovingVehicles(tuple(paths), np.array(s0), np.array(speed), size, rgb)

    def _build_objects(self, rng: np.random.Generator) -> None:
        """Primitives of buildings, trees (with the season), hedges and parked cars, and their grid."""
        pb = _PrimBuilder()
        wall_refl = REFLECTANCE[Material.BUILDING_WALL]
        for b in self.town.buildings:
            hl, hw = 0.5 * b.size_m[0], 0.5 * b.size_m[1]
            if b.roof == "gabled":
                planes, kinds, paux, corners = _gabled_planes(
                    *b.center_m, b.yaw_rad, hl, hw, b.eave_height_m, b.height_m
                )
            else:
                planes, kinds, paux, corners = _box_planes(*b.center_m, b.yaw_rad, hl, hw, 0.0, b.height_m)
            aux = {
                0: b.floor_height_m,
                1: b.window_w_m,
                2: b.window_h_m,
                3: b.window_spacing_m,
                4: b.eave_height_m,
                5: wall_refl,
                6: float(b.shopfront),
            }
            pb.poly(
                planes,
                kinds,
                paux,
                rc.SHADE_BUILDING,
                Material.BUILDING_WALL,
                b.wall_rgb,
                b.roof_rgb,
                aux,
                (*corners.min(0), *corners.max(0), b.height_m),
            )
        for b in self.town.buildings:  # roof structures: plant rooms, vents, chimneys
            c, s_ = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
            for u, v, ln, wd, z0, z1 in b.roof_boxes_m:
                cx = b.center_m[0] + c * u - s_ * v
                cy = b.center_m[1] + s_ * u + c * v
                planes, kinds, paux, corners = _box_planes(cx, cy, b.yaw_rad, 0.5 * ln, 0.5 * wd, z0, z1)
                rgb = (0.45, 0.26, 0.2) if b.roof == "gabled" else (0.6, 0.6, 0.58)
                rgb = np.clip(np.array(rgb) * rng.uniform(0.85, 1.15), 0, 1)
                pb.poly(
                    planes,
                    kinds,
                    paux,
                    rc.SHADE_PLAIN,
                    Material.ROOF,
                    rgb,
                    rgb,
                    {5: REFLECTANCE[Material.ROOF], 7: 0.05},
                    (*corners.min(0), *corners.max(0), z1),
                )
        for x, y, r, h in self.town.poles_m:
            pb.cylinder(x, y, r, 0.0, h, Material.POLE, (0.42, 0.43, 0.45), {5: REFLECTANCE[Material.POLE], 7: 0.03})
        season = self.season
        trunk_rgb = np.array([0.23, 0.18, 0.13])
        for t in self.town.trees:
            mid = 0.5 * (t.canopy_bottom_m + t.canopy_top_m)
            bare = season == "early_spring" and not t.conifer
            pb.cylinder(
                *t.xy_m,
                t.trunk_radius_m,
                0.0,
                mid,
                Material.TREE_TRUNK,
                trunk_rgb * rng.uniform(0.8, 1.2),
                {5: REFLECTANCE[Material.TREE_TRUNK], 7: 0.1},
            )
            rgb = _canopy_colour(t.canopy_rgb, season, t.conifer, rng)
            shrink = 0.75 if bare else 1.0
            pb.ellipsoid(
                *t.xy_m,
                mid,
                t.canopy_radius_m * shrink,
                0.5 * (t.canopy_top_m - t.canopy_bottom_m) * shrink,
                Material.TREE_CANOPY,
                rgb,
                {5: REFLECTANCE[Material.TREE_CANOPY], 7: 0.35},
            )
        hedge_scale = {
            "summer": (1.0, 1.0, 1.0),
            "spring": (1.1, 1.2, 1.0),
            "autumn": (1.3, 1.0, 0.8),
            "early_spring": (1.5, 1.1, 1.2),
        }[season]
        for hg in self.town.hedges:
            rgb = np.clip(hg.rgb * hedge_scale, 0, 1)
            for p, q in zip(hg.points_m[:-1], hg.points_m[1:], strict=True):
                d = q - p
                ln = float(np.hypot(*d))
                if ln < 0.2:
                    continue
                ctr = 0.5 * (p + q)
                planes, kinds, paux, corners = _box_planes(
                    *ctr, math.atan2(d[1], d[0]), 0.5 * ln, 0.5 * hg.width_m, 0.0, hg.height_m
                )
                pb.poly(
                    planes,
                    kinds,
                    paux,
                    rc.SHADE_PLAIN,
                    Material.HEDGE,
                    rgb,
                    rgb,
                    {5: REFLECTANCE[Material.HEDGE], 7: 0.25},
                    (*corners.min(0), *corners.max(0), hg.height_m),
                )
        pk = self.parked
        glass = np.array(_GLASS_RGB)
        car_planes, car_tops = _car_planes(pk.xy_m, pk.yaw_rad, pk.size_m)
        no_aux = np.zeros((6, 2))
        for k in range(len(pk.yaw_rad)):
            r = 0.5 * math.hypot(pk.size_m[k, 0], pk.size_m[k, 1])
            x, y = pk.xy_m[k]
            for part in range(2):
                pb.poly(
                    car_planes[k, part],
                    _CAR_KINDS[part],
                    no_aux,
                    rc.SHADE_VEHICLE,
                    Material.VEHICLE,
                    pk.rgb[k],
                    glass,
                    {5: REFLECTANCE[Material.VEHICLE]},
                    (x - r, y - r, x + r, y + r, car_tops[k, part]),
                )
        arr = pb.arrays()
        self._prims = arr
        self._build_grid(arr["bbox"])
        self._material_table = np.array(
            [
                Material.WINDOW,
                Material.ROOF,
                *_GLASS_RGB,
                REFLECTANCE[Material.WINDOW],
                Material.VEHICLE_WINDOW,
                REFLECTANCE[Material.VEHICLE_WINDOW],
                Material.VEHICLE,
                REFLECTANCE[Material.VEHICLE],
            ],
            np.float64,
        )

    def _build_grid(self, bbox: np.ndarray) -> None:
        """Cell lists of the primitives (by bounding box), cell and block top heights, the grid's extent."""
        cs = self.config.grid_cell_m
        x0, y0 = self._gx0, self._gy0
        nx = int(math.ceil(self._gmeta[3] * self._gmeta[2] / cs))
        ny = int(math.ceil(self._gmeta[4] * self._gmeta[2] / cs))
        i0 = np.clip(np.floor((bbox[:, 0] - x0) / cs).astype(np.int64), 0, nx - 1)
        i1 = np.clip(np.floor((bbox[:, 2] - x0) / cs).astype(np.int64), 0, nx - 1)
        j0 = np.clip(np.floor((bbox[:, 1] - y0) / cs).astype(np.int64), 0, ny - 1)
        j1 = np.clip(np.floor((bbox[:, 3] - y0) / cs).astype(np.int64), 0, ny - 1)
        self._cell_start, self._cell_items = _csr_cells(np.column_stack([i0, j0]), np.column_stack([i1, j1]), nx, ny)
        cells_a = np.repeat(np.arange(nx * ny), np.diff(self._cell_start))
        items_a = self._cell_items
        ztop = np.zeros(nx * ny, np.float64)
        if len(cells_a):
            np.maximum.at(ztop, cells_a, bbox[items_a, 4])
        self._cell_ztop = ztop
        b = rc.BLOCK_OBJ
        nbx, nby = -(-nx // b), -(-ny // b)
        coarse = np.zeros((nby * b, nbx * b))
        coarse[:ny, :nx] = ztop.reshape(ny, nx)
        self._coarse_ztop = coarse.reshape(nby, b, nbx, b).max(axis=(1, 3))
        zmax = float(bbox[:, 4].max()) + 0.01 if len(bbox) else 0.0
        self._grid_meta = np.array([x0, y0, cs, nx, ny, max(zmax, 3.0)], np.float64)

    # ------------------------------------------------------------------ queries

    def set_ego_path(self, t_s: np.ndarray, xy_m: np.ndarray, clearance_m: float = 8.0) -> None:
        """Declares the simulated vehicle's own path, so that the traffic never drives through it.

        The moving vehicles follow their lanes without seeing the ego vehicle; from now on, at a query time t,
        those within ``clearance_m`` of the ego position at t (linearly interpolated) are left out of every ray
        cast of that time. Call it once after planning the drive; ``None`` arguments are not accepted.

        Args:
            t_s: (K,) increasing times.
            xy_m: (K, 2) ego positions at those times, world metres.
            clearance_m: radius around the ego vehicle kept free of moving vehicles.
        """
        t_s = np.asarray(t_s, np.float64).ravel()
        xy_m = np.asarray(xy_m, np.float64)
        if xy_m.shape != (len(t_s), 2) or len(t_s) < 1 or np.any(np.diff(t_s) <= 0):
            raise ValueError(f"set_ego_path: t_s {t_s.shape} increasing and xy_m {xy_m.shape} (K, 2) required")
        self._ego = (t_s, xy_m, float(clearance_m))
        self._dyn_cache = None

    def _dynamic(self, t_s: float | None, box_xy: tuple[np.ndarray, np.ndarray] | None, radius_m: float):
        """Kernel arrays of the moving vehicles at ``t_s`` (none for ``t_s=None``) within ``radius_m`` of the
        box (lo (2,), hi (2,)) of the ray origins. The vehicles' primitives at the last ``t_s`` are kept, since a
        sensor frame casts several batches at one time."""
        mv = self.moving
        if t_s is None or len(mv.s0_m) == 0:
            return _EMPTY_DYNAMIC
        key = float(t_s)
        cached = self._dyn_cache
        if cached is None or cached[0] != key:
            xy, yaw = mv.poses_at(key)
            keep = np.ones(len(yaw), bool)
            if self._ego is not None:
                et, exy, clear = self._ego
                ego = np.array([np.interp(key, et, exy[:, 0]), np.interp(key, et, exy[:, 1])])
                keep = np.hypot(*(xy - ego).T) > clear + 0.5 * mv.size_m[:, 0]
            xy, yaw, size, paint = xy[keep], yaw[keep], mv.size_m[keep], mv.rgb[keep]
            planes, tops = _car_planes(xy, yaw, size)
            v = len(yaw)
            geo = np.zeros((v, 2, 6))
            geo[:, :, 0] = np.arange(2 * v).reshape(v, 2) * 6
            geo[:, :, 1] = 6
            geo[:, :, 2:4] = xy[:, None, :]
            geo[:, :, 4] = 0.5 * tops
            geo[:, :, 5] = 0.5 * np.sqrt((size[:, None, 0] ** 2 + size[:, None, 1] ** 2) + tops**2)
            arrays = (
                geo.reshape(-1, 6),
                planes.reshape(-1, 4),
                np.tile(_CAR_KINDS.ravel(), v),
                np.repeat(paint.astype(np.float32), 2, axis=0),
                np.tile(np.array(_GLASS_RGB, np.float32), (2 * v, 1)),
            )
            cached = (key, arrays)
            self._dyn_cache = cached
        geo, planes, kinds, rgb, rgb2 = cached[1]
        if box_xy is not None:
            gap = np.maximum(np.maximum(box_xy[0] - geo[:, 2:4], geo[:, 2:4] - box_xy[1]), 0.0)
            sel = np.hypot(gap[:, 0], gap[:, 1]) <= radius_m + geo[:, 5]
            geo, rgb, rgb2 = geo[sel], rgb[sel], rgb2[sel]
        return geo, planes, kinds, rgb, rgb2

    def raycast(
        self, origins_world: np.ndarray, dirs_world: np.ndarray, max_range_m: float, t_s: float | None = None
    ) -> RayHits:
        """Nearest surface along each ray.

        Args:
            origins_world: (N, 3) ray origins, world metres (a broadcast view is fine).
            dirs_world: (N, 3) unit directions in the world frame.
            max_range_m: hits farther than this are reported as misses.
            t_s: time for the moving vehicles; ``None`` leaves them out (static scene only).

        Returns:
            :class:`RayHits` for the N rays.
        """
        o = np.asarray(origins_world, dtype=np.float64)
        d = np.ascontiguousarray(dirs_world, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise ValueError(f"raycast: origins {o.shape} and dirs {d.shape} must both be (N, 3)")
        n = len(d)
        # one origin broadcast to all rays (a sensor's centre): pass it once
        o = np.ascontiguousarray(o[:1] if n and o.strides[0] == 0 else o)
        box = (o[:, :2].min(axis=0), o[:, :2].max(axis=0)) if n else None
        dyn = self._dynamic(t_s, box, float(max_range_m))
        out_t = np.empty(n, np.float64)
        out_p = np.empty((n, 3), np.float64)
        out_n = np.empty((n, 3), np.float32)
        out_rgb = np.empty((n, 3), np.float32)
        out_mat = np.empty(n, np.uint8)
        out_refl = np.empty(n, np.float32)
        pr = self._prims
        rc.cast_rays(
            o,
            d,
            float(max_range_m),
            self._gmeta,
            self.ground_cls,
            self._raised,
            self._stripe,
            self.cls_height,
            self.cls_rgb,
            self.cls_material,
            self.cls_reflect,
            self.cls_noise,
            self._grid_meta,
            self._cell_start,
            self._cell_items,
            self._cell_ztop,
            self._coarse_ztop,
            pr["kind"],
            pr["geo"],
            pr["planes"],
            pr["plane_kind"],
            pr["plane_aux"],
            pr["shade"],
            pr["material"],
            pr["rgb"],
            pr["rgb2"],
            pr["aux"],
            *dyn,
            self._material_table,
            self._noise_seed,
            self._mk_meta,
            self._mk_start,
            self._mk_items,
            self._mk_seg,
            out_t,
            out_p,
            out_n,
            out_rgb,
            out_mat,
            out_refl,
        )
        return RayHits(out_t, out_p, out_n, out_rgb, out_mat, out_refl)

    def ground_albedo(self, xy_m: np.ndarray) -> np.ndarray:
        """Ground colour (the epoch's, with texture; objects ignored) at world points, (N, 2) -> (N, 3) float32."""
        return self._ground(xy_m)[2]

    def ground_class(self, xy_m: np.ndarray) -> np.ndarray:
        """:class:`~geoloc.sim.town.GroundClass` of the ground at world points, (N, 2) -> (N,) uint8."""
        return self._ground(xy_m)[0]

    def surface_height_m(self, xy_m: np.ndarray, include_objects: bool = False) -> np.ndarray:
        """Height of the ground (0, or the curb height on sidewalks and curbs) at world points, (N, 2) -> (N,).

        With ``include_objects`` the top of whatever is there (roofs, canopies, cars) by a ray cast downwards.
        """
        if include_objects:
            xy = np.asarray(xy_m, np.float64).reshape(-1, 2)
            top = float(self._grid_meta[5]) + 1.0
            o = np.column_stack([xy, np.full(len(xy), top)])
            d = np.broadcast_to(np.array([0.0, 0.0, -1.0]), o.shape)
            return top - self.raycast(o, d, top + 1.0).range_m
        return self._ground(xy_m)[1]

    def _ground(self, xy_m: np.ndarray):
        xy = np.ascontiguousarray(np.asarray(xy_m, np.float64).reshape(-1, 2))
        n = len(xy)
        cls_ = np.empty(n, np.uint8)
        h = np.empty(n, np.float64)
        rgb = np.empty((n, 3), np.float32)
        rc.ground_lookup(
            xy,
            self._gmeta,
            self.ground_cls,
            self._stripe,
            self.cls_height,
            self.cls_rgb,
            self.cls_noise,
            self._noise_seed,
            self._mk_meta,
            self._mk_start,
            self._mk_items,
            self._mk_seg,
            cls_,
            h,
            rgb,
        )
        return cls_, h, rgb
