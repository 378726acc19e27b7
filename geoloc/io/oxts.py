"""OXTS (GPS/IMU) records of KITTI and KITTI-360: reading, writing, and the one OXTS <-> world pose conversion.

A record is one text line of 30 numbers, in the order of KITTI's ``dataformat.txt``:
lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu pos_accuracy vel_accuracy navstat
numsats posmode velmode orimode.

Frames (checked on the real record of ../shared/data/kitti_raw_sample, tests/test_io_oxts.py):

- roll, pitch, yaw turn the body frame (x forward, y left, z up; geoloc's ``body`` for KITTI) into the local
  east-north-up frame as ``R_world_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (roll > 0: left side up; pitch > 0:
  front down; yaw: east = 0, counter-clockwise), exactly as the KITTI devkit's ``convertOxtsToPose``.
- ``ax ay az`` and ``wx wy wz`` are body-fixed: the IMU frame (``T_body_imu`` = identity).
- ``af al au``, ``wf wl wu`` and ``vf vl vu`` are the same vectors in the *level* frame (heading-aligned, parallel
  to the earth's surface): ``a_level = Ry(pitch) @ Rx(roll) @ a_body``. They differ from the body values by the
  roll and pitch (0.35 m/s^2 of gravity on the lateral axis at 2 degrees of roll).

The world frame is geoloc's :class:`~geoloc.geo.LocalFrame` (scaled Web Mercator, the devkit's
``latlonToMercator`` with the scale of the reference latitude) around a :class:`~geoloc.geo.GeoAnchor`; the
readers anchor it at the first OXTS record (latitude, longitude and altitude, so z is the altitude above it).
Unlike the KITTI raw devkit, poses are not made relative to the first pose's rotation: the world stays
east-north-up, which is what the aerial imagery needs.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from geoloc.geo import GeoAnchor, LocalFrame
from geoloc.geometry import R_to_rpy, make_T, rot_x, rot_y, rot_z, rpy_to_R
from geoloc.io.kitti_common import (
    KittiFormatError,
    list_frame_files,
    parse_finite,
    read_kitti_timestamps,
    require_dir,
    require_file,
)
from geoloc.io.text import read_text
from geoloc.types import ImuSamples

__all__ = [
    "OxtsRecord",
    "OxtsSeries",
    "OXTS_FIELD_NAMES",
    "OXTS_RECORD_FIELDS",
    "parse_oxts_line",
    "read_oxts_record",
    "format_oxts_record",
    "read_oxts_dir",
    "anchor_from_oxts",
    "oxts_to_poses",
    "poses_to_oxts",
    "imu_from_oxts",
]


@dataclass(frozen=True)
class OxtsRecord:
    """One OXTS packet, the 30 fields of KITTI's dataformat.txt in file order (units in the names)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    vn_mps: float
    ve_mps: float
    vf_mps: float
    vl_mps: float
    vu_mps: float
    ax_mps2: float
    ay_mps2: float
    az_mps2: float
    af_mps2: float
    al_mps2: float
    au_mps2: float
    wx_radps: float
    wy_radps: float
    wz_radps: float
    wf_radps: float
    wl_radps: float
    wu_radps: float
    pos_accuracy_m: float
    vel_accuracy_mps: float
    navstat: int
    numsats: int
    posmode: int
    velmode: int
    orimode: int


_FIELDS = dataclasses.fields(OxtsRecord)
#: OxtsRecord's attribute names (with units), in file order.
OXTS_RECORD_FIELDS = tuple(f.name for f in _FIELDS)
_VALUES = operator.attrgetter(*(f.name for f in _FIELDS))  # much faster than dataclasses.astuple
_N_FLOAT = 25  # the last five fields are integers
#: dataformat.txt's short names, in file order (its 14th line says "ay" where it means "az").
OXTS_FIELD_NAMES = tuple(
    "lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
    "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode".split()
)


def parse_oxts_line(text: str, where: str) -> OxtsRecord:
    """Parses one OXTS line.

    Args:
        text: 30 whitespace-separated numbers.
        where: ``file:line`` for error messages.

    Raises:
        KittiFormatError: wrong number of fields, a non-number, NaN/inf, or a non-integer status field.
    """
    tokens = text.split()
    if len(tokens) != len(_FIELDS):
        raise KittiFormatError(f"{where}: expected {len(_FIELDS)} OXTS fields, got {len(tokens)}")
    values: list[float | int] = []
    for i, (tok, f) in enumerate(zip(tokens, _FIELDS, strict=True)):
        v = parse_finite(tok, f"{where}: field {i + 1} ({f.name})")
        if i >= _N_FLOAT:
            if v != int(v):
                raise KittiFormatError(f"{where}: field {i + 1} ({f.name}) is {tok!r}, not an integer")
            v = int(v)
        values.append(v)
    return OxtsRecord(*values)


