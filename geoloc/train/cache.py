"""The training cache: what the model needs of each frame, decoded once (resized images, thinned lidar points
with their projections into the cameras, the ground-truth pose), so an epoch reads small files instead of
decoding full PNGs and scans.

Layout (one folder per drive, named by the drive and by the config fields that shape the cache, so a changed
config builds a new cache beside the old one and an interrupted build resumes):

    <cache>/<drive name>-<path hash>-<config hash>/index.json   drive root, tiles, geo anchor, frames, poses
    <cache>/<drive name>-<path hash>-<config hash>/<frame>.npz  images, xy_body_m, z_body_m, intensity, grid_uv, seen

``index.json`` is written last: a folder without it is incomplete and its finished frames are kept.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoloc.geo import GeoAnchor
from geoloc.io.atomic import atomic_path, to_json, write_text_atomic
from geoloc.io.drive import open_drive
from geoloc.model.config import ModelConfig
from geoloc.model.lifting import GroundInput, prepare_ground
from geoloc.progress import progress_bar
from geoloc.types import Drive

__all__ = ["CachedDrive", "cache_key", "build_cache", "load_cached_drive", "load_ground", "CACHE_VERSION"]

log = logging.getLogger(__name__)

CACHE_VERSION = 1


def cache_key(cfg: ModelConfig) -> str:
    """A short hash of the config fields the cache depends on."""
    fields = {
        "v": CACHE_VERSION,
        "reach_m": round(cfg.reach_m, 6),
        "ground_pixels": cfg.ground_pixels,
        "voxel_m": cfg.voxel_m,
        "max_points": cfg.max_points,
    }
    return hashlib.sha1(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:10]


@dataclass(frozen=True, eq=False)
class CachedDrive:
    """A drive in the cache.

    Attributes:
        folder: the cache folder of the drive.
        name: the drive's name.
        tiles_dir: its aerial tile folder.
        anchor: the geo anchor of its world frame.
        frames: frame numbers, shape (F,).
        t_s: frame times, shape (F,).
        xy_yaw: ground-truth poses (x_m, y_m, yaw_rad) in the world frame, shape (F, 3).
    """

    folder: Path
    name: str
    tiles_dir: Path
    anchor: GeoAnchor
    frames: np.ndarray
    t_s: np.ndarray
    xy_yaw: np.ndarray

    def frame_path(self, i: int) -> Path:
        return self.folder / f"{int(self.frames[i]):010d}.npz"


def _frame_gt(drive: Drive) -> tuple[list, np.ndarray]:
    """Frames that have images, a scan and a ground-truth pose at their time, with those poses."""
    gt = drive.ground_truth
    keep, poses = [], []
    if gt is None:
        return keep, np.zeros((0, 3))
    xy_yaw = gt.xy_yaw
    for f in drive.frames:
        if f.scan_path is None or not f.image_paths:
            continue
        k = gt.index_at(f.t_s, 1e-3)
        if k is not None:
            keep.append(f)
            poses.append(xy_yaw[k])
    return keep, np.asarray(poses).reshape(-1, 3)


def build_cache(
    drive_dirs: list[Path], cache_dir: str | Path, cfg: ModelConfig, progress: bool = True
) -> list[CachedDrive]:
    """Builds (or completes, or finds) the cache of each drive.

    Args:
        drive_dirs: drive folders any reader opens (:func:`geoloc.io.drive.open_drive`), each with an ``aerial/``
            tile folder and ground truth.
        cache_dir: where the cache lives.
        cfg: the model config.
        progress: show a progress bar.

    Raises:
        ValueError: a drive without ground truth, geo anchor or aerial tiles (named).
    """
    out = []
    key = cache_key(cfg)
    for root in drive_dirs:
        root = Path(root)
        where = hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:6]  # drives of one name in many folders
        folder = Path(cache_dir) / f"{root.name}-{where}-{key}"
        index_path = folder / "index.json"
        if index_path.is_file():
            out.append(load_cached_drive(folder))
            continue
        drive = open_drive(root)  # only when the cache is not complete
        tiles_dir = root / "aerial"
        if not (tiles_dir / "layout.json").is_file():
            raise ValueError(f"{root}: no aerial tile folder (aerial/layout.json) to train on")
        if drive.anchor is None:
            raise ValueError(f"{root}: the drive has no geo anchor; its aerial tiles cannot be placed")
        frames, poses = _frame_gt(drive)
        if not frames:
            raise ValueError(f"{root}: no frame with images, a lidar scan and a ground-truth pose")
        folder.mkdir(parents=True, exist_ok=True)
        for f in progress_bar(frames, desc=f"cache {root.name}", unit="frame", enabled=progress):
            path = folder / f"{f.index:010d}.npz"
            if path.is_file():
                continue
            images = {name: f.load_image(name) for name in f.image_paths}
            g = prepare_ground(
                images,
                f.load_scan(),
                drive.rig,
                reach_m=cfg.reach_m,
                target_pixels=cfg.ground_pixels,
                voxel_m=cfg.voxel_m,
                max_points=cfg.max_points,
                rng=np.random.default_rng(f.index),
            )
            arrays = {f"image_{i}": im for i, im in enumerate(g.images)}
            arrays.update(
                camera_names=np.array(g.camera_names),
                xy_body_m=g.xy_body_m,
                z_body_m=g.z_body_m,
                intensity=g.intensity,
                grid_uv=np.clip(g.grid_uv, -2.0, 2.0).astype(np.float16),  # outside the image: -2 or 2
                seen=g.seen,
            )
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, **arrays)
        index = {
            "version": CACHE_VERSION,
            "drive": root.name,
            "root": str(root.resolve()),
            "tiles_dir": str(tiles_dir.resolve()),
            "anchor": {"lat_deg": drive.anchor.lat_deg, "lon_deg": drive.anchor.lon_deg},
            "frames": [int(f.index) for f in frames],
            "t_s": [float(f.t_s) for f in frames],
            "xy_yaw": poses.tolist(),
        }
        write_text_atomic(index_path, to_json(index, indent=None) + "\n")
        out.append(load_cached_drive(folder))
    return out


def load_cached_drive(folder: str | Path) -> CachedDrive:
    """Reads a drive's cache index."""
    folder = Path(folder)
    path = folder / "index.json"
    try:
        d = json.loads(path.read_text())
        return CachedDrive(
            folder=folder,
            name=str(d["drive"]),
            tiles_dir=Path(d["tiles_dir"]),
            anchor=GeoAnchor(float(d["anchor"]["lat_deg"]), float(d["anchor"]["lon_deg"])),
            frames=np.asarray(d["frames"], np.int64),
            t_s=np.asarray(d["t_s"], np.float64),
            xy_yaw=np.asarray(d["xy_yaw"], np.float64).reshape(-1, 3),
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a readable cache index: {e}") from e


def load_ground(path: Path) -> GroundInput:
    """One cached frame."""
    with np.load(path) as z:
        names = tuple(str(n) for n in z["camera_names"])
        return GroundInput(
            camera_names=names,
            images=tuple(z[f"image_{i}"] for i in range(len(names))),
            xy_body_m=z["xy_body_m"],
            z_body_m=z["z_body_m"],
            intensity=z["intensity"],
            grid_uv=z["grid_uv"].astype(np.float32),
            seen=z["seen"],
        )
