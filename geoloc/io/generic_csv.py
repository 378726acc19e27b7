"""The generic CSV drive: IMU, pose measurements, ground truth and geo anchor in plain text files.

A drive folder holds (format specification, example and error policy: docs/formats/generic_csv.md):

- ``imu.csv``: ``t_s,ax_mps2,ay_mps2,az_mps2,wx_radps,wy_radps,wz_radps`` in the IMU frame (x forward, y left,
  z up; about +9.8 m/s^2 on z at rest);
- ``measurements.csv``: ``t_s,x_m,y_m,yaw_rad,cov_xx,cov_xy,cov_xyaw,cov_yy,cov_yyaw,cov_yawyaw`` in the world
  frame; an empty yaw with empty yaw covariances is a position-only measurement;
- ``groundtruth.csv`` (optional): ``t_s,x_m,y_m,z_m,yaw_rad`` (``T_world_body`` with zero roll and pitch);
- ``geo.json`` (optional): ``{"lat_deg": ..., "lon_deg": ..., "alt_m": ...}``, the world frame's anchor.

At least one of imu.csv and measurements.csv must be present. Bad input raises an error that names the file, the
line and the problem; nothing is repaired silently. Writers use ``repr`` floats (exact round trip) and write each
file atomically.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoloc.geo import GeoAnchor
from geoloc.geometry import T_from_xy_yaw, xy_yaw_of_T
from geoloc.io.atomic import write_json_atomic, write_text_atomic
from geoloc.io.text import read_lines, read_text
from geoloc.types import Drive, ImuSamples, PoseMeasurement, PoseSeries

__all__ = [
    "IMU_FILE",
    "MEASUREMENTS_FILE",
    "GROUNDTRUTH_FILE",
    "GEO_FILE",
    "IMU_COLUMNS",
    "MEASUREMENT_COLUMNS",
    "GROUNDTRUTH_COLUMNS",
    "NumericTable",
    "read_numeric_table",
    "read_imu_csv",
    "write_imu_csv",
    "read_measurements_csv",
    "write_measurements_csv",
    "read_groundtruth_csv",
    "write_groundtruth_csv",
    "read_geo_json",
    "write_geo_json",
    "is_generic_drive",
    "read_generic_drive",
    "write_generic_drive",
]

_log = logging.getLogger(__name__)

IMU_FILE = "imu.csv"
MEASUREMENTS_FILE = "measurements.csv"
GROUNDTRUTH_FILE = "groundtruth.csv"
GEO_FILE = "geo.json"

IMU_COLUMNS = ("t_s", "ax_mps2", "ay_mps2", "az_mps2", "wx_radps", "wy_radps", "wz_radps")
MEASUREMENT_COLUMNS = (
    "t_s",
    "x_m",
    "y_m",
    "yaw_rad",
    "cov_xx",
    "cov_xy",
    "cov_xyaw",
    "cov_yy",
    "cov_yyaw",
    "cov_yawyaw",
)
GROUNDTRUTH_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "yaw_rad")
_YAW_COLUMNS = ("yaw_rad", "cov_xyaw", "cov_yyaw", "cov_yawyaw")
_GEO_KEYS = ("lat_deg", "lon_deg", "alt_m")
MEASUREMENT_SOURCE = "csv"


# ---------------------------------------------------------------- one table parser for every text table


@dataclass(frozen=True, eq=False)
class NumericTable:
    """A parsed numeric text table.

    Attributes:
        path: the file it was read from.
        columns: column name -> values, shape (N,) float64; NaN only where a column allowed empty fields.
        line_numbers: the 1-based line of each row in the file, shape (N,) int.
    """

    path: Path
    columns: dict[str, np.ndarray]
    line_numbers: np.ndarray

    def __len__(self) -> int:
        return len(self.line_numbers)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def stack(self, names: Sequence[str]) -> np.ndarray:
        """Columns side by side, shape (N, len(names))."""
        return np.stack([self.columns[n] for n in names], axis=1) if len(self) else np.zeros((0, len(names)))

    def where(self, row: int) -> str:
        """``'<path>, line <n>'`` for error messages about a row."""
        return f"{self.path}, line {int(self.line_numbers[row])}"


def read_numeric_table(
    path: str | os.PathLike,
    columns: Sequence[str],
    *,
    delimiter: str | None = ",",
    allow_empty: Sequence[str] = (),
    increasing: str | None = "t_s",
    any_order: bool = True,
) -> NumericTable:
    """Reads a text table of numbers with a header line, checking every field.

    Lines that are blank or start with ``#`` are skipped; the first other line is the header. Fields are stripped
    of surrounding spaces; there is no quoting. The file is UTF-8; a byte-order mark is ignored.

    Args:
        path: the file.
        columns: the expected column names (all required, no others).
        delimiter: field separator; None splits on runs of whitespace.
        allow_empty: columns whose fields may be empty (read as NaN).
        increasing: a column whose values must be strictly increasing (timestamps), or None.
        any_order: accept the columns in any order (else exactly in the order given).

    Returns:
        The table.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: naming the file and line: not UTF-8 (:class:`geoloc.io.text.TextEncodingError`), no header,
            missing, unknown or repeated columns, a wrong number of fields, an empty or unparseable number, NaN or
            infinity, a timestamp that repeats or goes backwards.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")

    def split(line: str) -> list[str]:
        return [f.strip() for f in (line.split() if delimiter is None else line.split(delimiter))]

    header: list[str] | None = None
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    empty_ok: set[int] = set()
    order: list[int] = []
    for line_no, line in enumerate(read_lines(path), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = split(text)
        if header is None:
            header = fields
            order = _column_order(path, line_no, header, columns, any_order)
            empty_ok = {i for i, name in enumerate(header) if name in allow_empty}
            continue
        if len(fields) != len(header):
            raise ValueError(f"{path}, line {line_no}: {len(fields)} fields, expected {len(header)} ({text!r})")
        rows.append([_parse_number(path, line_no, header[i], s, i in empty_ok) for i, s in enumerate(fields)])
        line_numbers.append(line_no)
    if header is None:
        raise ValueError(f"{path}: empty file, expected a header line {','.join(columns)}")

    data = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    table = NumericTable(
        path=path,
        columns={name: data[:, order[k]].copy() for k, name in enumerate(columns)},
        line_numbers=np.array(line_numbers, dtype=int),
    )
    if increasing is not None and len(table) > 1:
        d = np.diff(table[increasing])
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0)) + 1
            t_prev, t_now = float(table[increasing][i - 1]), float(table[increasing][i])
            what = "repeats" if t_now == t_prev else "goes backwards"
            raise ValueError(
                f"{table.where(i)}: {increasing} {what} ({t_now!r} after {t_prev!r} on line "
                f"{int(table.line_numbers[i - 1])}); timestamps must be strictly increasing"
            )
    return table


