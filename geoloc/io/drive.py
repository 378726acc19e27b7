"""One entry point that opens a drive in any supported layout."""

from __future__ import annotations

import os
import re
from pathlib import Path

from geoloc.io.generic_csv import (
    GEO_FILE,
    GROUNDTRUTH_FILE,
    IMU_FILE,
    MEASUREMENTS_FILE,
    is_generic_drive,
    read_generic_drive,
)
from geoloc.types import Drive

__all__ = ["open_drive", "KITTI_RAW_DRIVE_PATTERN"]

#: Folder name of a KITTI raw drive, e.g. ``2011_09_26_drive_0001_sync``.
KITTI_RAW_DRIVE_PATTERN = re.compile(r".*_drive_\d+_(sync|extract)")

_EXPECTED = (
    f"  - a generic CSV drive: {IMU_FILE} and/or {MEASUREMENTS_FILE} (optional {GROUNDTRUTH_FILE}, {GEO_FILE});\n"
    "  - a KITTI-360 root: calibration/ and data_poses*/ (then pass sequence, e.g. "
    "2013_05_28_drive_0000_sync);\n"
    "  - a KITTI raw drive folder: <date>_drive_<nnnn>_sync or _extract, holding oxts/."
)


def _kitti360_sequences(root: Path) -> list[str]:
    """Sequence folders found under the KITTI-360 pose folders (``data_poses/<seq>``, ``data_poses_oxts/...``)."""
    found = set()
    for poses in root.glob("data_poses*"):
        for candidate in (poses, poses / "data_poses"):
            if candidate.is_dir():
                found.update(p.name for p in candidate.iterdir() if p.is_dir() and "_drive_" in p.name)
    return sorted(found)


def open_drive(path: str | os.PathLike, sequence: str | None = None) -> Drive:
    """Opens a drive, detecting its layout.

    - generic CSV folder (imu.csv or measurements.csv present): ``geoloc.io.generic_csv.read_generic_drive``;
    - KITTI-360 root (``calibration/`` and ``data_poses*/``): ``geoloc.io.kitti360.read_kitti360_drive(root,
      sequence)``; without ``sequence``, the only sequence found under ``data_poses*/`` (an error if several);
    - KITTI raw drive folder (``*_drive_<nnnn>_sync`` or ``_extract`` with ``oxts/``):
      ``geoloc.io.kitti_raw.read_kitti_raw_drive``.

    Args:
        path: the folder.
        sequence: the KITTI-360 sequence; only for a KITTI-360 root.

    Returns:
        The drive (no image or scan is read).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: an unrecognised folder (the message lists the layouts expected), ``sequence`` given for a layout
            without sequences, or a KITTI-360 root with several sequences and none chosen.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder" + (" (it is a file)" if path.exists() else ""))

    if is_generic_drive(path):
        _refuse_sequence(path, sequence, "a generic CSV drive")
        return read_generic_drive(path)

    if (path / "calibration").is_dir() and any(p.is_dir() for p in path.glob("data_poses*")):
        if sequence is None:
            sequences = _kitti360_sequences(path)
            if len(sequences) != 1:
                raise ValueError(
                    f"{path}: a KITTI-360 root with {len(sequences)} sequences ({', '.join(sequences) or 'none'} "
                    "under data_poses*/); choose one with sequence="
                )
            sequence = sequences[0]
        from geoloc.io.kitti360 import read_kitti360_drive

        return read_kitti360_drive(path, sequence)

    if KITTI_RAW_DRIVE_PATTERN.fullmatch(path.name) and (path / "oxts").is_dir():
        _refuse_sequence(path, sequence, "a KITTI raw drive folder")
        from geoloc.io.kitti_raw import read_kitti_raw_drive

        return read_kitti_raw_drive(path)

    listing = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())[:12]
    raise ValueError(
        f"{path}: not a drive folder I recognise (it holds: {', '.join(listing) or 'nothing'}). Expected one of:\n"
        + _EXPECTED
    )


def _refuse_sequence(path: Path, sequence: str | None, layout: str) -> None:
    if sequence is not None:
        raise ValueError(f"{path}: sequence={sequence!r} given, but {layout} has no sequences")
