"""Pieces shared by the KITTI raw and KITTI-360 readers (and the KITTI-360 writer).

- KITTI ``key: values`` calibration files (calib_cam_to_cam.txt, calib_imu_to_velo.txt, perspective.txt, ...).
- Plain numeric tables (poses.txt, cam0_to_world.txt, calib_cam_to_velo.txt).
- Timestamps ``YYYY-MM-DD HH:MM:SS.fffffffff`` <-> float64 seconds since the Unix epoch, UTC.
- Velodyne scans (``.bin``: float32 x, y, z, reflectance; ``.txt`` of the raw "extract" drives).
- The missing-frame policy (docs/formats/kitti.md): a frame exists for every line of the sensors'
  timestamps.txt; a sensor whose timestamp line is empty did not capture that frame and is listed in
  ``Frame.missing``; a sensor whose timestamp is present but whose file is absent is listed in ``Frame.missing``
  too, with one ``warnings.warn`` per sensor naming the files. Everything else that is wrong (missing folder or
  timestamps file, wrong number of fields, NaN/inf, timestamps going backwards) raises an error naming the file,
  the line and the problem.

Opening a drive lists each data folder once (``os.scandir``) and reads no image or scan: frames load lazily.
"""

from __future__ import annotations

import calendar
import math
import os
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from geoloc.io.text import read_text
from geoloc.types import Frame, LidarScan

__all__ = [
    "KittiFormatError",
    "parse_finite",
    "require_dir",
    "require_file",
    "parse_kitti_timestamp",
    "format_kitti_timestamp",
    "read_kitti_timestamps",
    "format_kitti_timestamps",
    "KittiCalibFile",
    "read_kitti_calib",
    "read_kitti_table",
    "format_floats",
    "read_velodyne_bin",
    "read_velodyne_txt",
    "list_frame_files",
    "SensorStream",
    "assemble_frames",
]


class KittiFormatError(ValueError):
    """A KITTI file that does not follow the published format. The message names the file, line and problem."""


def require_dir(path: Path, what: str) -> Path:
    """Returns ``path`` or raises FileNotFoundError naming it and what it should hold."""
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: folder not found ({what})")
    return path