def _column_order(path: Path, line_no: int, header: list[str], columns: Sequence[str], any_order: bool) -> list[int]:
    repeated = sorted({name for name in header if header.count(name) > 1})
    missing = [name for name in columns if name not in header]
    unknown = [name for name in header if name not in columns]
    if repeated or missing or unknown:
        problems = [
            f"{label} {', '.join(name or repr(name) for name in names)}"
            for label, names in (("missing", missing), ("unknown", unknown), ("repeated", repeated))
            if names
        ]
        raise ValueError(
            f"{path}, line {line_no}: bad header ({'; '.join(problems)}); expected columns {','.join(columns)}"
        )
    if not any_order and list(header) != list(columns):
        raise ValueError(f"{path}, line {line_no}: columns {header} are not in the expected order {list(columns)}")
    return [header.index(name) for name in columns]


def _parse_number(path: Path, line_no: int, column: str, text: str, empty_ok: bool) -> float:
    if not text:
        if empty_ok:
            return math.nan
        raise ValueError(f"{path}, line {line_no}: column {column} is empty")
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{path}, line {line_no}: column {column}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{path}, line {line_no}: column {column}: {text!r} is not finite (NaN or infinity)")
    return value


def _format_rows(columns: Sequence[str], rows: Sequence[Sequence[float | None]]) -> str:
    """CSV text: header then rows, floats as ``repr`` (shortest exact round trip), None as an empty field."""
    lines = [",".join(columns)]
    lines.extend(",".join("" if v is None else repr(float(v)) for v in row) for row in rows)
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- imu.csv


def read_imu_csv(path: str | os.PathLike) -> ImuSamples:
    """Reads ``imu.csv`` (specific force and angular rate in the IMU frame: x forward, y left, z up).

    Returns:
        ImuSamples: t_s shape (N,), accel_mps2 and gyro_radps shape (N, 3).

    Raises:
        FileNotFoundError, ValueError: see :func:`read_numeric_table`.
    """
    table = read_numeric_table(path, IMU_COLUMNS)
    return ImuSamples(table["t_s"], table.stack(IMU_COLUMNS[1:4]), table.stack(IMU_COLUMNS[4:7]))


def write_imu_csv(path: str | os.PathLike, imu: ImuSamples) -> None:
    """Writes ``imu.csv`` atomically, at full precision."""
    rows = np.column_stack([imu.t_s, imu.accel_mps2, imu.gyro_radps]).tolist()
    write_text_atomic(path, _format_rows(IMU_COLUMNS, rows))


# ---------------------------------------------------------------- measurements.csv


