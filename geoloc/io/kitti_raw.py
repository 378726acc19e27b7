"""Reader of KITTI raw drives (Geiger et al. 2013), exactly as published.

Layout::

    <root>/<date>/calib_cam_to_cam.txt, calib_imu_to_velo.txt, calib_velo_to_cam.txt
    <root>/<date>/<date>_drive_<nnnn>_sync/            (or _extract)
        image_00/ .. image_03/   timestamps.txt, data/<10 digits>.png
        velodyne_points/         timestamps.txt, data/<10 digits>.bin   (_extract: .txt)
        oxts/                    timestamps.txt, data/<10 digits>.txt   (dataformat.txt: the 30 fields)

Frames and calibration (docs/formats/kitti.md):

- body = the OXTS/IMU frame (x forward, y left, z up): ``T_body_imu`` = identity;
- lidar: ``T_body_lidar = inv(T_velo_imu)`` from calib_imu_to_velo.txt;
- cameras ``cam_0`` .. ``cam_3`` (image_00 .. image_03). ``_sync`` images are rectified: pinhole intrinsics from
  ``P_rect_0i``, size ``S_rect_0i``; the rectified camera i is the rectified camera 0 (``R_rect_00`` applied
  to camera 0 of calib_velo_to_cam.txt) moved by ``K^-1 P_rect_0i[:, 3]``. ``_extract`` images are not
  rectified: intrinsics ``K_0i`` / ``S_0i`` and pose ``R_0i``, ``T_0i``; their lens distortion ``D_0i`` is not
  modelled (a warning says so);
- ground truth and anchor from OXTS (geoloc.io.oxts); IMU from OXTS (``ax ay az`` / ``wx wy wz``).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Literal

import numpy as np

from geoloc.geo import LocalFrame
from geoloc.geometry import inv_T, make_T
from geoloc.io.kitti_common import (
    KittiCalibFile,
    SensorStream,
    assemble_frames,
    list_frame_files,
    read_kitti_calib,
    read_kitti_timestamps,
    read_velodyne_bin,
    read_velodyne_txt,
    require_dir,
    require_file,
)
from geoloc.io.oxts import anchor_from_oxts, imu_from_oxts, oxts_to_poses, read_oxts_dir
from geoloc.types import Camera, Drive, PinholeIntrinsics, PoseSeries, Rig

__all__ = ["read_kitti_raw_calibration", "read_kitti_raw_drive", "N_CAMERAS"]

N_CAMERAS = 4


def _rigid(calib: KittiCalibFile, r_key: str = "R", t_key: str = "T") -> np.ndarray:
    return make_T(calib.array(r_key, (3, 3)), calib.array(t_key, (3,)))


def read_kitti_raw_calibration(date_dir: Path, rectified: bool = True) -> Rig:
    """Reads the three calibration files of a KITTI raw date folder into a Rig (body = IMU frame).

    Args:
        date_dir: ``<root>/<date>``.
        rectified: cameras of ``_sync`` drives (rectified, from ``P_rect_0i``); False for ``_extract`` drives
            (unrectified ``K_0i``, ``R_0i``, ``T_0i``).

    Raises:
        FileNotFoundError: a calibration file is missing.
        KeyError, ValueError: a missing entry, wrong number of values, NaN/inf (message names file and line).
    """
    date_dir = Path(date_dir)
    imu_to_velo = read_kitti_calib(require_file(date_dir / "calib_imu_to_velo.txt", "IMU -> Velodyne calibration"))
    velo_to_cam = read_kitti_calib(require_file(date_dir / "calib_velo_to_cam.txt", "Velodyne -> camera 0"))
    cam_to_cam = read_kitti_calib(require_file(date_dir / "calib_cam_to_cam.txt", "camera intrinsics"))
    T_velo_imu = _rigid(imu_to_velo)
    T_cam0_velo = _rigid(velo_to_cam)
    T_cam0_imu = T_cam0_velo @ T_velo_imu  # T_body_imu = identity: imu == body
    cameras = []
    for i in range(N_CAMERAS):
        if rectified:
            P = cam_to_cam.array(f"P_rect_{i:02d}", (3, 4))
            K = P[:, :3]
            w, h = cam_to_cam.size_px(f"S_rect_{i:02d}")
            T_recti_rect0 = make_T(np.eye(3), np.linalg.solve(K, P[:, 3]))
            T_rect0_cam0 = make_T(cam_to_cam.array("R_rect_00", (3, 3)), np.zeros(3))
            T_cam_body = T_recti_rect0 @ T_rect0_cam0 @ T_cam0_imu
        else:
            K = cam_to_cam.array(f"K_{i:02d}", (3, 3))
            w, h = cam_to_cam.size_px(f"S_{i:02d}")
            T_cam_body = _rigid(cam_to_cam, f"R_{i:02d}", f"T_{i:02d}") @ T_cam0_imu
        intr = PinholeIntrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), w, h)
        cameras.append(Camera(f"cam_{i}", intr, inv_T(T_cam_body)))
    return Rig(cameras=tuple(cameras), T_body_lidar=inv_T(T_velo_imu), T_body_imu=np.eye(4))


def read_kitti_raw_drive(drive_dir: Path, oxts_imu_axes: Literal["body", "level"] = "body") -> Drive:
    """Opens a KITTI raw drive folder (``<root>/<date>/<date>_drive_<nnnn>_sync`` or ``_extract``).

    The calibration is read from the parent ``<date>/`` folder. Sensor folders (image_0i, velodyne_points) that
    are absent are left out of the drive; ``oxts/`` is required (anchor, ground truth and IMU). No image or
    scan is read: frames load them lazily.

    Args:
        drive_dir: the drive folder.
        oxts_imu_axes: which OXTS vectors become the IMU samples: ``"body"`` (``ax ay az`` / ``wx wy wz``) or
            ``"level"`` (``af al au`` / ``wf wl wu``); see :func:`geoloc.io.oxts.imu_from_oxts`.

    Returns:
        Drive with frames (one per timestamp index; time of the lidar, else of the first camera), IMU from
        OXTS, the rig, ground truth ``T_world_body`` from OXTS, anchor = the first OXTS record.

    Raises:
        FileNotFoundError, KittiFormatError, ValueError: see docs/formats/kitti.md (missing-frame policy).
    """
    drive_dir = Path(drive_dir)
    if oxts_imu_axes not in ("body", "level"):
        raise ValueError(f"read_kitti_raw_drive: oxts_imu_axes must be 'body' or 'level', got {oxts_imu_axes!r}")
    require_dir(drive_dir, "KITTI raw drive <date>_drive_<nnnn>_sync or _extract")
    extract = drive_dir.name.endswith("_extract")
    rig = read_kitti_raw_calibration(drive_dir.parent, rectified=not extract)
    if extract:
        warnings.warn(
            f"{drive_dir}: _extract images are not rectified; the rig's pinhole intrinsics (K_0i) ignore the "
            "lens distortion D_0i of calib_cam_to_cam.txt",
            stacklevel=2,
        )
    oxts = read_oxts_dir(drive_dir / "oxts")
    anchor = anchor_from_oxts(oxts.records[0])
    T_world_body = oxts_to_poses(oxts.records, LocalFrame(anchor))

    streams = []
    sensors = [("lidar", drive_dir / "velodyne_points", ".txt" if extract else ".bin")]
    sensors += [(f"cam_{i}", drive_dir / f"image_{i:02d}", ".png") for i in range(N_CAMERAS)]
    for name, folder, suffix in sensors:
        if not folder.is_dir():
            continue
        data_dir = require_dir(folder / "data", f"{name} frames")
        t_s = read_kitti_timestamps(folder / "timestamps.txt")
        streams.append(SensorStream(name, data_dir, folder / "timestamps.txt", t_s, list_frame_files(data_dir, suffix)))
    frames = assemble_frames(streams, read_velodyne_txt if extract else read_velodyne_bin)
    return Drive(
        name=drive_dir.name,
        frames=frames,
        imu=imu_from_oxts(oxts.t_s, oxts.records, axes=oxts_imu_axes),
        rig=rig,
        ground_truth=PoseSeries(oxts.t_s, T_world_body),
        anchor=anchor,
        root=drive_dir,
    )
