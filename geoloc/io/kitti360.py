"""Reader of KITTI-360 (Liao et al. 2022), exactly as published.

Layout (one root holds every download)::

    calibration/calib_cam_to_pose.txt     image_00..03: 3x4 T_pose_cam (unrectified camera -> GPS/IMU "pose")
    calibration/calib_cam_to_velo.txt     12 numbers: 3x4 T_velo_cam0 (unrectified camera 0 -> Velodyne)
    calibration/perspective.txt           P_rect_0i (3x4), R_rect_0i (3x3), S_rect_0i (w h) for i = 0, 1
    calibration/image_02.yaml, image_03.yaml   OpenCV "%YAML:1.0", model_type MEI
    data_2d_raw/<seq>/image_00|01/data_rect/<10 digits>.png,  image_02|03/data_rgb/<10 digits>.png
    data_2d_raw/<seq>/image_0i/timestamps.txt
    data_3d_raw/<seq>/velodyne_points/data/<10 digits>.bin,  velodyne_points/timestamps.txt
    data_poses/<seq>/poses.txt            frame index + 3x4 row-major T_world360_pose (some frames only)
    data_poses/<seq>/cam0_to_world.txt    frame index + 4x4 T_world360_rectcam0
    data_poses_oxts/data_poses/<seq>/oxts/data/<10 digits>.txt, oxts/timestamps.txt
                                          (or data_poses/<seq>/oxts/..., where the devkit's loader reads it)
    data_poses_oxts/data_poses/<seq>/imu.csv   optional, geoloc's generic IMU CSV (the simulator's 100 Hz IMU),
                                          beside oxts/; without it the IMU is the 10 Hz OXTS (the paper's setting)

Frames (docs/formats/kitti.md; conventions of kitti360Scripts):

- KITTI-360's "pose" frame (the GPS/IMU unit) has x forward, y right, z down (camera 0 sits 0.65 m above it at
  z = -0.65). geoloc's ``body`` is the same point with x forward, y left, z up: ``T_body_pose = diag(1, -1, -1)``
  (:data:`T_BODY_POSE`), and ``T_body_imu`` = identity (OXTS's body axes; geoloc.io.oxts).
- Rectified perspective camera i: ``T_pose_rectcam_i = T_pose_cam_i @ inv(R_rect_0i)``; fisheye i:
  ``T_pose_cam_i``. Lidar: ``T_pose_velo = T_pose_cam0 @ inv(T_velo_cam0)``.
- KITTI-360's world frame is the devkit's scaled Mercator around a fixed origin, (48.9843445 N, 8.4295857 E,
  altitude 0) with the scale cos(48.9843445 deg): it is :class:`~geoloc.geo.LocalFrame` of
  :data:`KITTI360_WORLD_ANCHOR` with z = altitude, so poses.txt maps exactly to latitude/longitude and into the
  drive's own world frame (:func:`kitti360_world_to_local`).
- Ground truth: OXTS by default (anchor = first OXTS record), or poses.txt (``ground_truth="poses"``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from geoloc.geo import GeoAnchor, LocalFrame
from geoloc.geometry import inv_T, make_T
from geoloc.io.generic_csv import read_imu_csv
from geoloc.io.kitti_common import (
    KittiFormatError,
    SensorStream,
    assemble_frames,
    list_frame_files,
    parse_finite,
    read_kitti_calib,
    read_kitti_table,
    read_kitti_timestamps,
    read_velodyne_bin,
    require_dir,
    require_file,
)
from geoloc.io.oxts import anchor_from_oxts, imu_from_oxts, oxts_to_poses, read_oxts_dir
from geoloc.io.text import read_text
from geoloc.types import Camera, Drive, MeiIntrinsics, PinholeIntrinsics, PoseSeries, Rig

__all__ = [
    "KITTI360_WORLD_ANCHOR",
    "T_BODY_POSE",
    "PERSPECTIVE_CAMERAS",
    "FISHEYE_CAMERAS",
    "Kitti360Paths",
    "Kitti360Poses",
    "read_mei_yaml",
    "format_mei_yaml",
    "read_kitti360_calibration",
    "kitti360_world_to_local",
    "local_to_kitti360_world",
    "read_kitti360_poses",
    "read_kitti360_drive",
]

#: Origin of KITTI-360's world frame (kitti360Scripts convertOxtsToPose: "a lake in Karlsruhe"), altitude 0.
KITTI360_WORLD_ANCHOR = GeoAnchor(lat_deg=48.9843445, lon_deg=8.4295857, alt_m=0.0)

#: geoloc body (x fwd, y left, z up) <- KITTI-360 pose frame (x fwd, y right, z down); its own inverse.
T_BODY_POSE = np.diag([1.0, -1.0, -1.0, 1.0])
T_BODY_POSE.setflags(write=False)

#: Camera names by KITTI-360 image folder.
PERSPECTIVE_CAMERAS = {"cam_0": "image_00", "cam_1": "image_01"}
FISHEYE_CAMERAS = {"cam_2": "image_02", "cam_3": "image_03"}
CAM_TO_POSE_FILE = "calib_cam_to_pose.txt"
CAM_TO_VELO_FILE = "calib_cam_to_velo.txt"
PERSPECTIVE_FILE = "perspective.txt"


@dataclass(frozen=True)
class Kitti360Paths:
    """Where every KITTI-360 file of a sequence lives (the reader and the writer share this one layout)."""

    root: Path
    sequence: str

    @property
    def calibration(self) -> Path:
        return self.root / "calibration"

    @property
    def cam_to_pose(self) -> Path:
        return self.calibration / CAM_TO_POSE_FILE

    @property
    def cam_to_velo(self) -> Path:
        return self.calibration / CAM_TO_VELO_FILE

    @property
    def perspective(self) -> Path:
        return self.calibration / PERSPECTIVE_FILE

    def fisheye_yaml(self, camera: str) -> Path:
        return self.calibration / f"{FISHEYE_CAMERAS[camera]}.yaml"

    def image_dir(self, camera: str) -> Path:
        """``data_2d_raw/<seq>/image_0i`` (holds timestamps.txt)."""
        folder = PERSPECTIVE_CAMERAS.get(camera) or FISHEYE_CAMERAS[camera]
        return self.root / "data_2d_raw" / self.sequence / folder

    def image_data_dir(self, camera: str) -> Path:
        """``image_0i/data_rect`` (perspective) or ``image_0i/data_rgb`` (fisheye)."""
        return self.image_dir(camera) / ("data_rect" if camera in PERSPECTIVE_CAMERAS else "data_rgb")

    @property
    def velodyne_dir(self) -> Path:
        return self.root / "data_3d_raw" / self.sequence / "velodyne_points"

    @property
    def poses_dir(self) -> Path:
        return self.root / "data_poses" / self.sequence

    @property
    def poses_txt(self) -> Path:
        return self.poses_dir / "poses.txt"

    @property
    def cam0_to_world(self) -> Path:
        return self.poses_dir / "cam0_to_world.txt"

    @property
    def oxts_seq_dir(self) -> Path:
        """Where the sequence's ``oxts/`` folder is: ``data_poses/<seq>/`` (where the official devkit's loader reads
        it) when it holds one, else ``data_poses_oxts/data_poses/<seq>/`` (the download's own layout)."""
        devkit = self.root / "data_poses" / self.sequence
        if (devkit / "oxts").is_dir():
            return devkit
        return self.root / "data_poses_oxts" / "data_poses" / self.sequence

    @property
    def oxts_dir(self) -> Path:
        return self.oxts_seq_dir / "oxts"

    @property
    def imu_csv(self) -> Path:
        return self.oxts_seq_dir / "imu.csv"


# ---------------------------------------------------------------- MEI yaml

_MEI_KEYS = (
    ("mirror_parameters", ("xi",)),
    ("distortion_parameters", ("k1", "k2", "p1", "p2")),
    ("projection_parameters", ("gamma1", "gamma2", "u0", "v0")),
)


def read_mei_yaml(path: Path) -> MeiIntrinsics:
    """Reads a KITTI-360 fisheye calibration (OpenCV ``%YAML:1.0``, ``model_type: MEI``).

    Raises:
        FileNotFoundError: no such file.
        KittiFormatError: not MEI, a missing or non-finite parameter (names the file and line).
    """
    require_file(path, "KITTI-360 fisheye calibration")
    values: dict[str, tuple[int, str]] = {}
    section = ""
    for i, line in enumerate(read_text(path, "KITTI-360 fisheye calibration").splitlines()):
        stripped = line.split("#", 1)[0].rstrip()
        if not stripped.strip() or stripped.startswith("%") or stripped.strip() == "---":
            continue
        key, sep, value = stripped.strip().partition(":")
        if not sep:
            raise KittiFormatError(f"{path}:{i + 1}: expected 'key: value', got {stripped.strip()[:60]!r}")
        indented = line[0] in " \t"
        if not indented:
            section = key if not value.strip() else ""
        full = f"{section}.{key}" if indented and section else key
        if value.strip():
            values[full] = (i + 1, value.strip().strip("\"'"))
    model = values.get("model_type", (0, ""))[1]
    if model != "MEI":
        raise KittiFormatError(f"{path}: model_type must be MEI, got {model or 'none'!r}")

    def number(key: str) -> float:
        if key not in values:
            raise KittiFormatError(f"{path}: missing {key}")
        line_no, text = values[key]
        return parse_finite(text, f"{path}:{line_no}: {key}")

    p = {name: number(f"{sec}.{name}") for sec, names in _MEI_KEYS for name in names}
    w, h = number("image_width"), number("image_height")
    if w < 1 or h < 1 or w != int(w) or h != int(h):
        raise KittiFormatError(f"{path}: image_width/height must be positive integers, got {w} {h}")
    return MeiIntrinsics(
        xi=p["xi"], k1=p["k1"], k2=p["k2"], p1=p["p1"], p2=p["p2"],
        gamma1_px=p["gamma1"], gamma2_px=p["gamma2"], u0_px=p["u0"], v0_px=p["v0"],
        width_px=int(w), height_px=int(h),
    )  # fmt: skip


def format_mei_yaml(camera_name: str, intr: MeiIntrinsics) -> str:
    """The text of a KITTI-360 ``image_0i.yaml`` for MEI intrinsics (floats at full precision)."""
    params = {
        "xi": intr.xi, "k1": intr.k1, "k2": intr.k2, "p1": intr.p1, "p2": intr.p2,
        "gamma1": intr.gamma1_px, "gamma2": intr.gamma2_px, "u0": intr.u0_px, "v0": intr.v0_px,
    }  # fmt: skip
    lines = ["%YAML:1.0", "---", "model_type: MEI", f"camera_name: {camera_name}"]
    lines += [f"image_width: {intr.width_px}", f"image_height: {intr.height_px}"]
    for section, names in _MEI_KEYS:
        lines.append(f"{section}:")
        lines += [f"   {name}: {params[name]!r}" for name in names]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- calibration


def read_kitti360_calibration(calib_dir: Path) -> Rig:
    """Reads KITTI-360's calibration folder into a Rig in geoloc's body frame (see module docstring).

    Cameras are those listed in calib_cam_to_pose.txt (image_00 .. image_03 -> cam_0 .. cam_3); image_00 is
    required (the lidar is calibrated against it).

    Raises:
        FileNotFoundError: the folder or a needed file is missing.
        KeyError, KittiFormatError: a missing entry, wrong number of values, NaN/inf (names file and line).
    """
    calib_dir = require_dir(Path(calib_dir), "KITTI-360 calibration")
    cam_to_pose_path = calib_dir / CAM_TO_POSE_FILE
    cam_to_pose = read_kitti_calib(require_file(cam_to_pose_path, "cameras -> GPS/IMU pose"))
    if "image_00" not in cam_to_pose:
        raise KeyError(f"{cam_to_pose_path}: no entry 'image_00' (camera 0 is required)")
    T_pose_cam = {
        name: make_T(*_split34(cam_to_pose.array(folder, (3, 4))))
        for name, folder in {**PERSPECTIVE_CAMERAS, **FISHEYE_CAMERAS}.items()
        if folder in cam_to_pose
    }
    persp = None
    if any(name in T_pose_cam for name in PERSPECTIVE_CAMERAS):
        persp = read_kitti_calib(require_file(calib_dir / PERSPECTIVE_FILE, "perspective camera intrinsics"))
    cameras = []
    for name, T in T_pose_cam.items():
        if persp is not None and name in PERSPECTIVE_CAMERAS:
            i = int(name[-1])
            P = persp.array(f"P_rect_{i:02d}", (3, 4))
            R_rect = persp.array(f"R_rect_{i:02d}", (3, 3))
            w, h = persp.size_px(f"S_rect_{i:02d}")
            intr = PinholeIntrinsics(float(P[0, 0]), float(P[1, 1]), float(P[0, 2]), float(P[1, 2]), w, h)
            T_body_cam = T_BODY_POSE @ T @ make_T(R_rect.T, np.zeros(3))
        else:
            intr = read_mei_yaml(calib_dir / f"{FISHEYE_CAMERAS[name]}.yaml")
            T_body_cam = T_BODY_POSE @ T
        cameras.append(Camera(name, intr, T_body_cam))
    velo_path = calib_dir / CAM_TO_VELO_FILE
    velo, _ = read_kitti_table(velo_path, 12, "camera 0 -> Velodyne (3x4)")
    if len(velo) != 1:
        raise KittiFormatError(f"{velo_path}: expected one line of 12 numbers, got {len(velo)} lines")
    T_velo_cam0 = make_T(*_split34(velo[0].reshape(3, 4)))
    T_body_lidar = T_BODY_POSE @ T_pose_cam["cam_0"] @ inv_T(T_velo_cam0)
    return Rig(cameras=tuple(cameras), T_body_lidar=T_body_lidar, T_body_imu=np.eye(4))


def _split34(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return M[:, :3], M[:, 3]


# ---------------------------------------------------------------- world frames and poses


def _move_positions(T_src_x: np.ndarray, src: LocalFrame, dst: LocalFrame, dz_m: float) -> np.ndarray:
    """``T_dst_x`` (N, 4, 4): the poses ``T_src_x`` with positions moved from one scaled-Mercator frame to another
    through lat/lon (rotations unchanged)."""
    lat, lon = src.to_geo(T_src_x[:, 0, 3], T_src_x[:, 1, 3])
    east, north = dst.to_local(lat, lon)
    T_dst_x = T_src_x.copy()
    T_dst_x[:, 0, 3], T_dst_x[:, 1, 3], T_dst_x[:, 2, 3] = east, north, T_src_x[:, 2, 3] + dz_m
    return T_dst_x


def kitti360_world_to_local(T_world360_x: np.ndarray, frame: LocalFrame) -> np.ndarray:
    """KITTI-360 world poses -> the same poses in the local frame ``frame`` (geoloc's world).

    Positions go through latitude/longitude (exact: both frames are scaled Web Mercator); z = altitude minus
    the anchor's altitude; rotations are unchanged (Mercator grid axes point east/north everywhere). The child
    frame ``x`` is unchanged too: for poses.txt, multiply by ``T_BODY_POSE`` to get ``T_world_body``.

    Args:
        T_world360_x: shape (N, 4, 4).

    Returns:
        ``T_world_x``, shape (N, 4, 4).
    """
    T = np.asarray(T_world360_x, np.float64).reshape(-1, 4, 4)
    return _move_positions(T, LocalFrame(KITTI360_WORLD_ANCHOR), frame, -frame.anchor.alt_m)


def local_to_kitti360_world(T_world_x: np.ndarray, frame: LocalFrame) -> np.ndarray:
    """Inverse of :func:`kitti360_world_to_local`."""
    T = np.asarray(T_world_x, np.float64).reshape(-1, 4, 4)
    return _move_positions(T, frame, LocalFrame(KITTI360_WORLD_ANCHOR), frame.anchor.alt_m)


@dataclass(frozen=True, eq=False)
class Kitti360Poses:
    """poses.txt and cam0_to_world.txt of a sequence, in geoloc's world frame of a given anchor.

    Attributes:
        frame_index: shape (N,) int, the frames poses.txt covers.
        T_world_body: shape (N, 4, 4), from poses.txt.
        cam0_frame_index: shape (M,) int (empty when cam0_to_world.txt is absent).
        T_world_cam0: shape (M, 4, 4), the rectified camera 0, from cam0_to_world.txt.
    """

    frame_index: np.ndarray
    T_world_body: np.ndarray
    cam0_frame_index: np.ndarray
    T_world_cam0: np.ndarray


def _read_indexed_poses(path: Path, n: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    table, line_numbers = read_kitti_table(path, 1 + n, what)
    index = table[:, 0]
    bad = (index != np.round(index)) | (index < 0)
    if np.any(bad):
        raise KittiFormatError(f"{path}:{line_numbers[np.argmax(bad)]}: frame index {index[np.argmax(bad)]!r}")
    if len(index) > 1 and not np.all(np.diff(index) > 0):
        line_no = line_numbers[int(np.argmax(np.diff(index) <= 0)) + 1]
        raise KittiFormatError(f"{path}:{line_no}: frame indices must increase")
    mats = table[:, 1:].reshape(-1, 3 if n == 12 else 4, 4)
    T = np.tile(np.eye(4), (len(mats), 1, 1))
    T[:, : mats.shape[1]] = mats
    return index.astype(np.int64), T


def read_kitti360_poses(root: Path, sequence: str, anchor: GeoAnchor) -> Kitti360Poses:
    """Reads data_poses/<seq>/poses.txt (required) and cam0_to_world.txt (optional) into geoloc's world frame.

    Raises:
        FileNotFoundError: poses.txt is missing.
        KittiFormatError: wrong number of fields, NaN/inf, frame indices not increasing (names file and line).
    """
    paths = Kitti360Paths(Path(root), sequence)
    frame = LocalFrame(anchor)
    index, T360 = _read_indexed_poses(paths.poses_txt, 12, "frame index + 3x4 pose")
    T_world_body = kitti360_world_to_local(T360, frame) @ T_BODY_POSE  # T_pose_body = T_BODY_POSE
    cam_index, T_world_cam0 = np.zeros(0, np.int64), np.zeros((0, 4, 4))
    if paths.cam0_to_world.is_file():
        cam_index, Tc = _read_indexed_poses(paths.cam0_to_world, 16, "frame index + 4x4 pose")
        T_world_cam0 = kitti360_world_to_local(Tc, frame)
    return Kitti360Poses(index, T_world_body, cam_index, T_world_cam0)


# ---------------------------------------------------------------- drive


def read_kitti360_drive(
    root: Path,
    sequence: str,
    ground_truth: Literal["oxts", "poses"] = "oxts",
    imu_source: Literal["auto", "imu_csv", "oxts"] = "auto",
    oxts_imu_axes: Literal["body", "level"] = "body",
) -> Drive:
    """Opens a KITTI-360 sequence (e.g. ``2013_05_28_drive_0000_sync``) under ``root``.

    Sensor folders (image_0i, velodyne_points) that are absent are left out of the drive, but at least one must
    exist; OXTS is required (anchor = the first OXTS record; ground truth). No image or scan is read.

    Args:
        root: the KITTI-360 root (holds calibration/, data_2d_raw/, ...).
        sequence: the sequence folder name.
        ground_truth: ``"oxts"`` (every OXTS record) or ``"poses"`` (poses.txt, at the times of its frames).
        imu_source: ``"imu_csv"`` (``data_poses_oxts/data_poses/<seq>/imu.csv``, required), ``"oxts"`` (from the
            OXTS records) or ``"auto"`` (imu.csv when present, else OXTS).
        oxts_imu_axes: the OXTS vectors an IMU from OXTS uses, ``"body"`` or ``"level"``
            (:func:`geoloc.io.oxts.imu_from_oxts`).

    Returns:
        Drive: frames (time of the lidar, else of the first camera), IMU (by ``imu_source``), the rig, ground
        truth, anchor.

    Raises:
        FileNotFoundError, KittiFormatError, ValueError: see docs/formats/kitti.md.
    """
    for name, value, allowed in (
        ("ground_truth", ground_truth, ("oxts", "poses")),
        ("imu_source", imu_source, ("auto", "imu_csv", "oxts")),
        ("oxts_imu_axes", oxts_imu_axes, ("body", "level")),
    ):
        if value not in allowed:
            raise ValueError(f"read_kitti360_drive: {name} must be one of {allowed}, got {value!r}")
    paths = Kitti360Paths(Path(root), sequence)
    require_dir(paths.root, "KITTI-360 root")
    seq_dirs = [paths.root / d / sequence for d in ("data_2d_raw", "data_3d_raw")] + [paths.oxts_seq_dir]
    if not any(d.is_dir() for d in seq_dirs):
        found = sorted({p.name for d in seq_dirs if d.parent.is_dir() for p in d.parent.iterdir() if p.is_dir()})
        raise FileNotFoundError(
            f"{paths.root}: sequence {sequence!r} not found in data_2d_raw/, data_3d_raw/ or "
            f"data_poses_oxts/data_poses/ (sequences there: {found or 'none'})"
        )
    rig = read_kitti360_calibration(paths.calibration)
    oxts = read_oxts_dir(paths.oxts_dir)
    anchor = anchor_from_oxts(oxts.records[0])

    streams = []
    sensors = [("lidar", paths.velodyne_dir, paths.velodyne_dir / "data", ".bin")]
    sensors += [(c.name, paths.image_dir(c.name), paths.image_data_dir(c.name), ".png") for c in rig.cameras]
    for name, folder, data_dir, suffix in sensors:
        if not folder.is_dir():
            continue
        require_dir(data_dir, f"{name} frames")
        t_s = read_kitti_timestamps(folder / "timestamps.txt")
        streams.append(SensorStream(name, data_dir, folder / "timestamps.txt", t_s, list_frame_files(data_dir, suffix)))
    if not streams:
        raise FileNotFoundError(
            f"{paths.root}: sequence {sequence!r} has no sensor folder "
            f"({paths.velodyne_dir} or {paths.image_dir('cam_0').parent}/image_0i)"
        )
    frames = assemble_frames(streams, read_velodyne_bin)

    if ground_truth == "oxts":
        gt = PoseSeries(oxts.t_s, oxts_to_poses(oxts.records, LocalFrame(anchor)))
    else:
        poses = read_kitti360_poses(paths.root, sequence, anchor)
        t_of = {f.index: f.t_s for f in frames}
        keep = np.array([int(i) in t_of for i in poses.frame_index], dtype=bool)
        if not keep.all():
            dropped = poses.frame_index[~keep]
            shown = ", ".join(str(i) for i in dropped[:10]) + (", ..." if len(dropped) > 10 else "")
            warnings.warn(
                f"{paths.poses_txt}: {len(dropped)} of {len(keep)} poses are at frames without a timestamp "
                f"(frames {shown}); they are left out of the ground truth",
                stacklevel=2,
            )
        gt = PoseSeries(np.array([t_of[int(i)] for i in poses.frame_index[keep]]), poses.T_world_body[keep])
    if imu_source == "imu_csv" or (imu_source == "auto" and paths.imu_csv.is_file()):
        imu = read_imu_csv(require_file(paths.imu_csv, "IMU samples (imu_source='imu_csv')"))
    else:
        imu = imu_from_oxts(oxts.t_s, oxts.records, axes=oxts_imu_axes)
    return Drive(
        name=sequence,
        frames=frames,
        imu=imu,
        rig=rig,
        ground_truth=gt,
        anchor=anchor,
        root=paths.root,
    )
