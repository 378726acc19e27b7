"""Rigid transforms in the ``T_a_b`` notation (see docs/CONVENTIONS.md).

``T_a_b`` is a 4x4 homogeneous matrix (or 3x3 for SE(2)) that maps points expressed in frame ``b`` into frame
``a``: ``p_a = T_a_b @ p_b`` and ``T_a_c = T_a_b @ T_b_c``. Rotations follow the same rule (``R_a_b``).
All functions are pure numpy and accept a leading batch dimension where stated.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "make_T",
    "inv_T",
    "transform_points",
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_to_R",
    "R_to_rpy",
    "yaw_of_R",
    "wrap_angle_rad",
    "se2_from_xy_yaw",
    "xy_yaw_of_T",
    "T_from_xy_yaw",
    "with_xy_yaw",
    "unit_from_azimuth_elevation",
    "relative_xy_yaw",
    "compose_xy_yaw",
]


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Builds homogeneous transforms from rotations and translations.

    Args:
        R: rotations, shape (..., 3, 3).
        t: translations, shape (..., 3).

    Returns:
        Transforms, shape (..., 4, 4), float64.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv_T(T_a_b: np.ndarray) -> np.ndarray:
    """Inverts rigid transforms: returns ``T_b_a``, shape (..., 4, 4)."""
    R = T_a_b[..., :3, :3]
    t = T_a_b[..., :3, 3]
    R_inv = np.swapaxes(R, -1, -2)
    return make_T(R_inv, -np.einsum("...ij,...j->...i", R_inv, t))


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Maps points of frame b into frame a.

    Args:
        T_a_b: transform, shape (4, 4).
        points_b: points in frame b, shape (N, 3).

    Returns:
        Points in frame a, shape (N, 3), in the dtype of ``points_b`` when it is floating point.

    Element-wise rather than a matrix product: a BLAS call leaves OpenBLAS's worker threads spinning for a while
    afterwards, which took a core from the networks that run next in the registration loop.
    """
    points_b = np.asarray(points_b)
    dtype = points_b.dtype if np.issubdtype(points_b.dtype, np.floating) else np.float64
    R = T_a_b[:3, :3].astype(dtype)
    t = T_a_b[:3, 3].astype(dtype)
    x, y, z = points_b[:, 0], points_b[:, 1], points_b[:, 2]
    return np.stack([R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)], axis=1)


def rot_x(angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about x by ``angle_rad`` (right-handed), shape (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(np.shape(c) + (3, 3))


def rot_y(angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about y by ``angle_rad`` (right-handed), shape (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(np.shape(c) + (3, 3))


def rot_z(angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about z by ``angle_rad`` (right-handed, counter-clockwise seen from above), shape (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    if isinstance(angle_rad, float):  # one angle (hot in the estimators): the same values without the stacking
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(np.shape(c) + (3, 3))


def rpy_to_R(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """Rotation ``R_parent_child = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the OXTS / KITTI devkit convention).

    Returns:
        shape (..., 3, 3).
    """
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def R_to_rpy(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`rpy_to_R` (valid for |pitch| < 90 deg). Returns (roll, pitch, yaw) in radians."""
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return roll, pitch, yaw


def yaw_of_R(R: np.ndarray) -> np.ndarray:
    """Yaw (heading of the child's x axis in the parent's x-y plane, counter-clockwise from parent x), radians."""
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def wrap_angle_rad(angle_rad):
    """Wraps angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def se2_from_xy_yaw(x_m, y_m, yaw_rad) -> np.ndarray:
    """SE(2) matrices ``T_world_body`` from x, y, yaw, shape (..., 3, 3)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x_m, y_m = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
    T = np.zeros(np.shape(c) + (3, 3))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2] = c, -s, x_m
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2] = s, c, y_m
    T[..., 2, 2] = 1.0
    return T


def T_from_xy_yaw(x_m, y_m, yaw_rad, z_m=0.0) -> np.ndarray:
    """SE(3) transforms with zero roll and pitch from x, y, yaw (and z), shape (..., 4, 4)."""
    if all(isinstance(v, float) for v in (x_m, y_m, yaw_rad, z_m)):  # one pose: the same values, fewer calls
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        return np.array([[c, -s, 0.0, x_m], [s, c, 0.0, y_m], [0.0, 0.0, 1.0, z_m], [0.0, 0.0, 0.0, 1.0]])
    x_m, y_m, yaw_rad, z_m = np.broadcast_arrays(*(np.asarray(v, float) for v in (x_m, y_m, yaw_rad, z_m)))
    return make_T(rot_z(yaw_rad), np.stack([x_m, y_m, z_m], axis=-1))


def xy_yaw_of_T(T_world_body: np.ndarray) -> np.ndarray:
    """The planar pose (x_m, y_m, yaw_rad) of SE(3) transforms, shape (..., 3)."""
    if T_world_body.ndim == 2:  # one pose (hot in the estimators): the same values without the stacking
        return np.array([T_world_body[0, 3], T_world_body[1, 3], yaw_of_R(T_world_body[:3, :3])])
    return np.stack([T_world_body[..., 0, 3], T_world_body[..., 1, 3], yaw_of_R(T_world_body[..., :3, :3])], axis=-1)


def with_xy_yaw(T_world_body: np.ndarray, x_m: float, y_m: float, yaw_rad: float | None = None) -> np.ndarray:
    """A copy of ``T_world_body`` (shape (4, 4)) moved to world (x_m, y_m) and, when given, turned about world z
    to ``yaw_rad``; height, roll and pitch are kept."""
    T = np.array(T_world_body, np.float64)
    T[:2, 3] = (x_m, y_m)
    if yaw_rad is not None:
        T[:3, :3] = rot_z(float(yaw_rad) - float(yaw_of_R(T[:3, :3]))) @ T[:3, :3]
    return T


def unit_from_azimuth_elevation(azimuth_rad, elevation_rad) -> np.ndarray:
    """Unit vectors from azimuth (counter-clockwise from x in the x-y plane) and elevation (up from that plane),
    shape (..., 3)."""
    cos_el = np.cos(elevation_rad)
    return np.stack([cos_el * np.cos(azimuth_rad), cos_el * np.sin(azimuth_rad), np.sin(elevation_rad)], axis=-1)


def relative_xy_yaw(xy_yaw_to: np.ndarray, xy_yaw_from: np.ndarray) -> np.ndarray:
    """(x_m, y_m, yaw_rad) of the frame ``from`` in the frame ``to``: ``T_to^-1 T_from`` of two planar poses given in
    one frame."""
    x0, y0, a0 = (float(v) for v in xy_yaw_to)
    x1, y1, a1 = (float(v) for v in xy_yaw_from)
    c, s = math.cos(a0), math.sin(a0)
    dx, dy = x1 - x0, y1 - y0
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle_rad(a1 - a0))])


def compose_xy_yaw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The planar pose ``a * b``: ``b`` (given in ``a``'s frame) in ``a``'s parent frame."""
    x, y, t = (float(v) for v in a)
    c, s = math.cos(t), math.sin(t)
    return np.array([x + c * b[0] - s * b[1], y + s * b[0] + c * b[1], float(wrap_angle_rad(t + b[2]))])
