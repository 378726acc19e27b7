"""A tiny training set without the simulator: an aerial tile folder of a random texture and a cached drive whose
"camera" is an oracle, in exactly the cache layout that :mod:`geoloc.train.cache` reads (not a test module)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from geoloc.aerial import TileSource, import_georeferenced_image, native_zoom
from geoloc.geo import GeoAnchor, LocalFrame
from geoloc.model.config import ModelConfig
from geoloc.train.cache import CACHE_VERSION, CachedDrive, load_cached_drive

LAT0_DEG, LON0_DEG = 49.0, 8.4
TEXTURE_PX = 400
TEXTURE_MPP = 0.25
N_POINTS = 2048  # a power of two: grid_uv (float16 in the cache) then holds the pixel centres exactly


def small_model_config() -> ModelConfig:
    """A model config small enough for a few training steps on a busy CPU in well under a second each."""
    return ModelConfig(
        feature_dim=4,
        mpp=0.5,
        aerial_size_px=48,
        grid_size_px=32,
        search_radius_m=3.0,
        n_rotations=5,
        max_rotation_deg=4.0,
        ground_pixels=400,
        max_points=3000,
    )


def make_texture(seed: int = 0, size_px: int = TEXTURE_PX) -> np.ndarray:
    """A smooth random RGB texture (blurred noise, features of a few metres) with a few bright lines, uint8."""
    rng = np.random.default_rng(seed)
    noise = rng.random((size_px, size_px, 3)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 5.0)
    smooth -= smooth.mean(axis=(0, 1))
    smooth /= np.abs(smooth).max(axis=(0, 1))
    img = np.clip(128.0 + 110.0 * smooth, 0, 255).astype(np.uint8)
    for _ in range(6):
        p0, p1 = (tuple(int(v) for v in rng.integers(0, size_px, 2)) for _ in range(2))
        colour = tuple(int(v) for v in rng.integers(200, 256, 3))
        cv2.line(img, p0, p1, colour, thickness=3, lineType=cv2.LINE_AA)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def oracle_colours(
    tiles: TileSource, frame: LocalFrame, xy_yaw: np.ndarray, xy_body_m: np.ndarray, mpp: float
) -> np.ndarray:
    """The aerial RGB colour (uint8, shape (N, 3)) at the world position of each body-frame point of a vehicle at
    ``xy_yaw``, read bilinearly from a north-up crop of the tiles centred on the vehicle (the library's crop and
    ``en`` conventions: no geometry of its own)."""
    x, y, yaw = (float(v) for v in xy_yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    en = xy_body_m.astype(np.float64) @ np.array([[c, s], [-s, c]])  # rows R(yaw) p: east/north offsets
    reach = float(np.abs(en).max())
    size = 2 * int(math.ceil(reach / mpp)) + 6
    crop = tiles.crop_local(frame, x, y, math.pi / 2, mpp, size)  # yaw pi/2: north up
    if not crop.valid.all():
        raise ValueError("oracle crop leaves the texture: keep the poses near its centre")
    uv = crop.en_to_uv(en).astype(np.float32)
    out = cv2.remap(crop.image, uv[:, 0:1], uv[:, 1:2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)


def make_fixture(tmp_path: Path, n_frames: int = 6, seed: int = 0) -> tuple[ModelConfig, list[CachedDrive]]:
    """A small model config and one cached drive of ``n_frames`` frames over a random texture.

    Layout under ``tmp_path``: ``tiles/`` (XYZ tiles of a 400 x 400 px texture at 0.25 m/px, north up, centred at
    lat 49.0, lon 8.4, which is also the drive's geo anchor) and ``cache/fixture-drive/`` (``index.json`` and one
    ``<frame:010d>.npz`` per frame, as :func:`geoloc.train.cache.build_cache` writes them).

    Each frame: a ground-truth pose within 10 m of the texture centre with a random yaw; N = 2048 lidar points
    uniform in the disc of ``cfg.reach_m`` of the body frame, at z = 0; one camera, the *oracle*: an image of
    shape (1, N, 3) whose pixel j holds the aerial colour at point j's true world position (bilinear in a north-up
    crop of the tiles at ``cfg.mpp`` centred on the pose), with ``grid_uv[0, j] = ((j + 0.5) / N * 2 - 1, 0)``
    (exact in float16 for N a power of two) so that lifting samples exactly pixel j, and every point seen. So the
    lifted colours equal the aerial colours at the true pose: hypothesis-by-hypothesis NCC of colours peaks at the
    ground truth, and a geometry bug in sample making (a rotation's sign, a mirrored axis, a pixel offset) moves
    the peak off the sample's positive.

    Args:
        tmp_path: an empty folder.
        n_frames: frames of the drive.
        seed: of the texture, the poses and the points.
    """
    tmp_path = Path(tmp_path)
    cfg = small_model_config()
    rng = np.random.default_rng(seed)
    tiles_dir = tmp_path / "tiles"
    import_georeferenced_image(
        make_texture(seed),
        LAT0_DEG,
        LON0_DEG,
        0.0,
        TEXTURE_MPP,
        tiles_dir,
        zoom=native_zoom(LAT0_DEG, TEXTURE_MPP) or 20,
        fmt="png",
        progress=False,
    )
    tiles = TileSource(tiles_dir)
    anchor = GeoAnchor(LAT0_DEG, LON0_DEG)
    frame = LocalFrame(anchor)
    folder = tmp_path / "cache" / "fixture-drive"
    folder.mkdir(parents=True)

    frames = np.arange(n_frames, dtype=np.int64) * 10 + 3
    t_s = 100.0 + 0.5 * np.arange(n_frames)
    xy_yaw = np.column_stack(
        [rng.uniform(-10, 10, n_frames), rng.uniform(-10, 10, n_frames), rng.uniform(-math.pi, math.pi, n_frames)]
    )
    n = N_POINTS
    reach = cfg.reach_m * 0.999
    for f, pose in zip(frames, xy_yaw, strict=True):
        r = reach * np.sqrt(rng.random(n))
        a = rng.uniform(0, 2 * math.pi, n)
        xy_body = np.column_stack([r * np.cos(a), r * np.sin(a)]).astype(np.float32)
        colours = oracle_colours(tiles, frame, pose, xy_body, cfg.mpp)
        grid_uv = np.zeros((1, n, 2), np.float32)
        grid_uv[0, :, 0] = (np.arange(n) + 0.5) / n * 2.0 - 1.0
        arrays = {
            "image_0": colours[None].copy(),  # (1, N, 3) uint8
            "camera_names": np.array(["oracle"]),
            "xy_body_m": xy_body,
            "z_body_m": np.zeros(n, np.float32),
            "intensity": colours.mean(axis=1).astype(np.float32) / 255.0,
            "grid_uv": grid_uv.astype(np.float16),
            "seen": np.ones((1, n), bool),
        }
        np.savez(folder / f"{int(f):010d}.npz", **arrays)
    index = {
        "version": CACHE_VERSION,
        "drive": "fixture-drive",
        "root": str(tmp_path.resolve()),
        "tiles_dir": str(tiles_dir.resolve()),
        "anchor": {"lat_deg": anchor.lat_deg, "lon_deg": anchor.lon_deg},
        "frames": [int(f) for f in frames],
        "t_s": [float(t) for t in t_s],
        "xy_yaw": xy_yaw.tolist(),
    }
    (folder / "index.json").write_text(json.dumps(index) + "\n")
    return cfg, [load_cached_drive(folder)]


#: A tiny simulated drive (3 s, small town, low resolution) for command-line tests; prepend seed= and style=.
TINY_SIM = [
    "duration_s=3",
    "render_every=10",
    "preview=false",
    "town_overrides=[size_m=300]",
    "rig.perspective_width_px=320",
    "rig.perspective_height_px=96",
    "rig.fisheye_size_px=128",
    "sensors.lidar.n_azimuth=256",
    "aerial.margin_m=60",
    "aerial.supersample=1",
]
