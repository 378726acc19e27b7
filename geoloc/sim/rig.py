"""The simulated vehicle's sensor rig: a KITTI-360-like car by default, or a ring of pinhole cameras.

Frames follow docs/CONVENTIONS.md. The body frame is the KITTI-360 "pose" frame (the GPS/IMU unit), here with
x forward, y left, z up; its origin sits ``BODY_HEIGHT_M`` above the road. Mounting positions and angles are
rounded from KITTI-360's ``calib_cam_to_pose.txt`` / ``calib_cam_to_velo.txt`` (converted to x-forward, y-left,
z-up), intrinsics from its ``perspective.txt`` and ``image_02.yaml`` / ``image_03.yaml``, scaled to the chosen
resolution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoloc.geometry import make_T, rot_z
from geoloc.types import Camera, MeiIntrinsics, PinholeIntrinsics, Rig

__all__ = ["BODY_HEIGHT_M", "RigConfig", "build_rig", "kitti360_rig", "ring_rig", "R_body_cam_looking"]

BODY_HEIGHT_M = 0.93
"""Height of the body origin (the IMU) above the road surface, metres (KITTI's OXTS unit is at about 0.93 m)."""

# KITTI-360 full-resolution intrinsics (rectified perspective cameras; MEI fisheyes).
_PERSP_SIZE_PX = (1408, 376)
_PERSP_F_PX, _PERSP_CX_PX, _PERSP_CY_PX = 552.554261, 682.049453, 238.769549
_FISHEYE_SIZE_PX = (1400, 1400)
_MEI = dict(xi=2.2134048, k1=0.016798, k2=1.6548773, p1=4.2224e-04, p2=4.2462e-04)
_MEI_GAMMA_PX, _MEI_U0_PX, _MEI_V0_PX = (1336.3221, 1335.7883), 716.9432, 705.7650


@dataclass
class RigConfig:
    """Which rig to simulate.

    Attributes:
        kind: ``kitti360`` (front stereo pair + two side MEI fisheyes) or ``ring`` (``ring_cameras`` pinhole
            cameras evenly spaced in yaw).
        perspective_width_px, perspective_height_px: resolution of the pinhole cameras (KITTI-360: 1408 x 376;
            the default is half of it, chosen for simulation speed).
        fisheye_size_px: width = height of the fisheye images (KITTI-360: 1400; the default is a quarter).
        front_pitch_deg: downward tilt of the front cameras.
        stereo_baseline_m: distance between cam_0 and cam_1 (cam_1 on the right).
        ring_cameras: number of cameras of the ``ring`` rig.
        ring_hfov_deg: horizontal field of view of each ``ring`` camera.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "perspective_width_px": ">=8",
        "perspective_height_px": ">=8",
        "fisheye_size_px": ">=8",
        "stereo_baseline_m": ">=0",
        "ring_cameras": ">=1",
        "ring_hfov_deg": "(1, 179)",
    }

    kind: str = "kitti360"
    perspective_width_px: int = 704
    perspective_height_px: int = 188
    fisheye_size_px: int = 352
    front_pitch_deg: float = 5.0
    stereo_baseline_m: float = 0.60
    ring_cameras: int = 6
    ring_hfov_deg: float = 75.0


def R_body_cam_looking(forward_body: np.ndarray, right_body: np.ndarray) -> np.ndarray:
    """Rotation of an optical frame (x right, y down, z forward) whose axes are given in the body frame.

    Args:
        forward_body: viewing direction (camera z), shape (3,).
        right_body: image right (camera x), shape (3,); made orthogonal to ``forward_body``.

    Returns:
        ``R_body_cam``, shape (3, 3).
    """
    z = np.asarray(forward_body, float)
    z = z / np.linalg.norm(z)
    x = np.asarray(right_body, float) - z * np.dot(right_body, z)
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _scaled_pinhole(width_px: int, height_px: int) -> PinholeIntrinsics:
    sx, sy = width_px / _PERSP_SIZE_PX[0], height_px / _PERSP_SIZE_PX[1]
    return PinholeIntrinsics(
        fx_px=_PERSP_F_PX * sx,
        fy_px=_PERSP_F_PX * sy,
        cx_px=(_PERSP_CX_PX + 0.5) * sx - 0.5,
        cy_px=(_PERSP_CY_PX + 0.5) * sy - 0.5,
        width_px=width_px,
        height_px=height_px,
    )


def _scaled_mei(size_px: int) -> MeiIntrinsics:
    s = size_px / _FISHEYE_SIZE_PX[0]
    return MeiIntrinsics(
        **_MEI,
        gamma1_px=_MEI_GAMMA_PX[0] * s,
        gamma2_px=_MEI_GAMMA_PX[1] * s,
        u0_px=(_MEI_U0_PX + 0.5) * s - 0.5,
        v0_px=(_MEI_V0_PX + 0.5) * s - 0.5,
        width_px=size_px,
        height_px=size_px,
    )


def _T_body_lidar() -> np.ndarray:
    # Velodyne on the roof, 1.73 m above the road, x forward like the body.
    return make_T(np.eye(3), [0.80, 0.0, 1.73 - BODY_HEIGHT_M])


def _T_body_imu() -> np.ndarray:
    return np.eye(4)  # KITTI-360's pose frame is the IMU's


def kitti360_rig(cfg: RigConfig | None = None) -> Rig:
    """KITTI-360-like rig: ``cam_0``/``cam_1`` front stereo (rectified pinhole), ``cam_2`` left and ``cam_3``
    right MEI fisheyes, the lidar on the roof, the IMU at the body origin."""
    cfg = cfg or RigConfig()
    pitch = np.deg2rad(cfg.front_pitch_deg)
    R_front = R_body_cam_looking([np.cos(pitch), 0.0, -np.sin(pitch)], [0.0, -1.0, 0.0])
    cam_z_m = 1.65 - BODY_HEIGHT_M  # KITTI's cameras are 1.65 m above the road
    persp = _scaled_pinhole(cfg.perspective_width_px, cfg.perspective_height_px)
    fish = _scaled_mei(cfg.fisheye_size_px)
    cameras = (
        Camera("cam_0", persp, make_T(R_front, [1.58, 0.0, cam_z_m])),
        Camera("cam_1", persp, make_T(R_front, [1.58, -cfg.stereo_baseline_m, cam_z_m])),
        Camera("cam_2", fish, make_T(R_body_cam_looking([0, 1, 0], [1, 0, 0]), [0.72, 0.45, 0.78])),
        Camera("cam_3", fish, make_T(R_body_cam_looking([0, -1, 0], [-1, 0, 0]), [0.70, -0.45, 0.78])),
    )
    return Rig(cameras=cameras, T_body_lidar=_T_body_lidar(), T_body_imu=_T_body_imu())


def ring_rig(cfg: RigConfig | None = None) -> Rig:
    """A ring of identical pinhole cameras (``cam_0`` looking forward, then counter-clockwise) on the roof."""
    cfg = cfg or RigConfig(kind="ring")
    if cfg.ring_cameras < 1:
        raise ValueError(f"rig.ring_cameras: must be >= 1, got {cfg.ring_cameras}")
    if not 1.0 < cfg.ring_hfov_deg < 179.0:
        raise ValueError(f"rig.ring_hfov_deg: must be in (1, 179), got {cfg.ring_hfov_deg}")
    w, h = cfg.perspective_width_px, cfg.perspective_height_px
    f_px = 0.5 * w / np.tan(0.5 * np.deg2rad(cfg.ring_hfov_deg))
    intr = PinholeIntrinsics(f_px, f_px, 0.5 * (w - 1), 0.5 * (h - 1), w, h)
    pitch = np.deg2rad(cfg.front_pitch_deg)
    cameras = []
    for i in range(cfg.ring_cameras):
        Rz = rot_z(2.0 * np.pi * i / cfg.ring_cameras)
        fwd = Rz @ [np.cos(pitch), 0.0, -np.sin(pitch)]
        R = R_body_cam_looking(fwd, Rz @ [0.0, -1.0, 0.0])
        cameras.append(Camera(f"cam_{i}", intr, make_T(R, [0.8, 0.0, 1.80 - BODY_HEIGHT_M] + 0.3 * Rz[:, 0])))
    return Rig(cameras=tuple(cameras), T_body_lidar=_T_body_lidar(), T_body_imu=_T_body_imu())


def build_rig(cfg: RigConfig) -> Rig:
    """The rig that ``cfg.kind`` names."""
    for name, value in (
        ("perspective_width_px", cfg.perspective_width_px),
        ("perspective_height_px", cfg.perspective_height_px),
        ("fisheye_size_px", cfg.fisheye_size_px),
    ):
        if value < 8:
            raise ValueError(f"rig.{name}: must be >= 8 pixels, got {value}")
    if cfg.kind == "kitti360":
        return kitti360_rig(cfg)
    if cfg.kind == "ring":
        return ring_rig(cfg)
    raise ValueError(f"rig.kind: unknown rig {cfg.kind!r} (expected 'kitti360' or 'ring')")
