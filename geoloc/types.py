"""The drive model: frozen dataclasses for calibration, sensor data, poses, measurements and drives.

Frames and notation are those of docs/CONVENTIONS.md. Arrays inside these dataclasses are treated as immutable
(they are made read-only on construction); equality is by identity (``eq=False``), since element-wise array
comparison has no single truth value.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geoloc.geo import GeoAnchor
from geoloc.geometry import xy_yaw_of_T, yaw_of_R

__all__ = [
    "PinholeIntrinsics",
    "MeiIntrinsics",
    "Camera",
    "Rig",
    "LidarScan",
    "ImuSamples",
    "PoseSeries",
    "PoseMeasurement",
    "RelativeMotion",
    "Frame",
    "LiveFrame",
    "Drive",
]


def _frozen_array(a, dtype, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=dtype, copy=True)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise ValueError(f"{name}: expected shape (N, {', '.join(map(str, shape_tail))}), got {arr.shape}")
    arr.setflags(write=False)
    return arr


# ---------------------------------------------------------------- cameras


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Pinhole camera (rectified images). Pixels: u right, v down, integer coordinates at pixel centres."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projects points of the camera frame (x right, y down, z forward).

        Args:
            points_cam: shape (N, 3).

        Returns:
            uv: shape (N, 2) float64 pixel coordinates; valid: shape (N,) bool, in front (z > 0.1 m) and inside.
        """
        p = np.asarray(points_cam, np.float64)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx_px * p[:, 0] / z + self.cx_px, self.fy_px * p[:, 1] / z + self.cy_px], axis=1)
        valid = (z > 0.1) & _inside(uv, self.width_px, self.height_px)
        return uv, valid

    def unproject(self, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Viewing rays of pixels, the inverse of :meth:`project`.

        Args:
            uv_px: pixel coordinates, shape (N, 2).

        Returns:
            rays_cam: unit vectors in the camera frame, shape (N, 3) float64; valid: shape (N,) bool, inside the
            image.
        """
        uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
        rays = np.stack(
            [(uv[:, 0] - self.cx_px) / self.fx_px, (uv[:, 1] - self.cy_px) / self.fy_px, np.ones(len(uv))], axis=1
        )
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays, _inside(uv, self.width_px, self.height_px)


@dataclass(frozen=True)
class MeiIntrinsics:
    """Unified omnidirectional (MEI) model of KITTI-360's fisheye cameras (image_02.yaml, image_03.yaml).

    A point p = (x, y, z) of the camera frame is put on the unit sphere, shifted by ``xi`` along z, projected,
    distorted radially (k1, k2) and tangentially (p1, p2), then mapped by (gamma1, gamma2, u0, v0).
    """

    xi: float
    k1: float
    k2: float
    p1: float
    p2: float
    gamma1_px: float
    gamma2_px: float
    u0_px: float
    v0_px: float
    width_px: int
    height_px: int

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projects points of the camera frame; see :meth:`PinholeIntrinsics.project` for shapes.

        A point is valid when it is inside the image and in the hemisphere the lens sees (z > 0).
        """
        p = np.asarray(points_cam, np.float64)
        norm = np.linalg.norm(p, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            xs, ys, zs = (p / norm[:, None]).T
            denom = zs + self.xi
            x, y = xs / denom, ys / denom
            r2 = x * x + y * y
            radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
            xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
            yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
            uv = np.stack([self.gamma1_px * xd + self.u0_px, self.gamma2_px * yd + self.v0_px], axis=1)
        valid = (norm > 0.1) & (zs > 0.0) & _inside(uv, self.width_px, self.height_px)
        return uv, valid

    def unproject(self, uv_px: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """Viewing rays of pixels, the inverse of :meth:`project`.

        The distortion is inverted by Newton's method on the normalised plane, the undistorted point is lifted
        onto the unit sphere (the inverse of the ``xi`` shift). A pixel is valid when it is inside the image,
        its ray is in the hemisphere :meth:`project` accepts (z > 0) and projecting the ray returns the pixel
        within 1e-3 px (pixels outside the lens circle fail this).

        Args:
            uv_px: pixel coordinates, shape (N, 2).
            iterations: Newton steps.

        Returns:
            rays_cam: unit vectors in the camera frame, shape (N, 3) float64 (NaN where invalid); valid: (N,) bool.
        """
        uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
        xd = (uv[:, 0] - self.u0_px) / self.gamma1_px
        yd = (uv[:, 1] - self.v0_px) / self.gamma2_px
        k1, k2, p1, p2 = self.k1, self.k2, self.p1, self.p2
        x, y = xd.copy(), yd.copy()
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(iterations):
                r2 = x * x + y * y
                radial = 1.0 + k1 * r2 + k2 * r2 * r2
                dradial = 2.0 * k1 + 4.0 * k2 * r2  # d(radial)/d(r2) * 2
                fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
                fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
                j11 = radial + x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
                j12 = x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
                j21 = x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
                j22 = radial + y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
                det = j11 * j22 - j12 * j21
                x = x - (j22 * fx - j12 * fy) / det
                y = y - (-j21 * fx + j11 * fy) / det
            r2 = x * x + y * y
            disc = 1.0 + (1.0 - self.xi * self.xi) * r2
            factor = (self.xi + np.sqrt(disc)) / (1.0 + r2)
            rays = np.stack([factor * x, factor * y, factor - self.xi], axis=1)
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        ok = np.all(np.isfinite(rays), axis=1) & (disc >= 0.0) & _inside(uv, self.width_px, self.height_px)
        back, front = self.project(np.where(ok[:, None], rays, 1.0))
        ok &= front & (np.linalg.norm(back - uv, axis=1) < 1e-3)
        rays[~ok] = np.nan
        return rays, ok


def _inside(uv: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    u, v = uv[:, 0], uv[:, 1]
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(u) & np.isfinite(v) & (u >= -0.5) & (u < width_px - 0.5) & (v >= -0.5) & (v < height_px - 0.5)
        )


Intrinsics = PinholeIntrinsics | MeiIntrinsics


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera of the rig.

    Attributes:
        name: e.g. ``cam_0`` (KITTI-360 image_00), ``cam_2`` (first fisheye).
        intrinsics: pinhole or MEI.
        T_body_cam: camera frame (x right, y down, z forward) to body, shape (4, 4).
    """

    name: str
    intrinsics: Intrinsics
    T_body_cam: np.ndarray


@dataclass(frozen=True, eq=False)
class Rig:
    """Sensor extrinsics of a vehicle. All transforms shape (4, 4), into the body frame (x fwd, y left, z up)."""

    cameras: tuple[Camera, ...]
    T_body_lidar: np.ndarray
    T_body_imu: np.ndarray

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"rig has no camera {name!r}; it has {[c.name for c in self.cameras]}")


# ---------------------------------------------------------------- sensor data


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One lidar sweep.

    Attributes:
        points_lidar: shape (N, 3) float32, metres in the lidar frame.
        intensity: shape (N,) float32 (reflectance in [0, 1] for KITTI).
        t_s: timestamp of the sweep, seconds.
    """

    points_lidar: np.ndarray
    intensity: np.ndarray
    t_s: float

    def __post_init__(self):
        pts = _frozen_array(self.points_lidar, np.float32, (3,), "LidarScan.points_lidar")
        inten = np.array(self.intensity, dtype=np.float32, copy=True).reshape(-1)
        if inten.shape[0] != pts.shape[0]:
            raise ValueError(f"LidarScan.intensity: {inten.shape[0]} values for {pts.shape[0]} points")
        inten.setflags(write=False)
        object.__setattr__(self, "points_lidar", pts)
        object.__setattr__(self, "intensity", inten)


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """A time series of IMU samples in the IMU frame.

    Attributes:
        t_s: shape (N,) float64 seconds, strictly increasing.
        accel_mps2: specific force, shape (N, 3), m/s^2 (about +9.81 on the up axis at rest).
        gyro_radps: angular rate, shape (N, 3), rad/s.
    """

    t_s: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray

    def __post_init__(self):
        t = np.array(self.t_s, dtype=np.float64, copy=True).reshape(-1)
        acc = _frozen_array(self.accel_mps2, np.float64, (3,), "ImuSamples.accel_mps2")
        gyr = _frozen_array(self.gyro_radps, np.float64, (3,), "ImuSamples.gyro_radps")
        if not (len(t) == len(acc) == len(gyr)):
            raise ValueError(f"ImuSamples: lengths differ (t {len(t)}, accel {len(acc)}, gyro {len(gyr)})")
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"ImuSamples.t_s: not strictly increasing at sample {i + 1} ({t[i]} -> {t[i + 1]})")
        t.setflags(write=False)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "accel_mps2", acc)
        object.__setattr__(self, "gyro_radps", gyr)

    def __len__(self) -> int:
        return len(self.t_s)

    def rows(self, i0: int, i1: int) -> ImuSamples:
        """Samples ``i0 <= i < i1`` (by index): read-only views of these, already checked (the estimators' drivers
        take one slice an epoch)."""
        out = object.__new__(ImuSamples)
        for name in ("t_s", "accel_mps2", "gyro_radps"):
            object.__setattr__(out, name, getattr(self, name)[i0:i1])
        return out

    def slice_time(self, t0_s: float, t1_s: float) -> ImuSamples:
        """Samples with t0_s <= t < t1_s."""
        i0, i1 = np.searchsorted(self.t_s, [t0_s, t1_s], side="left")
        return self.rows(int(i0), int(i1))


@dataclass(frozen=True, eq=False)
class PoseSeries:
    """Poses over time, e.g. ground truth ``T_world_body``.

    Attributes:
        t_s: shape (N,) float64 seconds, strictly increasing.
        T_world_body: shape (N, 4, 4) float64.
    """

    t_s: np.ndarray
    T_world_body: np.ndarray

    def __post_init__(self):
        t = np.array(self.t_s, dtype=np.float64, copy=True).reshape(-1)
        T = np.array(self.T_world_body, dtype=np.float64, copy=True)
        if T.shape != (len(t), 4, 4):
            raise ValueError(f"PoseSeries.T_world_body: expected shape ({len(t)}, 4, 4), got {T.shape}")
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"PoseSeries.t_s: not strictly increasing at pose {i + 1} ({t[i]} -> {t[i + 1]})")
        t.setflags(write=False)
        T.setflags(write=False)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "T_world_body", T)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def xy_yaw(self) -> np.ndarray:
        """Planar poses (x_m, y_m, yaw_rad), shape (N, 3)."""
        return xy_yaw_of_T(self.T_world_body)

    def index_at(self, t_s: float, tol_s: float) -> int | None:
        """Index of the pose nearest in time to ``t_s``, or None when none is within ``tol_s``."""
        j = int(np.searchsorted(self.t_s, t_s))
        near = [k for k in (j - 1, j) if 0 <= k < len(self.t_s)]
        if not near:
            return None
        k = min(near, key=lambda k: abs(self.t_s[k] - t_s))
        return k if abs(self.t_s[k] - t_s) <= tol_s else None