def read_oxts_record(path: Path) -> OxtsRecord:
    """Reads one OXTS file (``oxts/data/<10 digits>.txt``: one line)."""
    path = Path(path)
    require_file(path, "OXTS record")
    lines = [(i, line) for i, line in enumerate(read_text(path, "OXTS record").splitlines()) if line.strip()]
    if len(lines) != 1:
        raise KittiFormatError(f"{path}: expected one OXTS line, got {len(lines)} non-empty lines")
    i, line = lines[0]
    return parse_oxts_line(line, f"{path}:{i + 1}")


def format_oxts_record(record: OxtsRecord) -> str:
    """One OXTS line (with newline); floats as shortest round-trip text, the status fields as integers."""
    values = _VALUES(record)
    parts = [repr(float(v)) for v in values[:_N_FLOAT]] + [str(int(v)) for v in values[_N_FLOAT:]]
    return " ".join(parts) + "\n"


@dataclass(frozen=True, eq=False)
class OxtsSeries:
    """The OXTS records of a drive that have both a timestamp and a file.

    Attributes:
        index: shape (N,) int, the record numbers (file names).
        t_s: shape (N,) float64 Unix seconds, strictly increasing.
        records: N records.
    """

    index: np.ndarray
    t_s: np.ndarray
    records: tuple[OxtsRecord, ...]

    def __len__(self) -> int:
        return len(self.records)


def read_oxts_dir(oxts_dir: Path) -> OxtsSeries:
    """Reads ``<oxts_dir>/timestamps.txt`` and ``<oxts_dir>/data/*.txt``.

    Missing-frame policy: a record whose timestamp line is empty is skipped silently; a record with a
    timestamp but no file is skipped with one warning naming the files.

    Raises:
        FileNotFoundError: the folder, its data/ folder or timestamps.txt is missing, or no record is left.
        KittiFormatError: a malformed timestamp or record (names the file and line).
    """
    oxts_dir = Path(oxts_dir)
    require_dir(oxts_dir, "OXTS")
    data_dir = require_dir(oxts_dir / "data", "OXTS records")
    t_all = read_kitti_timestamps(oxts_dir / "timestamps.txt")
    files = list_frame_files(data_dir, ".txt")
    index, t_s, records, lost = [], [], [], []
    for i, t in enumerate(t_all):
        if math.isnan(t):
            continue
        path = files.get(i)
        if path is None:
            lost.append(i)
            continue
        index.append(i)
        t_s.append(t)
        records.append(read_oxts_record(path))
    if lost:
        shown = ", ".join(str(j) for j in lost[:10]) + (", ..." if len(lost) > 10 else "")
        warnings.warn(
            f"{data_dir}: {len(lost)} of {len(t_all)} OXTS records missing (records {shown}); they are skipped",
            stacklevel=3,
        )
    if not records:
        raise FileNotFoundError(f"{data_dir}: no OXTS record with a timestamp in {oxts_dir / 'timestamps.txt'}")
    return OxtsSeries(np.array(index, dtype=np.int64), np.array(t_s), tuple(records))


def _columns(records: Sequence[OxtsRecord]) -> np.ndarray:
    return np.array([_VALUES(r)[:_N_FLOAT] for r in records], dtype=np.float64).reshape(-1, _N_FLOAT)


_COL = {f.name: i for i, f in enumerate(_FIELDS[:_N_FLOAT])}


def anchor_from_oxts(record: OxtsRecord) -> GeoAnchor:
    """The geo anchor the readers use: the record's latitude, longitude and altitude."""
    return GeoAnchor(lat_deg=record.lat_deg, lon_deg=record.lon_deg, alt_m=record.alt_m)


def oxts_to_poses(records: Sequence[OxtsRecord], frame: LocalFrame) -> np.ndarray:
    """The one OXTS -> pose conversion: ``T_world_body`` of each record.

    Position: (east, north) = ``frame.to_local(lat, lon)`` (the devkit's scaled Mercator), z = alt - anchor alt.
    Rotation: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (body x forward, y left, z up into east-north-up).

    Returns:
        shape (N, 4, 4) float64.
    """
    c = _columns(records)
    east, north = frame.to_local(c[:, _COL["lat_deg"]], c[:, _COL["lon_deg"]])
    t = np.stack([east, north, c[:, _COL["alt_m"]] - frame.anchor.alt_m], axis=-1)
    R = rpy_to_R(c[:, _COL["roll_rad"]], c[:, _COL["pitch_rad"]], c[:, _COL["yaw_rad"]])
    return make_T(R, t)