def require_file(path: Path, what: str) -> Path:
    """Returns ``path`` or raises FileNotFoundError naming it and what it should hold."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found ({what})")
    return path


# ---------------------------------------------------------------- timestamps

_TIMESTAMP_RE = re.compile(r"^(\d{4})-(\d{2})-(\d{2}) (\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?$")


def parse_kitti_timestamp(text: str) -> float:
    """Parses ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC) into float64 seconds since the Unix epoch.

    The fraction may have 1 to 9 digits. float64 keeps about 0.2 microseconds at today's epoch values.

    Raises:
        ValueError: the text is not such a timestamp (the caller adds file and line).
    """
    m = _TIMESTAMP_RE.match(text.strip())
    if m is None:
        raise ValueError(f"not a timestamp 'YYYY-MM-DD HH:MM:SS.fffffffff': {text.strip()!r}")
    year, month, day, hour, minute, second = (int(g) for g in m.groups()[:6])
    try:
        datetime(year, month, day, hour, minute, second)  # validates the calendar fields
    except ValueError as e:
        raise ValueError(f"invalid date/time in {text.strip()!r}: {e}") from None
    frac = m.group(7) or "0"
    whole_s = calendar.timegm((year, month, day, hour, minute, second, 0, 0, 0))
    return float(whole_s) + int(frac) / 10.0 ** len(frac)


_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def format_kitti_timestamp(t_s: float) -> str:
    """Formats float64 Unix seconds (UTC) as ``YYYY-MM-DD HH:MM:SS.fffffffff`` (nanoseconds, rounded)."""
    if not math.isfinite(t_s):
        raise ValueError(f"cannot format non-finite time {t_s!r}")
    whole_s = math.floor(t_s)
    ns = round((t_s - whole_s) * 1e9)
    if ns >= 1_000_000_000:
        whole_s, ns = whole_s + 1, ns - 1_000_000_000
    stamp = _EPOCH + timedelta(seconds=whole_s)
    return f"{stamp:%Y-%m-%d %H:%M:%S}.{ns:09d}"


def format_kitti_timestamps(t_s: Sequence[float | None]) -> str:
    """The text of a timestamps.txt: one line per entry, an empty line for ``None`` / NaN (not captured)."""
    lines = []
    for t in t_s:
        lines.append("" if t is None or not math.isfinite(t) else format_kitti_timestamp(float(t)))
    return "".join(line + "\n" for line in lines)


def read_kitti_timestamps(path: Path) -> np.ndarray:
    """Reads a KITTI timestamps.txt.

    Returns:
        shape (N,) float64 Unix seconds, one per line (line i = frame i); NaN where a line is empty.

    Raises:
        FileNotFoundError: no such file.
        KittiFormatError: a line that is not a timestamp, or a timestamp not after the previous one.
    """
    require_file(path, "KITTI timestamps")
    lines = read_text(path, "KITTI timestamps").splitlines()
    t = np.full(len(lines), np.nan)
    last_i = -1
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            t[i] = parse_kitti_timestamp(line)
        except ValueError as e:
            raise KittiFormatError(f"{path}:{i + 1}: {e}") from None
        if last_i >= 0 and not t[i] > t[last_i]:
            raise KittiFormatError(
                f"{path}:{i + 1}: timestamp {line.strip()!r} is not after line {last_i + 1} "
                f"({lines[last_i].strip()!r}): timestamps go backwards or repeat"
            )
        last_i = i
    return t


# ---------------------------------------------------------------- calibration and numeric files


def parse_finite(token: str, where: str) -> float:
    """One finite number of a KITTI text file.

    Args:
        token: the text of the number.
        where: ``file:line: what`` (e.g. ``poses.txt:3: value 2``), the start of the error message.

    Raises:
        KittiFormatError: ``<where> is '<token>', not a number`` or ``<where> is '<token>' (NaN or infinite)``.
    """
    try:
        value = float(token)
    except ValueError:
        raise KittiFormatError(f"{where} is {token!r}, not a number") from None
    if not math.isfinite(value):
        raise KittiFormatError(f"{where} is {token!r} (NaN or infinite)")
    return value


def _floats(tokens: Sequence[str], where: str) -> np.ndarray:
    return np.array([parse_finite(tok, f"{where}: value {j + 1}") for j, tok in enumerate(tokens)], np.float64)


@dataclass(frozen=True)
class KittiCalibFile:
    """A parsed ``key: values`` calibration file.

    Attributes:
        path: the file.
        entries: key -> (1-based line number, the text after the colon).
    """

    path: Path
    entries: Mapping[str, tuple[int, str]] = field(default_factory=dict)

    def __contains__(self, key: str) -> bool:
        return key in self.entries

    def text(self, key: str) -> str:
        """The raw text of an entry (e.g. ``calib_time``)."""
        return self._entry(key)[1].strip()

    def array(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        """The entry's numbers as a float64 array of ``shape`` (row-major, as KITTI writes matrices).

        Raises:
            KeyError: the key is absent (message names the file).
            KittiFormatError: wrong number of values, a non-number, NaN or inf (message names file and line).
        """
        line_no, text = self._entry(key)
        tokens = text.split()
        n = math.prod(shape)
        where = f"{self.path}:{line_no}: {key}"
        if len(tokens) != n:
            raise KittiFormatError(f"{where}: expected {n} values {shape}, got {len(tokens)}")
        return _floats(tokens, where).reshape(shape)

    def size_px(self, key: str) -> tuple[int, int]:
        """An image size entry (``S_rect_00: 1.242000e+03 3.750000e+02``) as integer (width, height)."""
        w, h = self.array(key, (2,))
        if w < 1 or h < 1 or w != int(w) or h != int(h):
            raise KittiFormatError(f"{self.path}:{self.entries[key][0]}: {key} must be positive integers, got {w} {h}")
        return int(w), int(h)

    def _entry(self, key: str) -> tuple[int, str]:
        if key not in self.entries:
            raise KeyError(f"{self.path}: no entry {key!r} (has {sorted(self.entries)})")
        return self.entries[key]


def read_kitti_calib(path: Path) -> KittiCalibFile:
    """Reads a KITTI ``key: values`` file; blank lines are skipped, a line without a colon is an error."""
    require_file(path, "KITTI calibration")
    entries: dict[str, tuple[int, str]] = {}
    for i, line in enumerate(read_text(path, "KITTI calibration").splitlines()):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep or not key.strip() or " " in key.strip():
            raise KittiFormatError(f"{path}:{i + 1}: expected 'key: values', got {line.strip()[:60]!r}")
        if key.strip() in entries:
            raise KittiFormatError(f"{path}:{i + 1}: duplicate key {key.strip()!r} (first on line {entries[key][0]})")
        entries[key.strip()] = (i + 1, rest)
    return KittiCalibFile(path, entries)


def read_kitti_table(path: Path, n_cols: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Reads a whitespace-separated table of finite numbers with exactly ``n_cols`` per non-empty line.

    Returns:
        values: shape (N, n_cols) float64; line_numbers: shape (N,) int, 1-based line of each row.
    """
    require_file(path, what)
    rows, line_numbers = [], []
    for i, line in enumerate(read_text(path, what).splitlines()):
        tokens = line.split()
        if not tokens:
            continue
        where = f"{path}:{i + 1}"
        if len(tokens) != n_cols:
            raise KittiFormatError(f"{where}: expected {n_cols} values ({what}), got {len(tokens)}")
        rows.append(_floats(tokens, where))
        line_numbers.append(i + 1)
    return np.array(rows, dtype=np.float64).reshape(-1, n_cols), np.array(line_numbers, dtype=np.int64)


def format_floats(values) -> str:
    """Space-separated shortest round-trip representations (deterministic, exact when read back)."""
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).reshape(-1))