@dataclass(frozen=True, eq=False)
class PoseMeasurement:
    """A 2-D pose measurement in the world frame, from a registration or any other source (GPS, simulation).

    Attributes:
        t_s: time, seconds.
        xy_m: east, north, shape (2,).
        yaw_rad: yaw (east = 0, counter-clockwise), or None for a position-only measurement.
        cov: covariance of (x_m, y_m, yaw_rad), shape (3, 3); or of (x_m, y_m), shape (2, 2), when position-only.
        source: free text (``gps``, ``sim``, ``registration``...).
    """

    t_s: float
    xy_m: np.ndarray
    yaw_rad: float | None
    cov: np.ndarray
    source: str = ""

    def __post_init__(self):
        xy = np.array(self.xy_m, dtype=np.float64, copy=True).reshape(2)
        cov = np.array(self.cov, dtype=np.float64, copy=True)
        n = 2 if self.yaw_rad is None else 3
        if cov.shape != (n, n):
            raise ValueError(f"PoseMeasurement.cov: expected shape ({n}, {n}), got {cov.shape}")
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(cov)) and np.isfinite(self.t_s)):
            raise ValueError(f"PoseMeasurement at t={self.t_s}: non-finite values")
        if self.yaw_rad is not None and not np.isfinite(self.yaw_rad):
            raise ValueError(f"PoseMeasurement at t={self.t_s}: non-finite yaw")
        if not np.allclose(cov, cov.T, atol=1e-12 + 1e-9 * np.abs(cov).max()):
            raise ValueError(f"PoseMeasurement at t={self.t_s}: covariance is not symmetric")
        if np.any(np.linalg.eigvalsh(cov) <= 0):
            raise ValueError(f"PoseMeasurement at t={self.t_s}: covariance is not positive definite")
        xy.setflags(write=False)
        cov.setflags(write=False)
        object.__setattr__(self, "xy_m", xy)
        object.__setattr__(self, "cov", cov)

    @property
    def has_yaw(self) -> bool:
        return self.yaw_rad is not None

    @property
    def z(self) -> np.ndarray:
        """The measurement vector: (x_m, y_m, yaw_rad) or (x_m, y_m)."""
        return self.xy_m.copy() if self.yaw_rad is None else np.array([*self.xy_m, self.yaw_rad])