def _R_level_body(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    return rot_y(pitch_rad) @ rot_x(roll_rad)


def poses_to_oxts(
    T_world_body: np.ndarray,
    velocity_world_mps: np.ndarray,
    accel_body_mps2: np.ndarray,
    gyro_body_radps: np.ndarray,
    frame: LocalFrame,
    pos_accuracy_m: float = 0.0,
    vel_accuracy_mps: float = 0.0,
    navstat: int = 4,
    numsats: int = 0,
    mode: int = 0,
) -> list[OxtsRecord]:
    """Inverse of :func:`oxts_to_poses`, with the motion fields filled consistently (for writers/simulators).

    Args:
        T_world_body: shape (N, 4, 4).
        velocity_world_mps: shape (N, 3), east/north/up velocity of the body origin.
        accel_body_mps2: shape (N, 3), specific force in the body (= IMU) frame.
        gyro_body_radps: shape (N, 3), angular rate in the body frame.
        frame: the local frame the poses are expressed in.
        pos_accuracy_m, vel_accuracy_mps, navstat, numsats, mode: status fields copied into every record
            (``mode`` goes to posmode, velmode and orimode); the defaults mark exact, simulated data.

    Returns:
        N records: ax..az / wx..wz are the body vectors, af..au / wf..wu and vf..vu the level-frame ones.
    """
    T = np.asarray(T_world_body, np.float64).reshape(-1, 4, 4)
    n = len(T)
    v = np.asarray(velocity_world_mps, np.float64).reshape(n, 3)
    acc = np.asarray(accel_body_mps2, np.float64).reshape(n, 3)
    gyr = np.asarray(gyro_body_radps, np.float64).reshape(n, 3)
    roll, pitch, yaw = R_to_rpy(T[:, :3, :3])
    lat, lon = frame.to_geo(T[:, 0, 3], T[:, 1, 3])
    alt = T[:, 2, 3] + frame.anchor.alt_m
    R_lb = _R_level_body(roll, pitch)
    acc_level = np.einsum("nij,nj->ni", R_lb, acc)
    gyr_level = np.einsum("nij,nj->ni", R_lb, gyr)
    v_level = np.einsum("nji,nj->ni", rot_z(yaw), v)  # Rz(yaw)^T @ v_world
    records = []
    for k in range(n):
        records.append(
            OxtsRecord(
                float(lat[k]),
                float(lon[k]),
                float(alt[k]),
                float(roll[k]),
                float(pitch[k]),
                float(yaw[k]),
                float(v[k, 1]),
                float(v[k, 0]),
                *map(float, v_level[k]),
                *map(float, acc[k]),
                *map(float, acc_level[k]),
                *map(float, gyr[k]),
                *map(float, gyr_level[k]),
                float(pos_accuracy_m),
                float(vel_accuracy_mps),
                int(navstat),
                int(numsats),
                int(mode),
                int(mode),
                int(mode),
            )  # fmt: skip
        )
    return records


def imu_from_oxts(
    t_s: np.ndarray, records: Sequence[OxtsRecord], axes: Literal["body", "level"] = "body"
) -> ImuSamples:
    """IMU samples (IMU frame = body frame for KITTI) from OXTS records.

    Args:
        t_s: shape (N,) record times.
        records: N records.
        axes: ``"body"`` (default): the body-fixed ``ax ay az`` / ``wx wy wz``, the IMU frame proper.
            ``"level"``: ``af al au`` / ``wf wl wu``, which many KITTI tools feed to filters; they are the same
            vectors rotated into the level frame (roll and pitch removed), so they are IMU-frame readings only
            when the vehicle is level.

    Returns:
        ImuSamples with specific force in m/s^2 (about +9.81 on z at rest) and angular rate in rad/s.
    """
    if axes not in ("body", "level"):
        raise ValueError(f"imu_from_oxts: axes must be 'body' or 'level', got {axes!r}")
    c = _columns(records)
    names = ("ax", "ay", "az", "wx", "wy", "wz") if axes == "body" else ("af", "al", "au", "wf", "wl", "wu")
    cols = [_COL[f"{n}_mps2" if n[0] == "a" else f"{n}_radps"] for n in names]
    return ImuSamples(t_s=np.asarray(t_s, np.float64), accel_mps2=c[:, cols[:3]], gyro_radps=c[:, cols[3:]])
