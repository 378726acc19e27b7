"""Lidar and camera simulation by ray casting a simulated world.

- Lidar: a spinning multi-beam scanner (default like KITTI's Velodyne HDL-64E: 64 beams from +2 to -24.8 degrees,
  360 degrees, 120 m), with range noise, dropouts, intensity from the surface reflectance and the angle of
  incidence, and optionally the vehicle's motion within the sweep. Points are in the lidar frame at their firing
  time (raw, not de-skewed), ordered by column (azimuth) then beam, as in KITTI's ``.bin`` files.
- Cameras: one ray per pixel centre (``Intrinsics.unproject``: pinhole and MEI fisheye), shaded from the hit's
  albedo and normal by a sun and a sky (optional cast shadows), sky colour for misses, distance haze, then a
  camera response: white balance per drive, exposure varying smoothly over time, gamma, sensor noise. Each render
  also gives a depth image (distance along the camera's z axis; 0 where there is no surface).

Rays are cast by ``world.raycast`` (geoloc.sim.world); nothing here knows how the world is built. The per-pixel
shading is one numba kernel, and rays are rotated without BLAS: OpenBLAS's threads and numba's would otherwise
fight over the 2 cores (a 5x slow-down of whole frames was measured).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np
from numba import njit, prange

from geoloc.geometry import unit_from_azimuth_elevation
from geoloc.types import Camera, LidarScan, Rig

__all__ = [
    "LidarConfig",
    "CameraConfig",
    "SensorConfig",
    "CameraResponse",
    "CameraRender",
    "SensorFrame",
    "RayCaster",
    "lidar_beam_directions",
    "SensorSimulator",
]


class RayCaster(Protocol):
    """What the sensors need from a world (geoloc.sim.world.World provides it)."""

    def raycast(self, origins_world: np.ndarray, dirs_world: np.ndarray, max_range_m: float, t_s=None): ...


@dataclass
class LidarConfig:
    """Spinning multi-beam lidar.

    Attributes:
        n_beams: lasers, evenly spaced in elevation from ``elevation_max_deg`` down to ``elevation_min_deg``.
        n_azimuth: columns per revolution (the HDL-64E fires about 2000 per turn at 10 Hz; the default halves it
            for simulation speed).
        max_range_m, min_range_m: returns outside are dropped.
        range_sigma_m: white range noise.
        dropout_prob: probability that a return is lost regardless of range.
        far_dropout_prob: extra loss probability for a black surface at ``max_range_m`` (scales with
            (1 - reflectance) * (range / max_range)^2).
        intensity_sigma: noise of the intensity in [0, 1].
        motion_in_sweep: cast each column from the pose at its firing time (needs the per-column poses).
        sweep_period_s: one revolution; the column facing forward fires at the frame timestamp.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "n_beams": ">=1",
        "elevation_max_deg": "[-90, 90]",
        "elevation_min_deg": "[-90, 90]",
        "n_azimuth": ">=1",
        "max_range_m": ">0",
        "min_range_m": ">=0",
        "range_sigma_m": ">=0",
        "dropout_prob": "[0, 1]",
        "far_dropout_prob": "[0, 1]",
        "intensity_sigma": ">=0",
        "sweep_period_s": ">0",
    }

    n_beams: int = 64
    elevation_max_deg: float = 2.0
    elevation_min_deg: float = -24.8
    n_azimuth: int = 1024
    max_range_m: float = 120.0
    min_range_m: float = 1.5
    range_sigma_m: float = 0.02
    dropout_prob: float = 0.02
    far_dropout_prob: float = 0.3
    intensity_sigma: float = 0.02
    motion_in_sweep: bool = True
    sweep_period_s: float = 0.1