# ---------------------------------------------------------------- frames and drives


@dataclass(frozen=True, eq=False)
class RelativeMotion:
    """The body's motion from ``t_from_s`` to ``t_to_s``.

    Attributes:
        t_from_s: time of the first scan; t_to_s: of the second.
        T_a_b: the body at ``t_to_s`` in the body frame at ``t_from_s``, shape (4, 4).
        cov: over the Pose3 tangent (rot_x, rot_y, rot_z, t_x, t_y, t_z) at ``T_a_b``, right perturbation,
            shape (6, 6).
        source: free text (``lidar``).
    """

    t_from_s: float
    t_to_s: float
    T_a_b: np.ndarray
    cov: np.ndarray
    source: str = "lidar"

    def __post_init__(self):
        T = np.array(self.T_a_b, np.float64).reshape(4, 4)
        cov = np.array(self.cov, np.float64).reshape(6, 6)
        if not (np.isfinite(T).all() and np.isfinite(cov).all()):
            raise ValueError(f"RelativeMotion {self.t_from_s}->{self.t_to_s}: non-finite values")
        if not self.t_to_s > self.t_from_s:
            raise ValueError(f"RelativeMotion: t_to_s {self.t_to_s} is not after t_from_s {self.t_from_s}")
        if np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0):
            raise ValueError(f"RelativeMotion {self.t_from_s}->{self.t_to_s}: covariance not positive definite")
        object.__setattr__(self, "T_a_b", T)
        object.__setattr__(self, "cov", 0.5 * (cov + cov.T))

    def planar(self) -> tuple[np.ndarray, np.ndarray]:
        """The motion in the plane of frame a: (dx_m, dy_m, dyaw_rad), shape (3,), and its covariance, (3, 3).

        To first order a right perturbation ``d = (d_rot, d_trans)`` moves the translation by ``R_a_b d_trans`` and
        the heading by ``(R_a_b d_rot)_z``.
        """
        R, t = self.T_a_b[:3, :3], self.T_a_b[:3, 3]
        J = np.zeros((3, 6))
        J[:2, 3:] = R[:2]
        J[2, :3] = R[2]
        z = np.array([t[0], t[1], float(yaw_of_R(R))])
        return z, J @ self.cov @ J.T


