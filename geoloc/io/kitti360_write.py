"""A streaming writer of drives in the KITTI-360 layout, read back by :func:`geoloc.io.kitti360.read_kitti360_drive`.

The simulator uses it so that synthetic drives go through the ordinary reader. Layout and frames are those of
geoloc.io.kitti360 (one :class:`~geoloc.io.kitti360.Kitti360Paths`). Conventions of what is written:

- calibration: the rig's cameras must be ``cam_0`` / ``cam_1`` (pinhole, written as rectified perspective
  cameras with ``R_rect_0i`` = identity) and ``cam_2`` / ``cam_3`` (MEI fisheyes); ``cam_0`` is required (the
  lidar is calibrated against it). ``T_body_imu`` must be the identity (KITTI-360 has no separate IMU frame).
- images: PNG through cv2 (RGB or grey uint8 arrays in); scans: ``.bin`` float32 (x, y, z, intensity).
- OXTS: one record per given time (the simulator gives 10 Hz), from poses by :func:`geoloc.io.oxts.poses_to_oxts`.
- poses.txt / cam0_to_world.txt in KITTI-360's world frame (geoloc.io.kitti360.local_to_kitti360_world).
- imu.csv: geoloc's generic IMU CSV (:func:`geoloc.io.generic_csv.write_imu_csv`).
- timestamps.txt of every sensor at :meth:`Kitti360Writer.close`; line i is frame i, empty when the sensor
  has no data at frame i.

Every file goes through geoloc.io.atomic (temporary file + rename); numbers are written at full precision
(shortest round-trip), so the same inputs give the same bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from geoloc.geo import GeoAnchor, LocalFrame
from geoloc.geometry import inv_T
from geoloc.io.atomic import write_bytes_atomic, write_text_atomic
from geoloc.io.generic_csv import write_imu_csv
from geoloc.io.kitti360 import (
    FISHEYE_CAMERAS,
    PERSPECTIVE_CAMERAS,
    T_BODY_POSE,
    Kitti360Paths,
    format_mei_yaml,
    local_to_kitti360_world,
)
from geoloc.io.kitti_common import format_floats, format_kitti_timestamps
from geoloc.io.oxts import OXTS_FIELD_NAMES, OXTS_RECORD_FIELDS, format_oxts_record, poses_to_oxts
from geoloc.types import ImuSamples, LidarScan, MeiIntrinsics, PinholeIntrinsics, Rig

__all__ = ["Kitti360Writer"]

_CALIB_TIME = "calib_time: 01-Jan-1970 00:00:00"  # a fixed value keeps the output deterministic


class Kitti360Writer:
    """Writes one KITTI-360 sequence, frame by frame.

    Example::

        with Kitti360Writer(root, "2013_05_28_drive_9000_sync", rig, anchor) as w:
            w.write_calibration()
            for i, (t, images, scan) in enumerate(frames):
                w.write_frame(i, t, images, scan)
            w.write_oxts(t_s, T_world_body, v_world, accel_body, gyro_body)
            w.write_poses(indices, T_world_body_at_indices)
            w.write_imu_csv(imu)
        # close() (called by the with-block) writes the timestamps.txt files.

    Args:
        root: the KITTI-360 root to write into (created as needed).
        sequence: the sequence folder name.
        rig: calibration in geoloc's body frame (see module docstring for what it must hold).
        anchor: the geo anchor of the poses given to :meth:`write_oxts` and :meth:`write_poses`.
    """

    def __init__(self, root: Path, sequence: str, rig: Rig, anchor: GeoAnchor):
        self.paths = Kitti360Paths(Path(root), sequence)
        self.rig = rig
        self.anchor = anchor
        self._frame = LocalFrame(anchor)
        names = [c.name for c in rig.cameras]
        for cam in rig.cameras:
            if cam.name in PERSPECTIVE_CAMERAS:
                if not isinstance(cam.intrinsics, PinholeIntrinsics):
                    raise ValueError(f"Kitti360Writer: {cam.name} must be a pinhole camera (KITTI-360 perspective)")
            elif cam.name in FISHEYE_CAMERAS:
                if not isinstance(cam.intrinsics, MeiIntrinsics):
                    raise ValueError(f"Kitti360Writer: {cam.name} must be an MEI camera (KITTI-360 fisheye)")
            else:
                raise ValueError(f"Kitti360Writer: camera {cam.name!r} has no KITTI-360 slot (cam_0 .. cam_3)")
        if "cam_0" not in names:
            raise ValueError(f"Kitti360Writer: the rig needs cam_0 (has {names})")
        if not np.allclose(rig.T_body_imu, np.eye(4), atol=1e-12):
            raise ValueError("Kitti360Writer: rig.T_body_imu must be the identity (KITTI-360's IMU is the pose frame)")
        # sensor name -> {frame index: t_s}
        self._stamps: dict[str, dict[int, float]] = {name: {} for name in ["lidar", *names]}
        self._closed = False

    # ---------------------------------------------------------------- calibration

    def write_calibration(self) -> None:
        """Writes calibration/: calib_cam_to_pose.txt, calib_cam_to_velo.txt, perspective.txt, image_0i.yaml."""
        p = self.paths
        T_pose_cam = {c.name: T_BODY_POSE @ c.T_body_cam for c in self.rig.cameras}  # R_rect = identity
        lines = []
        for name, folder in {**PERSPECTIVE_CAMERAS, **FISHEYE_CAMERAS}.items():
            if name in T_pose_cam:
                lines.append(f"{folder}: {format_floats(T_pose_cam[name][:3])}")
        write_text_atomic(p.cam_to_pose, "\n".join(lines) + "\n")
        T_velo_cam0 = inv_T(self.rig.T_body_lidar) @ self.rig.camera("cam_0").T_body_cam
        write_text_atomic(p.cam_to_velo, format_floats(T_velo_cam0[:3]) + "\n")

        T_cam0_body = inv_T(self.rig.camera("cam_0").T_body_cam)
        persp = [_CALIB_TIME, "corner_dist: 0.0"]
        for name in PERSPECTIVE_CAMERAS:
            if name not in T_pose_cam:
                continue
            cam = self.rig.camera(name)
            intr = cam.intrinsics
            i = int(name[-1])
            K = intr.K
            T_cam_cam0 = inv_T(cam.T_body_cam) @ inv_T(T_cam0_body)  # camera 0 -> camera i
            size = format_floats([intr.width_px, intr.height_px])
            P = np.hstack([K, (K @ T_cam_cam0[:3, 3])[:, None]])  # 4th column: informational, as in KITTI
            persp += [
                f"S_{i:02d}: {size}",
                f"K_{i:02d}: {format_floats(K)}",
                f"D_{i:02d}: {format_floats(np.zeros(5))}",
                f"R_{i:02d}: {format_floats(T_cam_cam0[:3, :3])}",
                f"T_{i:02d}: {format_floats(T_cam_cam0[:3, 3])}",
                f"S_rect_{i:02d}: {size}",
                f"R_rect_{i:02d}: {format_floats(np.eye(3))}",
                f"P_rect_{i:02d}: {format_floats(P)}",
            ]
        write_text_atomic(p.perspective, "\n".join(persp) + "\n")
        for name, folder in FISHEYE_CAMERAS.items():
            if name in T_pose_cam:
                write_text_atomic(p.fisheye_yaml(name), format_mei_yaml(folder, self.rig.camera(name).intrinsics))

    # ---------------------------------------------------------------- frames

    def write_frame(self, index: int, t_s: float, images: Mapping[str, np.ndarray], scan: LidarScan | None) -> None:
        """Writes one frame's images and scan now; their timestamps go to timestamps.txt at :meth:`close`.

        Args:
            index: frame number (file name ``<10 digits>``), >= 0; each sensor at most once per index.
            t_s: the frame's time, Unix seconds (the same for every sensor of the frame).
            images: camera name -> uint8 image, RGB (H, W, 3) or grey (H, W), of the rig camera's size.
            scan: points in the lidar frame, or None.
        """
        self._check_open()
        if index < 0:
            raise ValueError(f"Kitti360Writer.write_frame: index must be >= 0, got {index}")
        if not np.isfinite(t_s):
            raise ValueError(f"Kitti360Writer.write_frame: frame {index}: t_s={t_s!r} is not finite")
        for name, image in images.items():
            if name not in self._stamps or name == "lidar":
                raise KeyError(f"Kitti360Writer.write_frame: frame {index}: no camera {name!r} in the rig")
            intr = self.rig.camera(name).intrinsics
            img = np.asarray(image)
            if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
                raise ValueError(f"frame {index}, {name}: expected uint8 (H, W, 3) RGB or (H, W), got {img.dtype} "
                                 f"{img.shape}")  # fmt: skip
            if img.shape[:2] != (intr.height_px, intr.width_px):
                raise ValueError(f"frame {index}, {name}: image {img.shape[:2]} is not the camera's "
                                 f"({intr.height_px}, {intr.width_px})")  # fmt: skip
            bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
            ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
            if not ok:
                raise ValueError(f"frame {index}, {name}: PNG encoding failed")
            write_bytes_atomic(self.paths.image_data_dir(name) / f"{index:010d}.png", png.tobytes())
            self._stamp(name, index, t_s)
        if scan is not None:
            data = np.column_stack([scan.points_lidar, scan.intensity]).astype("<f4")
            write_bytes_atomic(self.paths.velodyne_dir / "data" / f"{index:010d}.bin", data.tobytes())
            self._stamp("lidar", index, t_s)

    def _stamp(self, sensor: str, index: int, t_s: float) -> None:
        if index in self._stamps[sensor]:
            raise ValueError(f"Kitti360Writer: frame {index} of {sensor} written twice")
        self._stamps[sensor][index] = float(t_s)

    # ---------------------------------------------------------------- poses, OXTS, IMU

    def write_oxts(
        self,
        t_s: np.ndarray,
        T_world_body: np.ndarray,
        velocity_world_mps: np.ndarray,
        accel_body_mps2: np.ndarray,
        gyro_body_radps: np.ndarray,
    ) -> None:
        """Writes oxts/data/<n>.txt, oxts/timestamps.txt and oxts/dataformat.txt.

        Args:
            t_s: shape (N,) record times (Unix seconds), strictly increasing; 10 Hz like KITTI-360.
            T_world_body: shape (N, 4, 4) in the world frame of ``anchor``.
            velocity_world_mps: shape (N, 3); accel_body_mps2: shape (N, 3) specific force in the body (IMU)
                frame; gyro_body_radps: shape (N, 3).
        """
        self._check_open()
        t = np.asarray(t_s, np.float64).reshape(-1)
        if len(t) == 0 or not np.all(np.isfinite(t)) or (len(t) > 1 and not np.all(np.diff(t) > 0)):
            raise ValueError("Kitti360Writer.write_oxts: t_s must be non-empty, finite and strictly increasing")
        records = poses_to_oxts(T_world_body, velocity_world_mps, accel_body_mps2, gyro_body_radps, self._frame)
        if len(records) != len(t):
            raise ValueError(f"Kitti360Writer.write_oxts: {len(t)} times for {len(records)} poses")
        oxts = self.paths.oxts_dir
        for i, rec in enumerate(records):
            write_text_atomic(oxts / "data" / f"{i:010d}.txt", format_oxts_record(rec))
        write_text_atomic(oxts / "timestamps.txt", format_kitti_timestamps(t))
        fields = (f"{short}: {name}" for short, name in zip(OXTS_FIELD_NAMES, OXTS_RECORD_FIELDS, strict=True))
        write_text_atomic(oxts / "dataformat.txt", "\n".join(fields) + "\n")

    def write_poses(self, frame_indices: Sequence[int] | np.ndarray, T_world_body: np.ndarray) -> None:
        """Writes data_poses/<seq>/poses.txt (``T_world360_pose``) and cam0_to_world.txt (rectified camera 0).

        Args:
            frame_indices: shape (N,) increasing frame numbers.
            T_world_body: shape (N, 4, 4) in the world frame of ``anchor``.
        """
        self._check_open()
        idx = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
        T = np.asarray(T_world_body, np.float64).reshape(-1, 4, 4)
        if len(idx) != len(T):
            raise ValueError(f"Kitti360Writer.write_poses: {len(idx)} indices for {len(T)} poses")
        if len(idx) > 1 and not np.all(np.diff(idx) > 0):
            raise ValueError("Kitti360Writer.write_poses: frame indices must increase")
        T360_pose = local_to_kitti360_world(T @ T_BODY_POSE, self._frame)
        T360_cam0 = local_to_kitti360_world(T @ self.rig.camera("cam_0").T_body_cam, self._frame)
        poses = "".join(f"{i} {format_floats(M[:3])}\n" for i, M in zip(idx, T360_pose, strict=True))
        cams = "".join(f"{i} {format_floats(M)}\n" for i, M in zip(idx, T360_cam0, strict=True))
        write_text_atomic(self.paths.poses_txt, poses)
        write_text_atomic(self.paths.cam0_to_world, cams)

    def write_imu_csv(self, imu: ImuSamples) -> None:
        """Writes data_poses_oxts/data_poses/<seq>/imu.csv (IMU frame = body frame), which the reader prefers."""
        self._check_open()
        write_imu_csv(self.paths.imu_csv, imu)

    # ---------------------------------------------------------------- closing

    def close(self) -> None:
        """Writes the timestamps.txt of every sensor that received data. Idempotent."""
        if self._closed:
            return
        for sensor, stamps in self._stamps.items():
            if not stamps:
                continue
            folder = self.paths.velodyne_dir if sensor == "lidar" else self.paths.image_dir(sensor)
            n = max(stamps) + 1
            write_text_atomic(folder / "timestamps.txt", format_kitti_timestamps([stamps.get(i) for i in range(n)]))
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("Kitti360Writer: already closed")

    def __enter__(self) -> Kitti360Writer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