@dataclass
class CameraConfig:
    """Shading and camera response.

    Attributes:
        sun_azimuth_deg: yaw of the sun (east = 0, counter-clockwise), used when the world names no sun.
        sun_elevation_deg: elevation of the sun above the horizon, same condition.
        sun_rgb, ambient_rgb: linear radiance of the sun (on a surface facing it) and of the sky light.
        sky_horizon_rgb, sky_zenith_rgb: linear sky colours.
        haze_distance_m: distance at which 63 % of a surface's colour is replaced by the horizon colour.
        max_range_m: camera rays end here; a miss below the horizon shows the horizon colour (fully hazed
            ground), one above it the sky.
        shadows: cast a second ray towards the sun from every lit surface (about twice the ray casting).
        white_balance_sigma: log-normal spread of the per-drive gains of each colour channel.
        exposure_sigma: log-normal spread of the per-drive exposure.
        exposure_frame_sigma: spread of the smooth exposure variation over time (periods of 7 to 40 s).
        noise_sigma: sensor noise in [0, 1] units, before quantisation.
        gamma: display gamma.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "sun_elevation_deg": "[-90, 90]",
        "sun_rgb": ">=0",
        "ambient_rgb": ">=0",
        "sky_horizon_rgb": ">=0",
        "sky_zenith_rgb": ">=0",
        "haze_distance_m": ">0",
        "max_range_m": ">0",
        "white_balance_sigma": ">=0",
        "exposure_sigma": ">=0",
        "exposure_frame_sigma": ">=0",
        "noise_sigma": ">=0",
        "gamma": ">0",
    }

    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 40.0
    sun_rgb: list[float] = field(default_factory=lambda: [1.05, 1.0, 0.92])
    ambient_rgb: list[float] = field(default_factory=lambda: [0.33, 0.36, 0.42])
    sky_horizon_rgb: list[float] = field(default_factory=lambda: [0.72, 0.80, 0.90])
    sky_zenith_rgb: list[float] = field(default_factory=lambda: [0.22, 0.38, 0.70])
    haze_distance_m: float = 200.0
    max_range_m: float = 300.0
    shadows: bool = True
    white_balance_sigma: float = 0.06
    exposure_sigma: float = 0.15
    exposure_frame_sigma: float = 0.08
    noise_sigma: float = 0.01
    gamma: float = 2.2


@dataclass
class SensorConfig:
    """Lidar and camera simulation settings."""

    lidar: LidarConfig = field(default_factory=LidarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)


@dataclass(frozen=True, eq=False)
class CameraResponse:
    """Per-drive camera response: white balance gains and an exposure that varies smoothly over time.

    Attributes:
        wb_gains: linear gains of R, G, B, shape (3,).
        exposure_gain: per-drive base gain.
        frame_sigma: amplitude (in log gain) of the variation over time.
        periods_s, phases_rad: two sinusoids that make the variation, shape (2,) each.
    """

    wb_gains: np.ndarray
    exposure_gain: float
    frame_sigma: float
    periods_s: np.ndarray
    phases_rad: np.ndarray

    @staticmethod
    def sample(cfg: CameraConfig, rng: np.random.Generator) -> CameraResponse:
        """Draws a drive's response."""
        return CameraResponse(
            wb_gains=np.exp(rng.normal(0.0, cfg.white_balance_sigma, 3)),
            exposure_gain=float(np.exp(rng.normal(0.0, cfg.exposure_sigma))),
            frame_sigma=cfg.exposure_frame_sigma,
            periods_s=rng.uniform(7.0, 40.0, 2),
            phases_rad=rng.uniform(0.0, 2.0 * np.pi, 2),
        )

    def gain_at(self, t_s: float) -> np.ndarray:
        """Linear gains of R, G, B at time ``t_s``, shape (3,)."""
        wave = np.sin(2.0 * np.pi * t_s / self.periods_s + self.phases_rad).sum() / np.sqrt(2.0)
        return self.wb_gains * self.exposure_gain * np.exp(self.frame_sigma * wave)


@dataclass(frozen=True, eq=False)
class CameraRender:
    """One rendered camera image.

    Attributes:
        rgb: shape (H, W, 3) uint8.
        depth_m: shape (H, W) float32, distance along the camera's z axis to the surface seen; 0 for sky and
            pixels outside a fisheye's lens circle.
    """

    rgb: np.ndarray
    depth_m: np.ndarray


@dataclass(frozen=True, eq=False)
class SensorFrame:
    """All sensors of one frame: camera name -> render, and the lidar scan."""

    cameras: Mapping[str, CameraRender]
    scan: LidarScan