@dataclass(frozen=True, eq=False)
class Frame:
    """One synchronised capture. Images and the scan are read only when asked for.

    Attributes:
        index: frame number in the drive (KITTI file number).
        t_s: timestamp, seconds.
        image_paths: camera name -> image file (cameras whose file is missing are absent).
        scan_path: lidar file, or None when missing.
        missing: names of the sensors whose file was missing (see the readers' missing-frame policy).
        scan_loader: reads a scan file; set by the reader that knows the format.
    """

    index: int
    t_s: float
    image_paths: Mapping[str, Path] = field(default_factory=dict)
    scan_path: Path | None = None
    missing: tuple[str, ...] = ()
    scan_loader: Callable[[Path, float], LidarScan] | None = None

    def load_image(self, camera: str) -> np.ndarray:
        """Reads one camera's image as uint8 RGB, shape (H, W, 3), or (H, W) for grey images."""
        from geoloc.io.images import read_image  # local import: types stay free of I/O at import time

        if camera not in self.image_paths:
            raise KeyError(f"frame {self.index}: no image for camera {camera!r} (missing: {self.missing})")
        return read_image(self.image_paths[camera])

    def load_scan(self) -> LidarScan:
        """Reads the lidar scan."""
        if self.scan_path is None or self.scan_loader is None:
            raise KeyError(f"frame {self.index}: no lidar scan (missing: {self.missing})")
        return self.scan_loader(self.scan_path, self.t_s)

    @property
    def cameras(self) -> tuple[str, ...]:
        """Names of the cameras with an image."""
        return tuple(self.image_paths)

    @property
    def has_scan(self) -> bool:
        return self.scan_path is not None