def read_measurements_csv(path: str | os.PathLike) -> tuple[PoseMeasurement, ...]:
    """Reads ``measurements.csv``: world-frame pose (or position-only) measurements with covariances.

    A row with an empty ``yaw_rad`` and empty ``cov_xyaw``, ``cov_yyaw``, ``cov_yawyaw`` is position-only (a 2x2
    covariance); a row with all four given has a 3x3 covariance over (x_m, y_m, yaw_rad). The covariance is stored
    as its upper triangle, so it is symmetric by construction; it must be positive definite.

    Returns:
        The measurements in time order, ``source`` = ``"csv"``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming file and line: see :func:`read_numeric_table`, plus yaw given without its covariances
            (or the reverse), and a covariance that is not positive definite.
    """
    table = read_numeric_table(path, MEASUREMENT_COLUMNS, allow_empty=_YAW_COLUMNS)
    yaw_parts = table.stack(_YAW_COLUMNS)
    out = []
    for i in range(len(table)):
        given = ~np.isnan(yaw_parts[i])
        if given.any() and not given.all():
            present = [c for c, g in zip(_YAW_COLUMNS, given, strict=True) if g]
            absent = [c for c, g in zip(_YAW_COLUMNS, given, strict=True) if not g]
            raise ValueError(
                f"{table.where(i)}: {', '.join(present)} given but {', '.join(absent)} empty; a pose measurement "
                f"needs all of {', '.join(_YAW_COLUMNS)}, a position-only one none of them"
            )
        c = {name: table[name][i] for name in MEASUREMENT_COLUMNS[4:]}
        if given.all():
            yaw: float | None = float(table["yaw_rad"][i])
            cov = np.array(
                [
                    [c["cov_xx"], c["cov_xy"], c["cov_xyaw"]],
                    [c["cov_xy"], c["cov_yy"], c["cov_yyaw"]],
                    [c["cov_xyaw"], c["cov_yyaw"], c["cov_yawyaw"]],
                ]
            )
        else:
            yaw = None
            cov = np.array([[c["cov_xx"], c["cov_xy"]], [c["cov_xy"], c["cov_yy"]]])
        eig = np.linalg.eigvalsh(cov)
        if eig.min() <= 0.0:
            raise ValueError(
                f"{table.where(i)}: covariance is not positive definite (eigenvalues {np.array2string(eig)})"
            )
        xy = (table["x_m"][i], table["y_m"][i])
        out.append(PoseMeasurement(float(table["t_s"][i]), xy, yaw, cov, source=MEASUREMENT_SOURCE))
    return tuple(out)


def write_measurements_csv(path: str | os.PathLike, measurements: Sequence[PoseMeasurement]) -> None:
    """Writes ``measurements.csv`` atomically, at full precision (empty yaw fields for position-only ones).

    Raises:
        ValueError: measurement times not strictly increasing (the reader would refuse the file).
    """
    t = np.array([m.t_s for m in measurements], dtype=np.float64)
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise ValueError(f"{path}: measurement {i} at t={t[i]!r} is not after measurement {i - 1} at t={t[i - 1]!r}")
    rows: list[list[float | None]] = []
    for m in measurements:
        x, y = m.xy_m
        c = m.cov
        if m.yaw_rad is None:
            rows.append([m.t_s, x, y, None, c[0, 0], c[0, 1], None, c[1, 1], None, None])
        else:
            rows.append([m.t_s, x, y, m.yaw_rad, c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2]])
    write_text_atomic(path, _format_rows(MEASUREMENT_COLUMNS, rows))


# ---------------------------------------------------------------- groundtruth.csv


def read_groundtruth_csv(path: str | os.PathLike) -> PoseSeries:
    """Reads ``groundtruth.csv``: ``T_world_body`` with the given x, y, z, yaw and zero roll and pitch."""
    table = read_numeric_table(path, GROUNDTRUTH_COLUMNS)
    T = T_from_xy_yaw(table["x_m"], table["y_m"], table["yaw_rad"], table["z_m"]).reshape(len(table), 4, 4)
    return PoseSeries(table["t_s"], T)


def write_groundtruth_csv(path: str | os.PathLike, poses: PoseSeries) -> None:
    """Writes ``groundtruth.csv`` atomically: x, y, z and yaw of each pose (roll and pitch are not stored)."""
    xy_yaw = xy_yaw_of_T(poses.T_world_body).reshape(-1, 3)
    z = poses.T_world_body[:, 2, 3]
    rows = np.column_stack([poses.t_s, xy_yaw[:, 0], xy_yaw[:, 1], z, xy_yaw[:, 2]]).tolist()
    write_text_atomic(path, _format_rows(GROUNDTRUTH_COLUMNS, rows))


# ---------------------------------------------------------------- geo.json