def lidar_beam_directions(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit firing directions of one revolution, in the lidar frame (x forward, y left, z up).

    Columns start behind the sensor and turn clockwise seen from above (as the HDL-64E spins), so the forward
    column is in the middle of the sweep.

    Returns:
        dirs_lidar: shape (n_azimuth * n_beams, 3), column-major (all beams of column 0, then column 1, ...).
        column_time_offset_s: firing time of each column relative to the frame timestamp, shape (n_azimuth,).
    """
    if cfg.n_beams < 1 or cfg.n_azimuth < 1:
        raise ValueError(f"lidar: n_beams and n_azimuth must be >= 1, got {cfg.n_beams}, {cfg.n_azimuth}")
    if not cfg.max_range_m > cfg.min_range_m >= 0.0:
        raise ValueError(f"lidar: need max_range_m > min_range_m >= 0, got {cfg.max_range_m}, {cfg.min_range_m}")
    frac = (np.arange(cfg.n_azimuth) + 0.5) / cfg.n_azimuth
    azimuth = np.pi - 2.0 * np.pi * frac
    elevation = np.deg2rad(np.linspace(cfg.elevation_max_deg, cfg.elevation_min_deg, cfg.n_beams))
    az, el = np.meshgrid(azimuth, elevation, indexing="ij")
    dirs = unit_from_azimuth_elevation(az, el).reshape(-1, 3)
    return dirs, (frac - 0.5) * cfg.sweep_period_s


@dataclass(frozen=True, eq=False)
class _CameraRays:
    camera: Camera
    rays_cam: np.ndarray  # (M, 3) unit rays of the valid pixels
    pixel_index: np.ndarray  # (M,) flat pixel index of each ray


class SensorSimulator:
    """Renders the rig's cameras and lidar from a world.

    Args:
        world: anything with ``raycast`` (geoloc.sim.world.World); its ``sun_dir_world`` is used when present.
        rig: the sensor rig.
        cfg: sensor settings.
    """

    def __init__(self, world: RayCaster, rig: Rig, cfg: SensorConfig | None = None):
        self.world = world
        self.rig = rig
        self.cfg = cfg or SensorConfig()
        self._lidar_dirs, self._column_dt_s = lidar_beam_directions(self.cfg.lidar)
        self._rays = {}
        for cam in rig.cameras:
            intr = cam.intrinsics
            v, u = np.mgrid[0 : intr.height_px, 0 : intr.width_px]
            rays, valid = intr.unproject(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64))
            self._rays[cam.name] = _CameraRays(cam, rays[valid], np.flatnonzero(valid))
        c = self.cfg.camera
        self._gamma_lut = np.round(np.linspace(0.0, 1.0, 16384) ** (1.0 / c.gamma) * 255.0).astype(np.uint8)
        self._shading_params = np.array(
            [*c.sun_rgb, *c.ambient_rgb, *c.sky_horizon_rgb, *c.sky_zenith_rgb, c.haze_distance_m, c.max_range_m]
        )
        sun = getattr(world, "sun_dir_world", None)
        if sun is None:
            az, el = np.deg2rad(c.sun_azimuth_deg), np.deg2rad(c.sun_elevation_deg)
            sun = unit_from_azimuth_elevation(az, el)
        self.sun_dir_world = np.asarray(sun, float) / np.linalg.norm(sun)

    @property
    def column_time_offsets_s(self) -> np.ndarray:
        """Firing time of each lidar column relative to the frame timestamp, shape (n_azimuth,)."""
        return self._column_dt_s

    # ------------------------------------------------------------ lidar

    def simulate_lidar(
        self,
        T_world_body: np.ndarray,
        t_s: float,
        rng: np.random.Generator,
        T_world_body_columns: np.ndarray | None = None,
    ) -> LidarScan:
        """One lidar sweep.

        Args:
            T_world_body: pose at the frame timestamp, shape (4, 4).
            t_s: frame timestamp (moving objects of the world are placed at it).
            rng: noise source.
            T_world_body_columns: poses at each column's firing time (``t_s + column_time_offsets_s``), shape
                (n_azimuth, 4, 4); used when ``motion_in_sweep`` is on, else ignored.

        Returns:
            The scan, points in the lidar frame of their firing time.
        """
        cfg = self.cfg.lidar
        nb = cfg.n_beams
        T_body_lidar = self.rig.T_body_lidar
        if cfg.motion_in_sweep and T_world_body_columns is not None:
            if T_world_body_columns.shape != (cfg.n_azimuth, 4, 4):
                raise ValueError(
                    f"T_world_body_columns: expected shape ({cfg.n_azimuth}, 4, 4), got {T_world_body_columns.shape}"
                )
            T_wl = T_world_body_columns @ T_body_lidar
            dirs = self._lidar_dirs.reshape(cfg.n_azimuth, nb, 3)
            dirs_world = np.einsum("kij,kbj->kbi", T_wl[:, :3, :3], dirs).reshape(-1, 3)
            origins = np.repeat(T_wl[:, :3, 3], nb, axis=0)
        else:
            T_wl = T_world_body @ T_body_lidar
            dirs_world = _rotate(T_wl[:3, :3], self._lidar_dirs)
            origins = np.broadcast_to(T_wl[:3, 3], dirs_world.shape)
        hits = self.world.raycast(origins, dirs_world, cfg.max_range_m, t_s=t_s)
        rng_m = np.asarray(hits.range_m, np.float64)
        refl = np.asarray(hits.reflectance, np.float64)
        n = len(rng_m)
        noisy = rng_m + rng.normal(0.0, cfg.range_sigma_m, n)
        p_drop = cfg.dropout_prob + cfg.far_dropout_prob * (1.0 - np.clip(refl, 0, 1)) * np.square(
            np.minimum(np.nan_to_num(rng_m, posinf=cfg.max_range_m), cfg.max_range_m) / cfg.max_range_m
        )
        u = rng.random(n)
        keep = np.isfinite(rng_m) & (rng_m <= cfg.max_range_m) & (noisy >= cfg.min_range_m) & (u >= p_drop)
        cos_inc = np.abs(np.einsum("ij,ij->i", np.asarray(hits.normal_world, np.float64), dirs_world))
        intensity = np.clip(refl * (0.35 + 0.65 * cos_inc) + rng.normal(0.0, cfg.intensity_sigma, n), 0.0, 1.0)
        points = self._lidar_dirs[keep] * noisy[keep, None]
        return LidarScan(points.astype(np.float32), intensity[keep].astype(np.float32), float(t_s))

    # ------------------------------------------------------------ cameras

    def render_camera(
        self,
        name: str,
        T_world_body: np.ndarray,
        t_s: float,
        response: CameraResponse,
        rng: np.random.Generator,
    ) -> CameraRender:
        """Renders one camera of the rig.

        Args:
            name: camera name (e.g. ``cam_0``).
            T_world_body: vehicle pose, shape (4, 4).
            t_s: time (moving objects, exposure).
            response: the drive's camera response.
            rng: sensor noise source.
        """
        if name not in self._rays:
            raise KeyError(f"rig has no camera {name!r}; it has {list(self._rays)}")
        cr = self._rays[name]
        c = self.cfg.camera
        intr = cr.camera.intrinsics
        h, w = intr.height_px, intr.width_px
        T_wc = T_world_body @ cr.camera.T_body_cam
        dirs = _rotate(T_wc[:3, :3], cr.rays_cam)
        origins = np.broadcast_to(T_wc[:3, 3], dirs.shape)
        hits = self.world.raycast(origins, dirs, c.max_range_m, t_s=t_s)
        rng_m = np.asarray(hits.range_m, np.float64)
        normal = np.asarray(hits.normal_world, np.float32)
        sun = self.sun_dir_world
        lit = rng_m <= c.max_range_m
        if c.shadows:  # a ray towards the sun from every lit surface point
            lit &= np.einsum("ij,j->i", normal, sun.astype(np.float32)) > 0.0
            idx = np.flatnonzero(lit)
            p = hits.point_world_m[idx] + 0.05 * normal[idx]
            sh = self.world.raycast(p, np.broadcast_to(sun, p.shape), 150.0, t_s=t_s)
            lit[idx[np.isfinite(sh.range_m)]] = False
        noise = rng.standard_normal((len(dirs), 3), dtype=np.float32)
        rgb_valid = np.empty((len(dirs), 3), np.uint8)
        depth_valid = np.empty(len(dirs), np.float32)
        _shade(dirs, cr.rays_cam[:, 2], rng_m, normal, np.asarray(hits.albedo_rgb, np.float32), lit, sun,
               self._shading_params, response.gain_at(t_s), noise, float(c.noise_sigma), self._gamma_lut,
               rgb_valid, depth_valid)  # fmt: skip
        rgb = np.zeros((h * w, 3), np.uint8)
        rgb[cr.pixel_index] = rgb_valid
        depth = np.zeros(h * w, np.float32)
        depth[cr.pixel_index] = depth_valid
        return CameraRender(rgb.reshape(h, w, 3), depth.reshape(h, w))

    def render_frame(
        self,
        T_world_body: np.ndarray,
        t_s: float,
        response: CameraResponse,
        rng: np.random.Generator,
        T_world_body_columns: np.ndarray | None = None,
    ) -> SensorFrame:
        """Every camera and the lidar at one frame; see :meth:`render_camera` and :meth:`simulate_lidar`."""
        cams = {c.name: self.render_camera(c.name, T_world_body, t_s, response, rng) for c in self.rig.cameras}
        scan = self.simulate_lidar(T_world_body, t_s, rng, T_world_body_columns)
        return SensorFrame(cams, scan)


@njit(cache=True, parallel=True, fastmath=True)
def _shade(dirs, ray_z, range_m, normal, albedo, lit, sun, params, gain, noise, noise_sigma, lut, out_rgb, out_depth):
    """Pixel colours and depths from ray hits (see :class:`CameraConfig`; ``params`` packs its colours).

    Surfaces: albedo x (ambient sky light, stronger on up-facing surfaces + sun x max(0, n.s) where lit), hazed
    towards the horizon colour with distance. Misses: the sky from horizon to zenith with a glow around the sun,
    or the horizon colour below the horizon (far ground beyond the range). Then gain, noise, gamma look-up.
    """
    n_lut = len(lut) - 1
    haze_m, max_range_m = params[12], params[13]
    for i in prange(len(range_m)):
        r = range_m[i]
        col = np.empty(3, np.float32)
        if r <= max_range_m:
            ndl = normal[i, 0] * sun[0] + normal[i, 1] * sun[1] + normal[i, 2] * sun[2]
            ndl = ndl if lit[i] and ndl > 0.0 else 0.0
            fog = np.exp(-r / haze_m)
            amb = 0.75 + 0.25 * normal[i, 2]
            for ch in range(3):
                light = params[3 + ch] * amb + params[ch] * ndl
                col[ch] = albedo[i, ch] * light * fog + params[6 + ch] * (1.0 - fog)
            out_depth[i] = r * ray_z[i]
        else:
            dz = dirs[i, 2]
            up = np.sqrt(dz) if dz > 0.0 else 0.0
            glow = 0.0
            if dz > 0.0:
                cs = dirs[i, 0] * sun[0] + dirs[i, 1] * sun[1] + dz * sun[2]
                glow = 0.6 * max(cs, 0.0) ** 32
            for ch in range(3):
                col[ch] = params[6 + ch] + (params[9 + ch] - params[6 + ch]) * up + glow * params[ch]
            out_depth[i] = 0.0
        for ch in range(3):
            v = col[ch] * gain[ch] + noise_sigma * noise[i, ch]
            code = int(v * n_lut + 0.5)
            out_rgb[i, ch] = lut[min(max(code, 0), n_lut)]


@njit(cache=True)
def _rotate(R, v):
    """``v @ R.T`` for (N, 3) vectors, without BLAS (whose threads fight numba's for 2 cores)."""
    out = np.empty((len(v), 3))
    for i in range(len(v)):
        for r in range(3):
            out[i, r] = R[r, 0] * v[i, 0] + R[r, 1] * v[i, 1] + R[r, 2] * v[i, 2]
    return out