@dataclass(frozen=True, eq=False)
class LiveFrame:
    """A capture in memory, as a vehicle's software hands it over (the interface of :class:`Frame`).

    Attributes:
        index: frame number (for records and messages).
        t_s: timestamp, seconds (the clock of the IMU samples).
        images: camera name (as in the rig) -> uint8 RGB image, shape (H, W, 3), or (H, W) grey.
        scan: the lidar scan, or None.
    """

    index: int
    t_s: float
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    scan: LidarScan | None = None

    @property
    def missing(self) -> tuple[str, ...]:
        return () if self.scan is not None else ("lidar",)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.images)

    @property
    def has_scan(self) -> bool:
        return self.scan is not None

    def load_image(self, camera: str) -> np.ndarray:
        if camera not in self.images:
            raise KeyError(f"frame {self.index}: no image for camera {camera!r}")
        return np.asarray(self.images[camera])

    def load_scan(self) -> LidarScan:
        if self.scan is None:
            raise KeyError(f"frame {self.index}: no lidar scan")
        return self.scan


@dataclass(frozen=True, eq=False)
class Drive:
    """A recorded (or simulated) drive.

    Attributes:
        name: e.g. the KITTI-360 sequence name.
        frames: synchronised captures in time order (may be empty for IMU + measurement drives).
        imu: IMU samples in the IMU frame, or None.
        rig: calibration, or None when unknown.
        ground_truth: ``T_world_body`` over time, or None.
        anchor: the geo anchor of the world frame, or None when unknown.
        measurements: pose measurements that came with the drive (e.g. GPS), time-ordered.
        root: folder the drive was read from.
    """

    name: str
    frames: tuple[Frame, ...] = ()
    imu: ImuSamples | None = None
    rig: Rig | None = None
    ground_truth: PoseSeries | None = None
    anchor: GeoAnchor | None = None
    measurements: tuple[PoseMeasurement, ...] = ()
    root: Path | None = None

    def slice_time(self, t0_s: float, t1_s: float, name: str | None = None) -> Drive:
        """The part of the drive with ``t0_s <= t < t1_s`` (frames, IMU, ground truth, measurements), a drive of its
        own; calibration, anchor and root are kept."""
        gt = self.ground_truth
        if gt is not None:
            keep = (gt.t_s >= t0_s) & (gt.t_s < t1_s)
            gt = PoseSeries(gt.t_s[keep], gt.T_world_body[keep])
        return Drive(
            name=name or f"{self.name}[{t0_s:.3f}, {t1_s:.3f})",
            frames=tuple(f for f in self.frames if t0_s <= f.t_s < t1_s),
            imu=None if self.imu is None else self.imu.slice_time(t0_s, t1_s),
            rig=self.rig,
            ground_truth=gt,
            anchor=self.anchor,
            measurements=tuple(m for m in self.measurements if t0_s <= m.t_s < t1_s),
            root=self.root,
        )