def read_geo_json(path: str | os.PathLike) -> GeoAnchor:
    """Reads ``geo.json``: ``{"lat_deg": <float>, "lon_deg": <float>}`` with optional ``"alt_m"``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the file (and line for a JSON syntax error): not an object, missing or unknown keys, a
            value that is not a finite number, a latitude/longitude out of range.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        obj = json.loads(read_text(path, "geo anchor"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}, line {e.lineno}: not valid JSON ({e.msg})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a JSON object with keys lat_deg, lon_deg[, alt_m]")
    missing = [k for k in ("lat_deg", "lon_deg") if k not in obj]
    unknown = [k for k in obj if k not in _GEO_KEYS]
    if missing or unknown:
        raise ValueError(f"{path}: missing keys {missing}, unknown keys {unknown}; expected lat_deg, lon_deg[, alt_m]")
    values = {}
    for key, value in obj.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"{path}: {key} = {value!r} is not a finite number")
        values[key] = float(value)
    try:
        return GeoAnchor(**values)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def write_geo_json(path: str | os.PathLike, anchor: GeoAnchor) -> None:
    """Writes ``geo.json`` atomically (full float64 precision)."""
    obj = {"lat_deg": anchor.lat_deg, "lon_deg": anchor.lon_deg, "alt_m": anchor.alt_m}
    write_json_atomic(path, obj)


# ---------------------------------------------------------------- the drive folder


def is_generic_drive(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` looks like a generic CSV drive (has imu.csv or measurements.csv)."""
    folder = Path(folder)
    return (folder / IMU_FILE).is_file() or (folder / MEASUREMENTS_FILE).is_file()


def read_generic_drive(folder: str | os.PathLike) -> Drive:
    """Reads a generic CSV drive folder.

    Args:
        folder: holds imu.csv and/or measurements.csv, optionally groundtruth.csv and geo.json.

    Returns:
        Drive named after the folder, without frames or rig (the IMU frame is taken as the body frame); ``imu`` is
        None without imu.csv, ``measurements`` empty without measurements.csv, ``ground_truth`` and ``anchor`` None
        without their files.

    Raises:
        FileNotFoundError: the folder does not exist, or has neither imu.csv nor measurements.csv.
        ValueError: bad content, naming the file and line (see the per-file readers).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    if not is_generic_drive(folder):
        raise FileNotFoundError(
            f"{folder}: not a generic CSV drive: neither {IMU_FILE} nor {MEASUREMENTS_FILE} is present "
            f"(optional: {GROUNDTRUTH_FILE}, {GEO_FILE}); see docs/formats/generic_csv.md"
        )
    imu_path, meas_path, gt_path, geo_path = (
        folder / n for n in (IMU_FILE, MEASUREMENTS_FILE, GROUNDTRUTH_FILE, GEO_FILE)
    )
    return Drive(
        name=folder.resolve().name,
        imu=read_imu_csv(imu_path) if imu_path.is_file() else None,
        ground_truth=read_groundtruth_csv(gt_path) if gt_path.is_file() else None,
        anchor=read_geo_json(geo_path) if geo_path.is_file() else None,
        measurements=read_measurements_csv(meas_path) if meas_path.is_file() else (),
        root=folder,
    )


def write_generic_drive(folder: str | os.PathLike, drive: Drive) -> None:
    """Writes a drive as a generic CSV folder, each file atomically.

    The folder then holds exactly this drive: files of the format that the drive has no data for (e.g. a
    geo.json left by an earlier write when ``drive.anchor`` is None) are removed. Frames and rig are not
    representable and are not written (a warning is logged when the drive has frames); roll and pitch of the
    ground truth are not stored.

    Raises:
        ValueError: the drive has neither IMU samples nor measurements (the reader would refuse the folder), or
            ``folder`` is a file.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{folder}: exists and is not a folder; a generic CSV drive is written into a folder")
    if drive.imu is None and not drive.measurements:
        raise ValueError(f"{folder}: drive {drive.name!r} has neither IMU samples nor measurements to write")
    if drive.frames:
        n = len(drive.frames)
        _log.warning("%s: the %d frames of drive %r are not written (no images in this format)", folder, n, drive.name)
    folder.mkdir(parents=True, exist_ok=True)
    parts = (
        (IMU_FILE, drive.imu, write_imu_csv),
        (MEASUREMENTS_FILE, drive.measurements or None, write_measurements_csv),
        (GROUNDTRUTH_FILE, drive.ground_truth, write_groundtruth_csv),
        (GEO_FILE, drive.anchor, write_geo_json),
    )
    for name, value, writer in parts:
        if value is not None:
            writer(folder / name, value)
        elif (folder / name).exists():
            _log.info("%s: removing %s (drive %r has none)", folder, name, drive.name)
            (folder / name).unlink()
