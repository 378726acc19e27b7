"""Tiny KITTI raw and KITTI-360 drives in exactly the published formats, written into a test's tmp_path.

The files are written the way the datasets write them (``%e`` calibration numbers, ``%.14g`` OXTS values,
nanosecond timestamps, OpenCV ``%YAML:1.0`` fisheye files), independently of geoloc's writer, from a plausible
synthetic vehicle: the numbers are made up, the layouts and conventions are the published ones (KITTI-360's
GPS/IMU "pose" frame: x forward, y right, z down).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from geoloc.geo import GeoAnchor, LocalFrame
from geoloc.geometry import make_T, rpy_to_R
from geoloc.io.kitti_common import format_kitti_timestamp

DATE = "2011_09_26"
RAW_DRIVE = f"{DATE}_drive_0042_sync"
SEQ = "2013_05_28_drive_0042_sync"
T0_S = 1317042145.964389445  # 2011-09-26 13:02:25.964389445 UTC
DT_S = 0.1
LAT0_DEG, LON0_DEG, ALT0_M = 49.015003823272, 8.4342971002335, 116.43032836914
SPEED_MPS = 10.0
YAW0_RAD = 0.6
PERSP_SIZE_PX = (24, 10)
FISH_SIZE_PX = (12, 12)

# Camera optical axes (x right, y down, z forward) in a forward-left-up vehicle frame, and in KITTI-360's
# forward-right-down pose frame.
R_FLU_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R_FRD_CAM = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _e(values) -> str:
    return " ".join(f"{v:e}" for v in np.asarray(values, float).reshape(-1))


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# ---------------------------------------------------------------- vehicle motion and OXTS


@dataclass(frozen=True)
class Motion:
    """The synthetic drive: constant speed along a gentle left curve, small roll and pitch."""

    t_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    up_m: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray


def motion(n: int) -> Motion:
    k = np.arange(n, dtype=float)
    t = T0_S + DT_S * k
    yaw = YAW0_RAD + 0.02 * k
    s = SPEED_MPS * DT_S
    east = np.concatenate([[0.0], np.cumsum(s * np.cos(yaw[:-1]))])
    north = np.concatenate([[0.0], np.cumsum(s * np.sin(yaw[:-1]))])
    return Motion(t, east, north, 0.05 * k, 0.02 + 0.001 * k, -0.01 + 0.0005 * k, yaw)


def oxts_line(m: Motion, i: int) -> str:
    """An OXTS record (30 fields) for step i, written with %.14g like the KITTI files."""
    frame = LocalFrame(GeoAnchor(LAT0_DEG, LON0_DEG, ALT0_M))
    lat, lon = frame.to_geo(m.east_m[i], m.north_m[i])
    ve, vn = SPEED_MPS * np.cos(m.yaw_rad[i]), SPEED_MPS * np.sin(m.yaw_rad[i])
    acc = [0.1 * i, 0.2, 9.81 + 0.01 * i]  # ax ay az (body)
    gyr = [0.001, -0.002, 0.2]  # wx wy wz (body)
    values = [float(lat), float(lon), ALT0_M + m.up_m[i], m.roll_rad[i], m.pitch_rad[i], m.yaw_rad[i]]
    values += [vn, ve, SPEED_MPS, 0.0, 0.0, *acc, *acc, *gyr, *gyr, 0.03, 0.01]
    return " ".join(f"{v:.14g}" for v in values) + " 4 11 6 6 6\n"


def write_oxts_dir(oxts_dir: Path, m: Motion, skip: tuple[int, ...] = ()) -> None:
    """oxts/timestamps.txt, oxts/data/<n>.txt (records in ``skip`` are not written) and dataformat.txt."""
    _write(oxts_dir / "timestamps.txt", "".join(format_kitti_timestamp(t) + "\n" for t in m.t_s))
    (oxts_dir / "data").mkdir(parents=True, exist_ok=True)
    for i in range(len(m.t_s)):
        if i not in skip:
            (oxts_dir / "data" / f"{i:010d}.txt").write_text(oxts_line(m, i))
    names = "lat lon alt roll pitch yaw vn ve vf vl vu ax ay ay af al au wx wy wz wf wl wu".split()
    names += "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode".split()
    _write(oxts_dir / "dataformat.txt", "".join(f"{n}: field\n" for n in names))


# ---------------------------------------------------------------- sensor data


def scan_points(i: int) -> np.ndarray:
    """The (5, 4) float32 points (x, y, z, reflectance) of scan i."""
    rng = np.random.default_rng(i)
    return rng.uniform(-20, 20, (5, 4)).astype(np.float32)


def image(i: int, size_px: tuple[int, int], grey: bool = False) -> np.ndarray:
    """A deterministic uint8 RGB (or grey) test image of size (width, height)."""
    rng = np.random.default_rng(1000 + i)
    w, h = size_px
    return rng.integers(0, 256, (h, w) if grey else (h, w, 3), dtype=np.uint8)


def write_sensor(
    folder: Path, data_name: str, suffix: str, n: int, skip: tuple[int, ...], content, placeholder: bool
) -> None:
    """timestamps.txt + <data_name>/<n><suffix>; ``content(i)`` gives an image array or scan points."""
    _write(folder / "timestamps.txt", "".join(format_kitti_timestamp(T0_S + DT_S * i + 0.001) + "\n" for i in range(n)))
    data = folder / data_name
    data.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        if i in skip:
            continue
        path = data / f"{i:010d}{suffix}"
        if placeholder:
            path.touch()
        elif suffix == ".png":
            img = content(i)
            cv2.imwrite(str(path), img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        else:
            path.write_bytes(content(i).tobytes())


# ---------------------------------------------------------------- KITTI raw

RAW_T_VELO_IMU = make_T(rpy_to_R(0.002, -0.003, 0.001), [-0.81, 0.32, -0.80])
RAW_T_CAM0_VELO = make_T(R_FLU_CAM.T @ rpy_to_R(0.001, 0.004, -0.002), [-0.004, -0.076, -0.272])
RAW_R_RECT_00 = rpy_to_R(0.004, -0.007, 0.01)
RAW_F_PX, RAW_CX_PX, RAW_CY_PX = 721.5377, 609.5593, 172.854
RAW_BASELINE_X_M = (0.0, -0.537, 0.06, -0.47)  # rectified camera i centre along x of rectified camera 0


def write_kitti_raw_calib(date_dir: Path) -> None:
    """calib_imu_to_velo.txt, calib_velo_to_cam.txt, calib_cam_to_cam.txt of a date folder."""
    _write(
        date_dir / "calib_imu_to_velo.txt",
        f"calib_time: 25-May-2012 16:47:16\nR: {_e(RAW_T_VELO_IMU[:3, :3])}\nT: {_e(RAW_T_VELO_IMU[:3, 3])}\n",
    )
    _write(
        date_dir / "calib_velo_to_cam.txt",
        f"calib_time: 15-Mar-2012 11:37:16\nR: {_e(RAW_T_CAM0_VELO[:3, :3])}\nT: {_e(RAW_T_CAM0_VELO[:3, 3])}\n"
        f"delta_f: {_e([0, 0])}\ndelta_c: {_e([0, 0])}\n",
    )
    K = np.array([[RAW_F_PX, 0, RAW_CX_PX], [0, RAW_F_PX, RAW_CY_PX], [0, 0, 1]])
    lines = ["calib_time: 09-Jan-2012 13:57:47", f"corner_dist: {9.95e-02:e}"]
    for i in range(4):
        P = np.hstack([K, (K @ [-RAW_BASELINE_X_M[i], 0.0, 0.0])[:, None]])
        lines += [
            f"S_{i:02d}: {_e([1392, 512])}",
            f"K_{i:02d}: {_e(K + [[10.0 * i, 0, 0], [0, 0, 0], [0, 0, 0]])}",
            f"D_{i:02d}: {_e([-0.37, 0.2, 0.002, 0.001, -0.07])}",
            f"R_{i:02d}: {_e(rpy_to_R(0.0, 0.0, 0.01 * i))}",
            f"T_{i:02d}: {_e([RAW_BASELINE_X_M[i], 0.0, 0.0])}",
            f"S_rect_{i:02d}: {_e(PERSP_SIZE_PX)}",
            f"R_rect_{i:02d}: {_e(RAW_R_RECT_00 if i == 0 else rpy_to_R(0.0, 0.01, 0.0))}",
            f"P_rect_{i:02d}: {_e(P)}",
        ]
    _write(date_dir / "calib_cam_to_cam.txt", "\n".join(lines) + "\n")


def write_kitti_raw_drive(
    root: Path,
    n: int = 3,
    cameras: tuple[int, ...] = (0, 1, 2, 3),
    lidar: bool = True,
    skip: dict[str, tuple[int, ...]] | None = None,
    placeholder: bool = False,
) -> Path:
    """A KITTI raw ``_sync`` drive of ``n`` frames under ``root/<date>/``; returns the drive folder.

    Args:
        skip: sensor (``lidar``, ``cam_i``, ``oxts``) -> frame numbers whose file is not written.
        placeholder: write empty image/scan files (for tests that must not read them).
    """
    skip = skip or {}
    date_dir = root / DATE
    write_kitti_raw_calib(date_dir)
    drive = date_dir / RAW_DRIVE
    m = motion(n)
    write_oxts_dir(drive / "oxts", m, skip.get("oxts", ()))
    if lidar:
        write_sensor(drive / "velodyne_points", "data", ".bin", n, skip.get("lidar", ()), scan_points, placeholder)
    for c in cameras:
        grey = c < 2
        write_sensor(
            drive / f"image_{c:02d}", "data", ".png", n, skip.get(f"cam_{c}", ()),
            lambda i, g=grey: image(i, PERSP_SIZE_PX, g), placeholder,
        )  # fmt: skip
    return drive


# ---------------------------------------------------------------- KITTI-360

# T_pose_cam of the four cameras (unrectified), KITTI-360 pose frame: x forward, y right, z down.
K360_T_POSE_CAM = {
    "image_00": make_T(R_FRD_CAM @ rpy_to_R(0.1, 0.03, 0.0), [1.55, 0.01, -0.65]),
    "image_01": make_T(R_FRD_CAM @ rpy_to_R(0.1, 0.02, 0.0), [1.57, 0.60, -0.66]),
    # fisheyes look sideways: image_02 to the left (-y in FRD, image right = forward), image_03 to the right
    "image_02": make_T(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), [0.75, -0.48, -0.78]),
    "image_03": make_T(np.array([[-1.0, 0, 0], [0, 0, 1], [0, 1, 0]]), [0.73, 0.47, -0.79]),
}
K360_T_VELO_CAM0 = make_T(R_FLU_CAM @ rpy_to_R(0.08, 0.04, 0.0), [0.80, 0.30, -0.18])
K360_R_RECT = {0: rpy_to_R(0.002, -0.003, 0.004), 1: rpy_to_R(-0.001, 0.002, 0.003)}
K360_F_PX, K360_CX_PX, K360_CY_PX = 552.554261, 682.049453, 238.769549
K360_MEI = {
    "image_02": dict(xi=2.2134, k1=0.0168, k2=1.6549, p1=4.2e-4, p2=4.2e-4),
    "image_03": dict(xi=2.5535, k1=0.0344, k2=1.7852, p1=1.4e-4, p2=-3.6e-4),
}
K360_MEI["image_02"].update(gamma1=1336.3, gamma2=1335.8, u0=716.9, v0=705.8)
K360_MEI["image_03"].update(gamma1=1485.4, gamma2=1484.0, u0=698.9, v0=698.2)


def write_kitti360_calibration(calib: Path) -> None:
    lines = [f"{name}: {' '.join(f'{v:.10f}' for v in T[:3].reshape(-1))}" for name, T in K360_T_POSE_CAM.items()]
    _write(calib / "calib_cam_to_pose.txt", "\n".join(lines) + "\n")
    _write(calib / "calib_cam_to_velo.txt", " ".join(f"{v:.10g}" for v in K360_T_VELO_CAM0[:3].reshape(-1)) + "\n")
    K = np.array([[K360_F_PX, 0, K360_CX_PX], [0, K360_F_PX, K360_CY_PX], [0, 0, 1]])
    persp = ["calib_time: 09-Jan-2012 13:57:47", f"corner_dist: {9.95e-02:e}"]
    for i in (0, 1):
        P = np.hstack([K, [[-K360_F_PX * 0.6 * i], [0], [0]]])
        persp += [
            f"S_{i:02d}: {_e([1392, 512])}",
            f"K_{i:02d}: {_e(K)}",
            f"D_{i:02d}: {_e([-0.34, 0.16, 0.0004, 0.0007, -0.0])}",
            f"R_{i:02d}: {_e(np.eye(3))}",
            f"T_{i:02d}: {_e([0.6 * i, 0, 0])}",
            f"S_rect_{i:02d}: {_e(PERSP_SIZE_PX)}",
            f"R_rect_{i:02d}: {_e(K360_R_RECT[i])}",
            f"P_rect_{i:02d}: {_e(P)}",
        ]
    _write(calib / "perspective.txt", "\n".join(persp) + "\n")
    for name, p in K360_MEI.items():
        _write(
            calib / f"{name}.yaml",
            "%YAML:1.0\n---\nmodel_type: MEI\ncamera_name: " + name + "\n"
            f"image_width: {FISH_SIZE_PX[0]}\nimage_height: {FISH_SIZE_PX[1]}\n"
            f"mirror_parameters:\n   xi: {p['xi']:.16e}\n"
            "distortion_parameters:\n" + "".join(f"   {k}: {p[k]:.16e}\n" for k in ("k1", "k2", "p1", "p2"))
            + "projection_parameters:\n" + "".join(f"   {k}: {p[k]:.16e}\n" for k in ("gamma1", "gamma2", "u0", "v0")),
        )  # fmt: skip


def write_kitti360(
    root: Path,
    n: int = 3,
    cameras: tuple[int, ...] = (0, 1, 2, 3),
    lidar: bool = True,
    skip: dict[str, tuple[int, ...]] | None = None,
    placeholder: bool = False,
    pose_frames: tuple[int, ...] | None = None,
) -> Path:
    """A KITTI-360 root holding sequence :data:`SEQ` of ``n`` frames; returns the root.

    Args:
        skip, placeholder: as :func:`write_kitti_raw_drive`.
        pose_frames: frames listed in poses.txt / cam0_to_world.txt (default: every other frame); () for none.
    """
    skip = skip or {}
    write_kitti360_calibration(root / "calibration")
    m = motion(n)
    write_oxts_dir(root / "data_poses_oxts" / "data_poses" / SEQ / "oxts", m, skip.get("oxts", ()))
    if lidar:
        write_sensor(
            root / "data_3d_raw" / SEQ / "velodyne_points", "data", ".bin", n, skip.get("lidar", ()), scan_points,
            placeholder,
        )  # fmt: skip
    for c in cameras:
        size = PERSP_SIZE_PX if c < 2 else FISH_SIZE_PX
        write_sensor(
            root / "data_2d_raw" / SEQ / f"image_{c:02d}", "data_rect" if c < 2 else "data_rgb", ".png", n,
            skip.get(f"cam_{c}", ()), lambda i, s=size: image(i, s), placeholder,
        )  # fmt: skip
    frames = tuple(range(0, n, 2)) if pose_frames is None else pose_frames
    if frames:
        write_kitti360_poses(root / "data_poses" / SEQ, m, frames)
    return root


def devkit_translation_m(lat_deg, lon_deg, alt_m, lat0_deg, lon0_deg, alt0_m) -> np.ndarray:
    """The KITTI devkits' convertOxtsToPose translation, written independently of geoloc: Mercator with the
    scale of the reference latitude, relative to the reference point, shape (3,)."""
    er = 6378137.0
    scale = np.cos(np.radians(lat0_deg))

    def merc(lat, lon):
        return scale * lon * np.pi * er / 180.0, scale * er * np.log(np.tan((90.0 + lat) * np.pi / 360.0))

    x, y = merc(lat_deg, lon_deg)
    x0, y0 = merc(lat0_deg, lon0_deg)
    return np.array([x - x0, y - y0, alt_m - alt0_m])


def kitti360_world_pose(m: Motion, i: int) -> np.ndarray:
    """T_world360_pose of step i, computed as kitti360Scripts' convertOxtsToPose + postprocessPoses do."""
    frame = LocalFrame(GeoAnchor(LAT0_DEG, LON0_DEG, ALT0_M))
    lat, lon = frame.to_geo(m.east_m[i], m.north_m[i])
    t = devkit_translation_m(float(lat), float(lon), ALT0_M + m.up_m[i], 48.9843445, 8.4295857, 0.0)
    T = make_T(rpy_to_R(m.roll_rad[i], m.pitch_rad[i], m.yaw_rad[i]), t)
    return T @ np.diag([1.0, -1.0, -1.0, 1.0])


def write_kitti360_poses(poses_dir: Path, m: Motion, frames: tuple[int, ...]) -> None:
    """poses.txt (frame + 3x4) and cam0_to_world.txt (frame + 4x4, rectified camera 0), as KITTI-360 writes them."""
    T_pose_rect0 = K360_T_POSE_CAM["image_00"] @ make_T(K360_R_RECT[0].T, np.zeros(3))
    poses, cams = [], []
    for i in frames:
        T = kitti360_world_pose(m, i)
        poses.append(f"{i} " + " ".join(f"{v:.9f}" for v in T[:3].reshape(-1)))
        cams.append(f"{i} " + " ".join(f"{v:.9f}" for v in (T @ T_pose_rect0).reshape(-1)))
    _write(poses_dir / "poses.txt", "\n".join(poses) + "\n")
    _write(poses_dir / "cam0_to_world.txt", "\n".join(cams) + "\n")
