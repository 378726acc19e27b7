"""A whole simulated drive: town -> world -> route -> motion -> IMU -> sensor frames -> KITTI-360 layout on disk.

:func:`simulate_drive` writes, under ``out_dir``::

    calibration/, data_2d_raw/, data_3d_raw/, data_poses/, data_poses_oxts/   KITTI-360 layout (Kitti360Writer)
    data_poses_oxts/data_poses/<seq>/imu.csv     the 100 Hz IMU (generic CSV; readers prefer it over OXTS)
    data_2d_depth/<seq>/image_0i/<10 digits>.png  optional depth images (uint16 millimetres, 0 = none)
    aerial/                                     XYZ tiles of the aerial epoch covering the drive with a margin
    town.json                                   seed, style, geo anchor, generator versions, counts
    simulation.yaml                             the full SimulationConfig that made the drive
    preview.png                                 aerial image + route, a camera mosaic, that frame's lidar

Ground truth and IMU keep their full rates (10 Hz frames, 100 Hz IMU); sensor frames are rendered for every
``render_every``-th frame only. Every random draw comes from generators seeded by ``(seed, purpose[, frame])``,
so the same config gives the same bytes, and an interrupted run resumes by skipping frames whose files all
exist (``simulation.yaml`` must match).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np

from geoloc.aerial.crop import AerialCrop
from geoloc.aerial.tiles import TileSource
from geoloc.config import load_config, to_yaml
from geoloc.geo import LocalFrame
from geoloc.io.atomic import write_bytes_atomic, write_text_atomic
from geoloc.io.images import read_image
from geoloc.io.kitti360 import FISHEYE_CAMERAS, PERSPECTIVE_CAMERAS, Kitti360Paths
from geoloc.io.kitti360_write import Kitti360Writer
from geoloc.io.kitti_common import read_velodyne_bin
from geoloc.progress import progress_bar
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
from geoloc.sim.motion import SpeedProfileConfig, VehicleMotion, motion_along_path
from geoloc.sim.rig import BODY_HEIGHT_M, RigConfig, build_rig
from geoloc.sim.route import Route, RouteConfig, plan_route
from geoloc.sim.sensors import CameraResponse, SensorConfig, SensorFrame, SensorSimulator
from geoloc.sim.town import STYLES, Town, generate_town, load_town_config
from geoloc.types import LidarScan, Rig

__all__ = [
    "SIMULATOR_VERSION",
    "AerialConfig",
    "SimulationConfig",
    "SimulationResult",
    "load_simulation_config",
    "plan_drive",
    "simulate_drive",
    "ensure_drive",
    "compose_preview",
    "lidar_top_view",
]

log = logging.getLogger(__name__)

#: Bumped whenever the same config would give different files.
SIMULATOR_VERSION = "sim-1"

# purposes of the seeded random generators (one stream each, independent of each other and of the order)
_RNG_ROUTE, _RNG_SPEED, _RNG_IMU, _RNG_CAMERA, _RNG_FRAME, _RNG_AERIAL = range(6)


@dataclass
class AerialConfig:
    """Aerial tiles of the drive's town.

    Attributes:
        enabled: write the tiles (off: no aerial/ folder and no aerial panel in the preview).
        zoom: XYZ zoom (19: about 0.2 m per pixel at 49 N; 20: 0.1 m).
        margin_m: extra ground around the route's bounding box.
        format: tile format, ``jpg`` or ``png``.
        jpeg_quality: JPEG quality of the simulated source imagery (its compression artefacts).
        misregistration_m: shift of the whole orthophoto in a random direction (0 = exact).
        supersample: sub-samples per pixel along each axis.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "zoom": "[0, 30]",
        "margin_m": ">=0",
        "jpeg_quality": "[1, 100]",
        "misregistration_m": ">=0",
        "supersample": ">=1",
    }

    enabled: bool = True
    zoom: int = 19
    margin_m: float = 100.0
    format: str = "jpg"
    jpeg_quality: int = 70
    misregistration_m: float = 0.0
    supersample: int = 2


