"""Dataset configs: which drive to open and how (YAML examples in configs/datasets/).

Example::

    cfg = load_dataset_config("datasets/kitti360.yaml", ["path=/data/KITTI-360", "ground_truth=poses"])
    drive = open_drive_from_config(cfg)

Every option is one that a reader has (:func:`geoloc.io.drive.open_drive`,
:func:`geoloc.io.gtsam_kitti.gtsam_kitti_drive`); an option that the chosen format does not have is an error,
never silently ignored.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from geoloc.config import ConfigError, load_config
from geoloc.io.drive import LAYOUTS, open_drive
from geoloc.types import Drive

__all__ = ["DATASET_FORMATS", "DatasetConfig", "load_dataset_config", "open_drive_from_config"]

#: ``auto`` (detect the layout), the layouts of :func:`geoloc.io.drive.open_drive`, and ``gtsam_kitti`` (the KITTI
#: IMU/GPS logs of the gtsam wheel, read directly; ``geoloc convert gtsam-kitti`` writes them as generic CSV).
DATASET_FORMATS = ("auto", *LAYOUTS, "gtsam_kitti")
_CHOICES = {
    "ground_truth": ("auto", "oxts", "poses"),
    "imu_source": ("auto", "imu_csv", "oxts"),
    "oxts_imu_axes": ("body", "level"),
}


@dataclass
class DatasetConfig:
    """Which drive to open, and the reader options.

    Attributes:
        path: the drive folder (a relative path is relative to the working directory): a generic CSV folder, a
            KITTI-360 root, or a KITTI raw ``<date>_drive_<nnnn>_sync`` folder. For ``gtsam_kitti``: a folder
            holding the three log files, or empty for those in the gtsam wheel.
        format: one of :data:`DATASET_FORMATS`.
        sequence: the KITTI-360 sequence (e.g. ``2013_05_28_drive_0000_sync``); None: the only one there.
        ground_truth: ``auto`` (OXTS for KITTI, groundtruth.csv for generic CSV, GPS for gtsam_kitti), ``oxts``
            or ``poses`` (KITTI-360's poses.txt).
        imu_source: ``auto``, ``imu_csv`` (KITTI-360's imu.csv or generic CSV) or ``oxts`` (KITTI layouts).
        oxts_imu_axes: for an IMU from OXTS: ``body`` (ax ay az / wx wy wz) or ``level`` (af al au / wf wl wu).
        gps_every_n: gtsam_kitti only: keep every N-th GPS epoch as a measurement (None: 1).
        gps_sigma_m: gtsam_kitti only: GPS sigma per axis, metres (None: GTSAM's example's, sqrt(0.07) m).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "gps_every_n": ">=1",
        "gps_sigma_m": ">0",
    }

    path: str = ""
    format: str = "auto"
    sequence: str | None = None
    ground_truth: str = "auto"
    imu_source: str = "auto"
    oxts_imu_axes: str = "body"
    gps_every_n: int | None = None
    gps_sigma_m: float | None = None

    def __post_init__(self):
        if self.format not in DATASET_FORMATS:
            raise ValueError(f"dataset config: format={self.format!r}: expected one of {DATASET_FORMATS}")
        for name, allowed in _CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"dataset config: {name}={getattr(self, name)!r}: expected one of {allowed}")
        if self.format == "gtsam_kitti":
            for name, default in (("sequence", None), *((k, v[0]) for k, v in _CHOICES.items())):
                if getattr(self, name) != default:
                    raise ValueError(f"dataset config: {name} is not an option of format 'gtsam_kitti'")
            if self.gps_every_n is not None and self.gps_every_n < 1:
                raise ValueError(f"dataset config: gps_every_n={self.gps_every_n!r}: must be >= 1")
            if self.gps_sigma_m is not None and not (math.isfinite(self.gps_sigma_m) and self.gps_sigma_m > 0):
                raise ValueError(f"dataset config: gps_sigma_m={self.gps_sigma_m!r}: must be positive and finite")
        else:
            if not self.path:
                raise ValueError(f"dataset config: path is required for format {self.format!r}")
            for name in ("gps_every_n", "gps_sigma_m"):
                if getattr(self, name) is not None:
                    raise ValueError(f"dataset config: {name} is an option of format 'gtsam_kitti' only")


def load_dataset_config(path: str | os.PathLike | None = None, overrides: Sequence[str] = ()) -> DatasetConfig:
    """:func:`geoloc.config.load_config` of a :class:`DatasetConfig`, with the file named in every error.

    Args:
        path: YAML file; a relative path not found is looked up in ``configs/`` (e.g. ``datasets/kitti360.yaml``).
        overrides: ``key=value`` strings, e.g. ``["path=/data/KITTI-360"]``.

    Raises:
        ConfigError: an unknown key, a wrong type or a value no reader supports (naming the file or overrides).
    """
    try:
        return load_config(DatasetConfig, path, overrides)
    except ConfigError:
        raise
    except ValueError as e:
        where = f"{path}" if path is not None else "overrides"
        raise ConfigError(f"{where}{' + overrides' if path is not None and overrides else ''}: {e}") from e


def open_drive_from_config(cfg: DatasetConfig) -> Drive:
    """Opens the drive a :class:`DatasetConfig` describes (reads no image or scan).

    ``gtsam_kitti`` goes to :func:`geoloc.io.gtsam_kitti.gtsam_kitti_drive`; every other format to
    :func:`geoloc.io.drive.open_drive`.

    Raises:
        FileNotFoundError, ValueError: those of the reader (naming the file, line and problem).
    """
    if cfg.format == "gtsam_kitti":
        from geoloc.io.gtsam_kitti import DEFAULT_GPS_SIGMA_M, GPS_FILE, IMU_FILE, METADATA_FILE, gtsam_kitti_drive

        folder = Path(cfg.path) if cfg.path else None
        files = {
            key: None if folder is None else folder / name
            for key, name in (("imu_path", IMU_FILE), ("gps_path", GPS_FILE), ("metadata_path", METADATA_FILE))
        }
        every_n = 1 if cfg.gps_every_n is None else cfg.gps_every_n
        sigma_m = DEFAULT_GPS_SIGMA_M if cfg.gps_sigma_m is None else cfg.gps_sigma_m
        return gtsam_kitti_drive(every_n, sigma_m, **files)
    return open_drive(
        cfg.path,
        cfg.sequence,
        layout=cfg.format,
        ground_truth=cfg.ground_truth,
        imu_source=cfg.imu_source,
        oxts_imu_axes=cfg.oxts_imu_axes,
    )