# ---------------------------------------------------------------- scans


def _scan_from_array(data: np.ndarray, path: Path, t_s: float) -> LidarScan:
    finite = np.isfinite(data).all(axis=1)
    if not finite.all():
        raise ValueError(f"{path}: point {int(np.argmin(finite))} has NaN or infinite values")
    return LidarScan(points_lidar=data[:, :3], intensity=data[:, 3], t_s=t_s)


def read_velodyne_bin(path: Path, t_s: float) -> LidarScan:
    """Reads a KITTI Velodyne ``.bin`` scan: float32 little-endian records (x, y, z, reflectance), lidar frame.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the size is not a multiple of 16 bytes, or a point is NaN/inf.
    """
    path = Path(path)
    require_file(path, "Velodyne scan")
    raw = path.read_bytes()
    if len(raw) % 16:
        raise ValueError(f"{path}: {len(raw)} bytes is not a whole number of 16-byte points (x, y, z, i float32)")
    return _scan_from_array(np.frombuffer(raw, dtype="<f4").reshape(-1, 4), path, t_s)


def read_velodyne_txt(path: Path, t_s: float) -> LidarScan:
    """Reads a Velodyne scan of a KITTI raw ``_extract`` drive: one ``x y z reflectance`` line per point."""
    path = Path(path)
    data, _ = read_kitti_table(path, 4, "Velodyne scan (text)")
    return _scan_from_array(data.astype(np.float32), path, t_s)


# ---------------------------------------------------------------- frames and the missing-frame policy

_FRAME_NAME_RE = re.compile(r"^(\d{10})\.([A-Za-z0-9]+)$")


def list_frame_files(folder: Path, suffix: str) -> dict[int, Path]:
    """Frame files ``<10-digit index><suffix>`` of a data folder, by index (one directory listing, no file read)."""
    files: dict[int, Path] = {}
    with os.scandir(folder) as it:
        for entry in it:
            m = _FRAME_NAME_RE.match(entry.name)
            if m is not None and "." + m.group(2) == suffix:
                files[int(m.group(1))] = folder / entry.name
    return files


@dataclass(frozen=True)
class SensorStream:
    """One sensor of a drive as listed on disk.

    Attributes:
        name: camera name (``cam_0``...) or ``lidar``.
        data_dir: the folder of its frame files.
        timestamps_path: the sensor's timestamps.txt (for messages).
        t_s: shape (N,) float64, NaN where the timestamp line is empty.
        files: frame index -> data file, from :func:`list_frame_files`.
    """

    name: str
    data_dir: Path
    timestamps_path: Path
    t_s: np.ndarray
    files: Mapping[int, Path]


def assemble_frames(
    streams: Sequence[SensorStream], scan_loader: Callable[[Path, float], LidarScan] | None
) -> tuple[Frame, ...]:
    """Builds one lazily loaded Frame per timestamp index by the missing-frame policy (module docstring).

    A frame's time is that of the first stream (the readers put the lidar first) with a timestamp at that
    index. An index at which no sensor has a timestamp gives no frame.

    Raises:
        KittiFormatError: frame times that go backwards across sensors.
    """
    n = max((len(s.t_s) for s in streams), default=0)
    lost: dict[str, list[int]] = {s.name: [] for s in streams}
    frames: list[Frame] = []
    for i in range(n):
        t_frame = math.nan
        images: dict[str, Path] = {}
        scan_path: Path | None = None
        missing: list[str] = []
        for s in streams:
            t = s.t_s[i] if i < len(s.t_s) else math.nan
            if math.isnan(t_frame) and not math.isnan(t):
                t_frame = float(t)
            path = s.files.get(i)
            if math.isnan(t) or path is None:
                missing.append(s.name)
                if not math.isnan(t):
                    lost[s.name].append(i)
                continue
            if s.name == "lidar":
                scan_path = path
            else:
                images[s.name] = path
        if math.isnan(t_frame):
            continue
        if frames and not t_frame > frames[-1].t_s:
            raise KittiFormatError(
                f"frame {i}: time {t_frame!r} is not after frame {frames[-1].index} ({frames[-1].t_s!r}); "
                f"check {', '.join(str(s.timestamps_path) for s in streams)}"
            )
        frames.append(
            Frame(
                index=i,
                t_s=t_frame,
                image_paths=images,
                scan_path=scan_path,
                missing=tuple(missing),
                scan_loader=scan_loader if scan_path is not None else None,
            )
        )
    for s in streams:
        if lost[s.name]:
            idx = lost[s.name]
            shown = ", ".join(str(j) for j in idx[:10]) + (", ..." if len(idx) > 10 else "")
            warnings.warn(
                f"{s.data_dir}: {len(idx)} of {len(s.t_s)} {s.name} frame files missing (frames {shown}), "
                f"listed in {s.timestamps_path}; those frames are marked missing for {s.name}",
                stacklevel=3,
            )
    return tuple(frames)