@dataclass
class SimulationConfig:
    """Everything that makes a simulated drive (schema of ``configs/sim/default.yaml``).

    Attributes:
        seed: the one seed (town, route, motion, noise, rendering).
        style: town style (``urban``, ``suburban``, ``rural``).
        duration_s: length of the drive (30 s to 30 min).
        sequence: KITTI-360 sequence folder name.
        start_unix_s: timestamp of the first frame, seconds since the Unix epoch (UTC).
        frame_rate_hz: ground truth, OXTS and frame rate (KITTI-360: 10 Hz).
        render_every: render sensor frames for every k-th frame only (1 = all).
        write_depth: also write the cameras' depth images (data_2d_depth/, uint16 mm).
        preview: write preview.png.
        town_overrides: ``key=value`` overrides of the style's TownConfig (e.g. ``size_m=600``).
        rig, sensors, route, speed, imu, aerial: the parts' configs.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "duration_s": "[1, 3600]",
        "frame_rate_hz": "[0.5, 100]",
        "render_every": ">=1",
    }

    seed: int = 0
    style: str = "suburban"
    duration_s: float = 60.0
    sequence: str = "2013_05_28_drive_0000_sync"
    start_unix_s: float = 1369735200.0
    frame_rate_hz: float = 10.0
    render_every: int = 1
    write_depth: bool = False
    preview: bool = True
    town_overrides: list[str] = field(default_factory=list)
    rig: RigConfig = field(default_factory=RigConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
    speed: SpeedProfileConfig = field(default_factory=SpeedProfileConfig)
    imu: ImuNoiseConfig = field(default_factory=ImuNoiseConfig)
    aerial: AerialConfig = field(default_factory=AerialConfig)

    def validate(self) -> None:
        """Raises ValueError naming the first field that is out of range."""
        if self.style not in STYLES:
            raise ValueError(f"style={self.style!r}: expected one of {STYLES}")
        if not 1.0 <= self.duration_s <= 3600.0:
            raise ValueError(f"duration_s={self.duration_s}: expected 1 to 3600 s (30 s to 30 min is the design range)")
        if self.render_every < 1:
            raise ValueError(f"render_every={self.render_every}: must be >= 1")
        if not 0.5 <= self.frame_rate_hz <= 100.0:
            raise ValueError(f"frame_rate_hz={self.frame_rate_hz}: expected 0.5 to 100 Hz")
        if self.rig.kind != "kitti360":
            raise ValueError(
                f"rig.kind={self.rig.kind!r}: a drive is written in the KITTI-360 layout, which holds the kitti360 "
                "rig (image_00/01 pinhole, image_02/03 MEI); other rigs are for SensorSimulator in memory"
            )
        if self.imu.rate_hz < self.frame_rate_hz:
            raise ValueError(f"imu.rate_hz={self.imu.rate_hz}: must be at least frame_rate_hz={self.frame_rate_hz}")


def load_simulation_config(
    path: str | Path | None = "sim/default.yaml", overrides: Sequence[str] = ()
) -> SimulationConfig:
    """Loads and validates a simulation config (schema defaults, YAML, then ``key=value`` overrides)."""
    cfg = load_config(SimulationConfig, path, list(overrides))
    try:
        cfg.validate()
    except ValueError as e:
        where = f"{path} with overrides {list(overrides)}" if overrides else f"{path}"
        raise ValueError(f"{where}: {e}") from e
    return cfg


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """What :func:`simulate_drive` made.

    Attributes:
        root: the output folder (KITTI-360 root).
        sequence: sequence name.
        n_frames: ground-truth frames (10 Hz).
        rendered_frames: indices of the frames with sensor data.
        skipped_frames: rendered frames that were already on disk (resumed run).
        route_length_m: length of the planned route (the drive ends where ``duration_s`` does).
        driven_length_m: distance actually driven in ``duration_s``.
        town: the town.
        motion: the true motion at the IMU rate (times from 0).
    """

    root: Path
    sequence: str
    n_frames: int
    rendered_frames: tuple[int, ...]
    skipped_frames: tuple[int, ...]
    route_length_m: float
    driven_length_m: float
    town: Town
    motion: VehicleMotion


def _rng(seed: int, purpose: int, *more: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x51D0, purpose, *more])


def _height_fn(x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    # flat towns (ground at z = 0): the body origin rides BODY_HEIGHT_M above the road
    return np.full(np.shape(x_m), BODY_HEIGHT_M)


def plan_drive(town: Town, cfg: SimulationConfig) -> tuple[Route, VehicleMotion]:
    """The route and the true motion (at the IMU rate, times from 0 to ``duration_s``) of a drive.

    Routes are planned longer until the motion along them lasts ``duration_s``; the motion is then cut there.
    """
    rng_route, rng_speed = _rng(cfg.seed, _RNG_ROUTE), _rng(cfg.seed, _RNG_SPEED)
    length_m = max(cfg.duration_s * cfg.speed.cruise_speed_mps * 1.1, 150.0)
    rate = cfg.imu.rate_hz
    for _ in range(8):
        route = plan_route(town.roads, length_m, rng_route, cfg.route)
        motion = motion_along_path(route.path_xy_m, cfg.speed, rng_speed, rate, 0.0, route.stops_m, _height_fn)
        if motion.duration_s >= cfg.duration_s:
            n = int(math.floor(cfg.duration_s * rate + 1e-9)) + 1
            return route, motion.at(np.arange(n) / rate)
        length_m *= 1.3 * cfg.duration_s / max(motion.duration_s, 1.0)
    raise RuntimeError(f"plan_drive: could not plan a {cfg.duration_s} s drive in town seed {cfg.seed}")


# ---------------------------------------------------------------- the drive


def _frame_times_s(cfg: SimulationConfig) -> np.ndarray:
    n = int(math.floor(cfg.duration_s * cfg.frame_rate_hz + 1e-9)) + 1
    return np.arange(n) / cfg.frame_rate_hz


def _depth_png(depth_m: np.ndarray) -> bytes:
    """KITTI depth-map encoding: uint16 = depth_m * 256 (so at most 256 m), 0 = no depth."""
    d = np.clip(np.round(depth_m.astype(np.float64) * 256.0), 0, 65535).astype(np.uint16)
    ok, png = cv2.imencode(".png", d, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("depth PNG encoding failed")
    return png.tobytes()


def _frame_files(paths: Kitti360Paths, rig: Rig, index: int) -> list[Path]:
    """The scan, then the image of each camera of frame ``index``."""
    files = [paths.velodyne_dir / "data" / f"{index:010d}.bin"]
    files += [paths.image_data_dir(c.name) / f"{index:010d}.png" for c in rig.cameras]
    return files


def _depth_path(out_dir: Path, sequence: str, camera: str, index: int) -> Path:
    return out_dir / "data_2d_depth" / sequence / _KITTI_FOLDER[camera] / f"{index:010d}.png"


def _check_resume(out_dir: Path, cfg_yaml: str) -> bool:
    """True when ``out_dir`` holds an earlier run of the same config; error when it holds another one."""
    prev = out_dir / "simulation.yaml"
    if not prev.is_file():
        if out_dir.is_dir() and any(out_dir.iterdir()):
            raise ValueError(f"{out_dir}: not empty and holds no simulation.yaml; choose an empty or new folder")
        return False
    if prev.read_text() != cfg_yaml:
        raise ValueError(f"{prev}: the folder holds a drive of another config; choose another --out")
    return True


def _imu_period_s(imu) -> float:
    return float(np.median(np.diff(imu.t_s))) if len(imu.t_s) > 1 else 0.0


def simulate_drive(out_dir: str | Path, cfg: SimulationConfig, progress: bool = True) -> SimulationResult:
    """Simulates a drive and writes it (see the module docstring for the layout).

    Args:
        out_dir: output folder: empty, new, or an interrupted run of the same config (resumed).
        cfg: the simulation config.
        progress: show progress bars.

    Returns:
        A summary of what was made.

    Raises:
        ValueError: a bad config, or an output folder that holds something else.
    """
    from geoloc.sim.world import World, render_aerial_tiles  # the world engine is the heaviest import

    cfg.validate()
    out_dir = Path(out_dir)
    cfg_yaml = to_yaml(cfg)
    resuming = _check_resume(out_dir, cfg_yaml)
    write_text_atomic(out_dir / "simulation.yaml", cfg_yaml)

    town = generate_town(cfg.seed, load_town_config(cfg.style, cfg.town_overrides))
    route, motion = plan_drive(town, cfg)
    rig = build_rig(cfg.rig)
    imu = simulate_imu(motion, rig.T_body_imu, cfg.imu, _rng(cfg.seed, _RNG_IMU))

    t_rel_s = _frame_times_s(cfg)
    gt = motion.at(t_rel_s)
    T_world_body = gt.T_world_body
    rendered = tuple(range(0, len(t_rel_s), cfg.render_every))
    t0 = cfg.start_unix_s

    world = World.from_town(town, epoch="drive", seed=cfg.seed)
    sim = SensorSimulator(world, rig, cfg.sensors)
    response = CameraResponse.sample(cfg.sensors.camera, _rng(cfg.seed, _RNG_CAMERA))
    paths = Kitti360Paths(out_dir, cfg.sequence)
    skipped = []
    with Kitti360Writer(out_dir, cfg.sequence, rig, town.anchor) as writer:
        writer.write_calibration()
        bar = progress_bar(rendered, desc=f"simulate {cfg.sequence}", unit="frame", enabled=progress)
        for k in bar:
            t_k = float(t0 + t_rel_s[k])
            files = _frame_files(paths, rig, k)
            done = files + (
                [_depth_path(out_dir, cfg.sequence, c.name, k) for c in rig.cameras] if cfg.write_depth else []
            )
            if resuming and all(f.is_file() for f in done):
                # done earlier: rewrite the same bytes through the writer, which records the timestamps
                images = {c.name: read_image(f) for c, f in zip(rig.cameras, files[1:], strict=True)}
                writer.write_frame(k, t_k, images, read_velodyne_bin(files[0], t_k))
                skipped.append(k)
                continue
            frame = _render(sim, motion, T_world_body[k], float(t_rel_s[k]), response, _rng(cfg.seed, _RNG_FRAME, k))
            if cfg.write_depth:
                for name, render in frame.cameras.items():
                    write_bytes_atomic(_depth_path(out_dir, cfg.sequence, name, k), _depth_png(render.depth_m))
            scan = LidarScan(frame.scan.points_lidar, frame.scan.intensity, t_k)
            writer.write_frame(k, t_k, {n: r.rgb for n, r in frame.cameras.items()}, scan)
        # OXTS and poses at the frame rate, the IMU at its own rate. OXTS's accelerations and rates are the same
        # (noisy, biased) IMU's readings at the frame times, as a real OXTS logs its IMU at 10 Hz: instantaneous
        # samples, not averages (the 10 Hz OXTS as the IMU, the paper's setting, gets a real IMU's errors)
        j = np.clip(np.searchsorted(imu.t_s, t_rel_s - 0.5 * _imu_period_s(imu)), 0, len(imu.t_s) - 1)
        writer.write_oxts(t0 + t_rel_s, T_world_body, gt.velocity_world_mps, imu.accel_mps2[j],
                          imu.gyro_radps[j])  # fmt: skip
        writer.write_poses(np.arange(len(t_rel_s)), T_world_body)
        writer.write_imu_csv(type(imu)(imu.t_s + t0, imu.accel_mps2, imu.gyro_radps))

    aerial_dir = out_dir / "aerial"
    # layout.json is written after the last tile: a resumed run keeps finished tiles
    if cfg.aerial.enabled and not (resuming and (aerial_dir / "layout.json").is_file()):
        a = cfg.aerial
        bounds = _route_bounds_m(gt, a.margin_m)
        aerial_world = World.from_town(town, epoch="aerial", seed=cfg.seed)
        render_aerial_tiles(aerial_world, aerial_dir, bounds, a.zoom, a.format, None, a.jpeg_quality,
                            a.misregistration_m, _rng(cfg.seed, _RNG_AERIAL), a.supersample, progress)  # fmt: skip
    write_text_atomic(
        out_dir / "town.json", json.dumps(_town_json(town, cfg, route, motion), indent=2, sort_keys=True) + "\n"
    )
    if cfg.preview and rendered:
        k = rendered[len(rendered) // 2]
        files = _frame_files(paths, rig, k)
        images = {c.name: read_image(f) for c, f in zip(rig.cameras, files[1:], strict=True)}
        scan = read_velodyne_bin(files[0], float(t0 + t_rel_s[k]))
        tiles = TileSource(aerial_dir) if cfg.aerial.enabled else None
        path = gt.position_world_m[:, :2]
        preview = compose_preview(tiles, LocalFrame(town.anchor), path, T_world_body[k], images, scan)
        ok, png = cv2.imencode(".png", cv2.cvtColor(preview, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6])
        if not ok:
            raise ValueError(f"{out_dir / 'preview.png'}: PNG encoding failed")
        write_bytes_atomic(out_dir / "preview.png", png.tobytes())
    return SimulationResult(
        out_dir, cfg.sequence, len(t_rel_s), rendered, tuple(skipped), route.length_m, _driven_m(motion), town, motion
    )


def ensure_drive(
    out_dir: str | Path, seed: int, style: str, duration_s: float, progress: bool = False
) -> SimulationConfig:
    """The drive of town ``seed`` (``style``) at ``out_dir``, simulated with sim/default.yaml, ``duration_s`` of
    driving and one rendered frame a second (no preview) unless it is already there (``town.json``, written last);
    as the demo and the benchmarks make their drives.

    Returns:
        the simulation config.
    """
    cfg = load_simulation_config(
        "sim/default.yaml",
        [f"seed={seed}", f"style={style}", f"duration_s={duration_s}", "render_every=10", "preview=false"],
    )
    if not (Path(out_dir) / "town.json").is_file():
        log.info("simulating a %s town (seed %d), %.0f s of driving, one rendered frame a second", style, seed,
                 duration_s)  # fmt: skip
        simulate_drive(out_dir, cfg, progress=progress)
    return cfg


_KITTI_FOLDER = {**PERSPECTIVE_CAMERAS, **FISHEYE_CAMERAS}


def _render(
    sim: SensorSimulator,
    motion: VehicleMotion,
    T_world_body: np.ndarray,
    t_s: float,
    response: CameraResponse,
    rng: np.random.Generator,
) -> SensorFrame:
    columns = None
    if sim.cfg.lidar.motion_in_sweep:
        t_col = np.clip(t_s + sim.column_time_offsets_s, motion.t_s[0], motion.t_s[-1])
        t_unique, inverse = np.unique(t_col, return_inverse=True)  # clipped at the drive's ends
        columns = motion.at(t_unique).T_world_body[inverse]
    return sim.render_frame(T_world_body, t_s, response, rng, columns)


def _route_bounds_m(driven: VehicleMotion, margin_m: float) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the driven part of the route plus a margin, world metres."""
    xy = driven.position_world_m[:, :2]
    lo, hi = xy.min(axis=0) - margin_m, xy.max(axis=0) + margin_m
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _driven_m(motion: VehicleMotion) -> float:
    return float(np.sum(np.linalg.norm(np.diff(motion.position_world_m, axis=0), axis=1)))


