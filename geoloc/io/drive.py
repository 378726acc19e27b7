"""One entry point that opens a drive in any supported layout."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Literal

from geoloc.io.generic_csv import (
    GEO_FILE,
    GROUNDTRUTH_FILE,
    IMU_FILE,
    MEASUREMENTS_FILE,
    is_generic_drive,
    read_generic_drive,
)
from geoloc.types import Drive

__all__ = ["open_drive", "detect_layout", "kitti360_sequences", "LAYOUTS", "KITTI_RAW_DRIVE_PATTERN"]

#: Folder name of a KITTI raw drive, e.g. ``2011_09_26_drive_0001_sync``.
KITTI_RAW_DRIVE_PATTERN = re.compile(r".*_drive_\d+_(sync|extract)")

#: The layouts :func:`open_drive` reads.
LAYOUTS = ("generic_csv", "kitti360", "kitti_raw")
Layout = Literal["generic_csv", "kitti360", "kitti_raw"]

_EXPECTED = (
    f"  - a generic CSV drive: {IMU_FILE} and/or {MEASUREMENTS_FILE} (optional {GROUNDTRUTH_FILE}, {GEO_FILE});\n"
    "  - a KITTI-360 root: calibration/ and data_poses*/ (then pass sequence, e.g. "
    "2013_05_28_drive_0000_sync);\n"
    "  - a KITTI raw drive folder: <date>_drive_<nnnn>_sync or _extract, holding oxts/."
)


def kitti360_sequences(root: Path) -> list[str]:
    """Sequence folders found under the KITTI-360 pose folders (``data_poses/<seq>``, ``data_poses_oxts/...``)."""
    found = set()
    for poses in root.glob("data_poses*"):
        for candidate in (poses, poses / "data_poses"):
            if candidate.is_dir():
                found.update(p.name for p in candidate.iterdir() if p.is_dir() and "_drive_" in p.name)
    return sorted(found)


def detect_layout(path: str | os.PathLike) -> Layout:
    """The layout of a drive folder, from the names of what it holds (no file is read).

    - ``"generic_csv"``: imu.csv or measurements.csv present;
    - ``"kitti360"``: ``calibration/`` and ``data_poses*/`` (a KITTI-360 root);
    - ``"kitti_raw"``: a folder named ``*_drive_<nnnn>_sync`` or ``_extract`` holding ``oxts/``.

    Raises:
        FileNotFoundError: ``path`` is not a folder.
        ValueError: none of these (the message lists what the folder holds and the layouts expected).
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder" + (" (it is a file)" if path.exists() else ""))
    if is_generic_drive(path):
        return "generic_csv"
    if (path / "calibration").is_dir() and any(p.is_dir() for p in path.glob("data_poses*")):
        return "kitti360"
    if KITTI_RAW_DRIVE_PATTERN.fullmatch(path.name) and (path / "oxts").is_dir():
        return "kitti_raw"
    listing = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())[:12]
    raise ValueError(
        f"{path}: not a drive folder I recognise (it holds: {', '.join(listing) or 'nothing'}). Expected one of:\n"
        + _EXPECTED
    )


def open_drive(
    path: str | os.PathLike,
    sequence: str | None = None,
    *,
    layout: Literal["auto", "generic_csv", "kitti360", "kitti_raw"] = "auto",
    ground_truth: Literal["auto", "oxts", "poses"] = "auto",
    imu_source: Literal["auto", "imu_csv", "oxts"] = "auto",
    oxts_imu_axes: Literal["body", "level"] = "body",
) -> Drive:
    """Opens a drive, detecting its layout (:func:`detect_layout`) unless ``layout`` names it.

    - generic CSV folder: ``geoloc.io.generic_csv.read_generic_drive``;
    - KITTI-360 root: ``geoloc.io.kitti360.read_kitti360_drive(root, sequence, ...)``; without ``sequence``, the
      only sequence found under ``data_poses*/`` (an error if several);
    - KITTI raw drive folder: ``geoloc.io.kitti_raw.read_kitti_raw_drive``.

    Options that a layout does not have are refused (an error naming the option), never silently ignored.

    Args:
        path: the folder.
        sequence: the KITTI-360 sequence; only for a KITTI-360 root.
        layout: ``"auto"`` or one of :data:`LAYOUTS` (then no detection: that reader's own errors say what is
            missing).
        ground_truth: ``"auto"`` (the layout's own: OXTS for KITTI, groundtruth.csv for generic CSV), ``"oxts"``
            (KITTI layouts) or ``"poses"`` (KITTI-360's poses.txt).
        imu_source: ``"auto"`` (KITTI-360: imu.csv when present, else OXTS; KITTI raw: OXTS; generic: imu.csv),
            ``"imu_csv"`` (KITTI-360 or generic CSV) or ``"oxts"`` (KITTI layouts).
        oxts_imu_axes: for an IMU from OXTS, ``"body"`` (``ax ay az`` / ``wx wy wz``) or ``"level"``
            (``af al au`` / ``wf wl wu``), see :func:`geoloc.io.oxts.imu_from_oxts`.

    Returns:
        The drive (no image or scan is read).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: an unrecognised folder (the message lists the layouts expected), an option the layout does not
            have, or a KITTI-360 root with several sequences and none chosen.
    """
    path = Path(path)
    if layout == "auto":
        layout = detect_layout(path)
    elif layout not in LAYOUTS:
        raise ValueError(f"open_drive: layout must be 'auto' or one of {LAYOUTS}, got {layout!r}")
    elif not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder" + (" (it is a file)" if path.exists() else ""))
    supported = {
        "generic_csv": {"ground_truth": ("auto",), "imu_source": ("auto", "imu_csv"), "oxts_imu_axes": ("body",)},
        "kitti360": {"ground_truth": ("auto", "oxts", "poses"), "imu_source": ("auto", "imu_csv", "oxts")},
        "kitti_raw": {"ground_truth": ("auto", "oxts"), "imu_source": ("auto", "oxts")},
    }[layout]
    options = {"ground_truth": ground_truth, "imu_source": imu_source, "oxts_imu_axes": oxts_imu_axes}
    for name, value in options.items():
        allowed = supported.get(name, ("body", "level"))
        if value not in allowed:
            raise ValueError(f"{path}: {name}={value!r} is not available for a {layout} drive (has: {allowed})")

    if layout == "generic_csv":
        _refuse_sequence(path, sequence, "a generic CSV drive")
        return read_generic_drive(path)
    if layout == "kitti360":
        if sequence is None:
            sequences = kitti360_sequences(path)
            if len(sequences) != 1:
                raise ValueError(
                    f"{path}: a KITTI-360 root with {len(sequences)} sequences ({', '.join(sequences) or 'none'} "
                    "under data_poses*/); choose one with sequence="
                )
            sequence = sequences[0]
        from geoloc.io.kitti360 import read_kitti360_drive

        gt = "oxts" if ground_truth == "auto" else ground_truth
        return read_kitti360_drive(path, sequence, gt, imu_source=imu_source, oxts_imu_axes=oxts_imu_axes)

    _refuse_sequence(path, sequence, "a KITTI raw drive folder")
    from geoloc.io.kitti_raw import read_kitti_raw_drive

    return read_kitti_raw_drive(path, oxts_imu_axes=oxts_imu_axes)


def _refuse_sequence(path: Path, sequence: str | None, layout: str) -> None:
    if sequence is not None:
        raise ValueError(f"{path}: sequence={sequence!r} given, but {layout} has no sequences")
