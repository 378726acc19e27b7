"""The real KITTI IMU and GPS logs that ship in the gtsam wheel, and their conversion to a generic CSV drive.

Files (``gtsam.findExampleDataFile(name)``), as used by GTSAM's ``examples/IMUKittiExampleGPS.py``:

- ``KittiEquivBiasedImu.txt``: space-separated, header ``Time dt accelX accelY accelZ omegaX omegaY omegaZ``;
  time in seconds of the day, dt the step from the previous record, specific force in m/s^2 and angular rate in
  rad/s. Record 0 has no predecessor (its dt is its own timestamp) and lies 1.92 s before the continuous 100 Hz
  stream that starts at record 1.
- ``KittiGps_converted.txt``: comma-separated, header ``Time,X,Y,Z``; positions in metres of a local frame, 1 Hz.
- ``KittiEquivBiasedImu_metadata.txt``: one header line and one line of 12 numbers, ``BodyPtx BodyPty BodyPtz
  BodyPrx BodyPry BodyPrz`` (IMU-to-body, identity here) and the IMU noise figures.

What the data show about the frames (checked in tests/test_io_gtsam_kitti.py; figures in
docs/formats/generic_csv.md, section "gtsam KITTI logs"): the IMU frame is x forward, y left, z up and aligned
with the direction of travel; the GPS frame is a right-handed local frame with z up whose azimuth and geo anchor
are unknown.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from geoloc.geometry import T_from_xy_yaw, make_T, rpy_to_R, wrap_angle_rad
from geoloc.io.generic_csv import read_numeric_table, write_generic_drive
from geoloc.types import Drive, ImuSamples, PoseMeasurement, PoseSeries

__all__ = [
    "IMU_FILE",
    "GPS_FILE",
    "METADATA_FILE",
    "DEFAULT_GPS_SIGMA_M",
    "GtsamKittiImuMetadata",
    "GtsamKittiGps",
    "gtsam_kitti_path",
    "read_gtsam_kitti_imu",
    "read_gtsam_kitti_gps",
    "read_gtsam_kitti_metadata",
    "yaw_from_motion",
    "gtsam_kitti_drive",
    "convert_gtsam_kitti",
]

IMU_FILE = "KittiEquivBiasedImu.txt"
GPS_FILE = "KittiGps_converted.txt"
METADATA_FILE = "KittiEquivBiasedImu_metadata.txt"

_IMU_COLUMNS = ("Time", "dt", "accelX", "accelY", "accelZ", "omegaX", "omegaY", "omegaZ")
_GPS_COLUMNS = ("Time", "X", "Y", "Z")
_METADATA_COLUMNS = (
    "BodyPtx",
    "BodyPty",
    "BodyPtz",
    "BodyPrx",
    "BodyPry",
    "BodyPrz",
    "AccelerometerSigma",
    "GyroscopeSigma",
    "IntegrationSigma",
    "AccelerometerBiasSigma",
    "GyroscopeBiasSigma",
    "AverageDeltaT",
)

#: GPS position sigma of GTSAM's example: its GPS prior has translation precision 1/0.07, i.e. a variance of
#: 0.07 m^2 per axis, sigma = sqrt(0.07) = 0.265 m.
DEFAULT_GPS_SIGMA_M = math.sqrt(0.07)

#: A gap between IMU records longer than this many median steps separates an isolated leading record.
_ISOLATED_GAP_STEPS = 10.0
#: Tolerance of the dt column against the differences of the Time column, seconds.
_DT_TOLERANCE_S = 1e-6


@dataclass(frozen=True, eq=False)
class GtsamKittiImuMetadata:
    """The contents of ``KittiEquivBiasedImu_metadata.txt``, as GTSAM's example uses them.

    Attributes:
        T_body_imu: IMU to body, shape (4, 4), from BodyPt{x,y,z} (metres) and BodyPr{x,y,z} (radians, composed
            as Rz(prz) Ry(pry) Rx(prx), GTSAM's ``Rot3.RzRyRx``). Identity in the shipped file.
        accel_noise_density_mps2_rthz: ``AccelerometerSigma``, accelerometer white-noise density, (m/s^2)/sqrt(Hz)
            (its square goes into ``PreintegrationParams.setAccelerometerCovariance``, a continuous-time covariance).
        gyro_noise_density_radps_rthz: ``GyroscopeSigma``, gyroscope white-noise density, (rad/s)/sqrt(Hz)
            (``setGyroscopeCovariance``).
        integration_noise_density_mps_rthz: ``IntegrationSigma``, integration noise density, (m/s)/sqrt(Hz)
            (``setIntegrationCovariance``; 0 in the file).
        accel_bias_rw_per_sample_sigma_mps2: ``AccelerometerBiasSigma``, sigma of the accelerometer bias's random-walk
            step per IMU sample (the example's bias between-factor sigma is sqrt(n_samples) times this).
        gyro_bias_rw_per_sample_sigma_radps: ``GyroscopeBiasSigma``, the same for the gyroscope bias.
        average_dt_s: mean IMU sample interval, seconds.
    """

    T_body_imu: np.ndarray
    accel_noise_density_mps2_rthz: float
    gyro_noise_density_radps_rthz: float
    integration_noise_density_mps_rthz: float
    accel_bias_rw_per_sample_sigma_mps2: float
    gyro_bias_rw_per_sample_sigma_radps: float
    average_dt_s: float

    def __post_init__(self):
        T = np.array(self.T_body_imu, dtype=np.float64, copy=True)
        if T.shape != (4, 4):
            raise ValueError(f"GtsamKittiImuMetadata.T_body_imu: expected shape (4, 4), got {T.shape}")
        T.setflags(write=False)
        object.__setattr__(self, "T_body_imu", T)

    @property
    def imu_is_body(self) -> bool:
        """Whether the IMU frame is the body frame (``T_body_imu`` is the identity)."""
        return bool(np.allclose(self.T_body_imu, np.eye(4), atol=1e-12))


@dataclass(frozen=True, eq=False)
class GtsamKittiGps:
    """The GPS log: positions in the logs' local frame (right-handed, z up; see the module docstring).

    Attributes:
        t_s: shape (N,) float64, seconds of the day, strictly increasing.
        xyz_m: shape (N, 3) float64, metres.
    """

    t_s: np.ndarray
    xyz_m: np.ndarray

    def __post_init__(self):
        t = np.array(self.t_s, dtype=np.float64, copy=True).reshape(-1)
        xyz = np.array(self.xyz_m, dtype=np.float64, copy=True)
        if xyz.shape != (len(t), 3):
            raise ValueError(f"GtsamKittiGps.xyz_m: expected shape ({len(t)}, 3), got {xyz.shape}")
        t.setflags(write=False)
        xyz.setflags(write=False)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "xyz_m", xyz)

    def __len__(self) -> int:
        return len(self.t_s)


def gtsam_kitti_path(name: str) -> Path:
    """The path of one of the logs in the installed gtsam wheel (``gtsam.findExampleDataFile``).

    Raises:
        FileNotFoundError: gtsam is not installed or does not ship the file.
    """
    try:
        import gtsam
    except ImportError as e:
        raise FileNotFoundError(f"{name}: the gtsam package, which ships this file, is not installed ({e})") from None
    try:
        return Path(gtsam.findExampleDataFile(name))
    except (OSError, RuntimeError, ValueError) as e:  # gtsam 4.3 raises FileNotFoundError, older ones RuntimeError
        raise FileNotFoundError(f"{name}: not found among gtsam's example data ({e})") from None


def read_gtsam_kitti_imu(path: str | os.PathLike | None = None, *, drop_isolated_first: bool = True) -> ImuSamples:
    """Reads ``KittiEquivBiasedImu.txt`` into IMU samples (IMU frame: x forward, y left, z up).

    The dt column is checked against the differences of the Time column (from record 1 on; record 0 has no
    predecessor) and then dropped.

    Args:
        path: the file; None for the one in the gtsam wheel.
        drop_isolated_first: drop leading records separated from the rest by a gap longer than 10 median steps
            (in the shipped file: record 0, 1.92 s before the continuous 100 Hz stream; GTSAM's example never
            integrates it either, it starts at GPS epoch 1).

    Returns:
        ImuSamples, t_s in seconds of the day.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a malformed table (naming file and line, see ``read_numeric_table``) or a dt field that does
            not match the timestamps.
    """
    table = read_numeric_table(path or gtsam_kitti_path(IMU_FILE), _IMU_COLUMNS, delimiter=None, increasing="Time")
    t = table["Time"]
    if len(t) > 1:
        bad = np.abs(table["dt"][1:] - np.diff(t)) > _DT_TOLERANCE_S
        if bad.any():
            i = int(np.argmax(bad)) + 1
            raise ValueError(
                f"{table.where(i)}: dt = {float(table['dt'][i])!r} but the time step from the previous record is "
                f"{float(t[i] - t[i - 1])!r} s"
            )
    start = 0
    if drop_isolated_first and len(t) > 2:
        steps = np.diff(t)
        gaps = np.flatnonzero(steps > _ISOLATED_GAP_STEPS * np.median(steps))
        leading = gaps[gaps == np.arange(len(gaps))]  # gaps after records 0, 1, ... in a row
        start = int(leading[-1]) + 1 if len(leading) else 0
    accel = table.stack(_IMU_COLUMNS[2:5])
    gyro = table.stack(_IMU_COLUMNS[5:8])
    return ImuSamples(t[start:], accel[start:], gyro[start:])


def read_gtsam_kitti_gps(path: str | os.PathLike | None = None) -> GtsamKittiGps:
    """Reads ``KittiGps_converted.txt`` (None: the file in the gtsam wheel); errors as ``read_numeric_table``."""
    table = read_numeric_table(path or gtsam_kitti_path(GPS_FILE), _GPS_COLUMNS, increasing="Time", any_order=False)
    return GtsamKittiGps(table["Time"], table.stack(_GPS_COLUMNS[1:]))


def read_gtsam_kitti_metadata(path: str | os.PathLike | None = None) -> GtsamKittiImuMetadata:
    """Reads ``KittiEquivBiasedImu_metadata.txt`` (None: the file in the gtsam wheel).

    Raises:
        FileNotFoundError: no such file.
        ValueError: a malformed table, or not exactly one data line.
    """
    path = Path(path or gtsam_kitti_path(METADATA_FILE))
    table = read_numeric_table(path, _METADATA_COLUMNS, delimiter=None, increasing=None, any_order=False)
    if len(table) != 1:
        raise ValueError(f"{path}: {len(table)} data lines, expected exactly 1")
    v = {name: float(table[name][0]) for name in _METADATA_COLUMNS}
    R = rpy_to_R(v["BodyPrx"], v["BodyPry"], v["BodyPrz"])
    return GtsamKittiImuMetadata(
        T_body_imu=make_T(R, np.array([v["BodyPtx"], v["BodyPty"], v["BodyPtz"]])),
        accel_noise_density_mps2_rthz=v["AccelerometerSigma"],
        gyro_noise_density_radps_rthz=v["GyroscopeSigma"],
        integration_noise_density_mps_rthz=v["IntegrationSigma"],
        accel_bias_rw_per_sample_sigma_mps2=v["AccelerometerBiasSigma"],
        gyro_bias_rw_per_sample_sigma_radps=v["GyroscopeBiasSigma"],
        average_dt_s=v["AverageDeltaT"],
    )


def yaw_from_motion(t_s: np.ndarray, xy_m: np.ndarray, min_chord_m: float = 1.0) -> np.ndarray:
    """Yaw of the direction of motion at each position of a track.

    At epoch i the yaw is the direction of the chord from position i-1 to i+1 (one-sided at the ends). Where
    that chord is shorter than ``min_chord_m`` (the vehicle (nearly) stands, and the direction is noise), the yaw
    is interpolated in time between the nearest epochs that have one (held constant beyond the first/last).

    Args:
        t_s: shape (N,), strictly increasing.
        xy_m: shape (N, 2), world frame.
        min_chord_m: shortest chord whose direction counts.

    Returns:
        yaw_rad, shape (N,), wrapped to [-pi, pi).

    Raises:
        ValueError: fewer than 2 positions, or the track never moves by ``min_chord_m``.
    """
    t = np.asarray(t_s, dtype=np.float64)
    xy = np.asarray(xy_m, dtype=np.float64)
    if len(xy) < 2:
        raise ValueError(f"yaw_from_motion: need at least 2 positions, got {len(xy)}")
    ahead = np.concatenate([xy[1:], xy[-1:]])
    behind = np.concatenate([xy[:1], xy[:-1]])
    chord = ahead - behind
    valid = np.hypot(chord[:, 0], chord[:, 1]) >= min_chord_m
    if not valid.any():
        raise ValueError(f"yaw_from_motion: the track never moves by {min_chord_m} m; its yaw is unobservable")
    yaw_valid = np.unwrap(np.arctan2(chord[valid, 1], chord[valid, 0]))
    yaw = np.interp(t, t[valid], yaw_valid)
    return wrap_angle_rad(yaw)


def gtsam_kitti_drive(
    every_n: int = 1,
    gps_sigma_m: float = DEFAULT_GPS_SIGMA_M,
    *,
    imu_path: str | os.PathLike | None = None,
    gps_path: str | os.PathLike | None = None,
    metadata_path: str | os.PathLike | None = None,
) -> Drive:
    """The gtsam KITTI logs as a drive (reads the logs, writes nothing).

    - ``imu``: the IMU log, from its continuous 100 Hz stream on (see :func:`read_gtsam_kitti_imu`); samples
      before GTSAM's example's first GPS epoch are kept.
    - ``ground_truth``: every GPS epoch, x, y, z as logged, yaw derived from the direction of motion
      (:func:`yaw_from_motion`), zero roll and pitch. Derived, not measured.
    - ``measurements``: position-only, GPS epochs 0, N, 2N, ... (GTSAM's example also keeps ``i % N == 0``),
      covariance ``gps_sigma_m**2 * I``, source ``"gps"``.
    - ``anchor``: None, the logs carry no latitude/longitude. ``rig``: None (IMU frame = body frame, the metadata's
      BodyP is the identity; a non-identity BodyP is refused).

    Args:
        every_n: keep every N-th GPS epoch as a measurement, N >= 1.
        gps_sigma_m: standard deviation of each GPS position coordinate, metres.
        imu_path, gps_path, metadata_path: the files; None for those in the gtsam wheel.

    Raises:
        ValueError: every_n < 1, gps_sigma_m not positive and finite, a non-identity IMU-to-body transform, or bad
            files (naming file and line).
    """
    if int(every_n) != every_n or every_n < 1:
        raise ValueError(f"every_n={every_n!r}: must be an integer >= 1")
    if not (math.isfinite(gps_sigma_m) and gps_sigma_m > 0.0):
        raise ValueError(f"gps_sigma_m={gps_sigma_m!r}: must be positive and finite")
    metadata = read_gtsam_kitti_metadata(metadata_path)
    if not metadata.imu_is_body:
        raise ValueError(
            f"{metadata_path or METADATA_FILE}: BodyP (IMU to body) is not the identity; the generic CSV drive "
            "stores the IMU in the body frame"
        )
    imu = read_gtsam_kitti_imu(imu_path)
    gps = read_gtsam_kitti_gps(gps_path)
    xy = gps.xyz_m[:, :2]
    yaw = yaw_from_motion(gps.t_s, xy)
    ground_truth = PoseSeries(gps.t_s, T_from_xy_yaw(xy[:, 0], xy[:, 1], yaw, gps.xyz_m[:, 2]).reshape(-1, 4, 4))
    cov = np.eye(2) * gps_sigma_m**2
    measurements = tuple(
        PoseMeasurement(float(gps.t_s[i]), xy[i], None, cov, source="gps") for i in range(0, len(gps), int(every_n))
    )
    return Drive(name="gtsam_kitti", imu=imu, ground_truth=ground_truth, measurements=measurements)


def convert_gtsam_kitti(
    out_dir: str | os.PathLike, every_n: int = 1, gps_sigma_m: float = DEFAULT_GPS_SIGMA_M
) -> Drive:
    """Writes the gtsam KITTI logs as a generic CSV drive: imu.csv, measurements.csv, groundtruth.csv.

    No geo.json: no geo anchor of the logs is known. See :func:`gtsam_kitti_drive` for the content.

    Args:
        out_dir: the drive folder (created if needed).
        every_n: keep every N-th GPS epoch as a measurement.
        gps_sigma_m: GPS position sigma per axis, metres (default: GTSAM's example's, sqrt(0.07) m).

    Returns:
        The drive as written, named after ``out_dir``, ``root`` = ``out_dir``.
    """
    out_dir = Path(out_dir)
    drive = replace(gtsam_kitti_drive(every_n, gps_sigma_m), name=out_dir.resolve().name, root=out_dir)
    write_generic_drive(out_dir, drive)
    return drive