def _town_json(town: Town, cfg: SimulationConfig, route: Route, motion: VehicleMotion) -> dict:
    d = town.describe()
    d.update(
        simulator_version=SIMULATOR_VERSION,
        sequence=cfg.sequence,
        duration_s=cfg.duration_s,
        route={
            "planned_length_m": round(route.length_m, 3),
            "driven_length_m": round(_driven_m(motion), 3),
            "roads": len(route.edges),
            "stops": int(np.sum(route.stops_m <= _driven_m(motion))),
        },
        aerial={"dir": "aerial", "zoom": cfg.aerial.zoom, "format": cfg.aerial.format},
    )
    return d


# ---------------------------------------------------------------- preview


def _label(img: np.ndarray, text: str) -> None:
    """Writes ``text`` on a dark box in the top-left corner of ``img`` (in place)."""
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
    cv2.rectangle(img, (0, 0), (w + 8, h + base + 6), (0, 0, 0), -1)
    cv2.putText(img, text, (4, h + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)


def _fit(img: np.ndarray, width_px: int, label: str) -> np.ndarray:
    rgb = img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
    h = max(int(round(rgb.shape[0] * width_px / rgb.shape[1])), 1)
    out = np.ascontiguousarray(cv2.resize(rgb, (width_px, h), interpolation=cv2.INTER_AREA))
    _label(out, label)
    return out


def _pad_to(img: np.ndarray, height_px: int, width_px: int) -> np.ndarray:
    return np.pad(img, ((0, height_px - img.shape[0]), (0, width_px - img.shape[1]), (0, 0)))


def lidar_top_view(scan: LidarScan, size_px: int = 560, extent_m: float = 80.0) -> np.ndarray:
    """A scan seen from above in its own frame (x forward = up in the image), coloured by height.

    Args:
        scan: points in the lidar frame.
        size_px: output width = height.
        extent_m: side of the square shown, metres, centred on the sensor.

    Returns:
        RGB uint8 image, shape (size_px, size_px, 3).
    """
    img = np.full((size_px, size_px, 3), 16, np.uint8)
    p = scan.points_lidar.astype(np.float64)
    mpp = extent_m / size_px
    u = np.round((size_px - 1) / 2 - p[:, 1] / mpp).astype(int)
    v = np.round((size_px - 1) / 2 - p[:, 0] / mpp).astype(int)
    ok = (u >= 0) & (u < size_px) & (v >= 0) & (v < size_px)
    order = np.argsort(p[ok, 2], kind="stable")  # higher points drawn last
    z = np.clip((p[ok, 2][order] + 2.0) / 5.0, 0.0, 1.0)  # lidar 1.73 m above the road: ground is blue
    colours = cv2.applyColorMap(np.round(z * 255).astype(np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]
    img[v[ok][order], u[ok][order]] = colours
    c = (size_px - 1) // 2
    cv2.arrowedLine(img, (c, c + 8), (c, c - 12), (255, 255, 255), 2, cv2.LINE_AA, tipLength=0.4)
    return img


def compose_preview(
    tiles: TileSource | None,
    frame: LocalFrame,
    path_xy_m: np.ndarray,
    T_world_body: np.ndarray,
    images: dict[str, np.ndarray],
    scan: LidarScan,
    panel_px: int = 560,
) -> np.ndarray:
    """The preview picture of a drive.

    Top: the frame's wide (perspective) cameras, two per row. Bottom, left to right: the square (fisheye)
    cameras stacked in pairs; the aerial image (north up) around the whole route with the route in red and the
    frame's position and heading in yellow; the frame's lidar scan from above (80 m square, colour = height).

    Args:
        tiles: the drive's aerial tiles, or None (the aerial panel shows the route on black).
        frame: the world frame (anchor) of ``path_xy_m`` and ``T_world_body``.
        path_xy_m: the driven positions, shape (N, 2).
        T_world_body: pose of the shown frame, shape (4, 4).
        images: camera name -> uint8 image of the frame.
        scan: the frame's lidar scan.
        panel_px: size of the aerial and lidar panels.

    Returns:
        RGB uint8 image.
    """
    lo, hi = path_xy_m.min(axis=0), path_xy_m.max(axis=0)
    centre = 0.5 * (lo + hi)
    extent_m = float(max(hi - lo)) + 60.0
    mpp = extent_m / panel_px
    if tiles is not None:
        crop = tiles.crop_local(frame, float(centre[0]), float(centre[1]), math.pi / 2, mpp, panel_px)
    else:
        lat, lon = frame.to_geo(float(centre[0]), float(centre[1]))
        black = np.zeros((panel_px, panel_px, 3), np.uint8)
        crop = AerialCrop(black, np.zeros((panel_px, panel_px), bool), mpp, float(lat), float(lon), 0.0)
    aerial = np.ascontiguousarray(crop.image.copy())
    uv = crop.en_to_uv(path_xy_m - centre)
    cv2.polylines(aerial, [np.round(uv).astype(np.int32)[:, None]], False, (230, 30, 30), 2, cv2.LINE_AA)
    p = T_world_body[:2, 3]
    head = p + 0.05 * extent_m * T_world_body[:2, 0]
    a, b = (tuple(int(round(x)) for x in q) for q in crop.en_to_uv(np.stack([p - centre, head - centre])))
    cv2.line(aerial, a, b, (255, 230, 0), 3, cv2.LINE_AA)
    cv2.circle(aerial, a, 6, (255, 230, 0), -1, cv2.LINE_AA)
    _label(aerial, f"aerial (other epoch) + route, {extent_m:.0f} m, north up")
    lidar = lidar_top_view(scan, panel_px)
    _label(lidar, f"lidar from above: {len(scan.points_lidar)} points, 80 m")

    # wide (perspective) cameras two per row on top; square (fisheye) ones in columns left of the panels
    wide = {n: im for n, im in images.items() if im.shape[1] > 1.3 * im.shape[0]}
    square = {n: im for n, im in images.items() if n not in wide}
    side_px = panel_px // 2
    columns = []
    names = list(square)
    for c in range(0, len(names), 2):
        col = [_fit(square[n], side_px, n) for n in names[c : c + 2]]
        columns.append(_pad_to(np.vstack(col), panel_px, side_px))
    bottom = np.hstack([*columns, aerial, lidar])
    width = bottom.shape[1]
    rows = []
    names = list(wide)
    for r in range(0, len(names), 2):
        row = [_fit(wide[n], width // 2, n) for n in names[r : r + 2]]
        h = max(t.shape[0] for t in row)
        rows.append(_pad_to(np.hstack([_pad_to(t, h, width // 2) for t in row]), h, width))
    return np.vstack([*rows, bottom])
