"""``geoloc convert``: turn other formats into a generic CSV drive (one sub-command per source format)."""

from __future__ import annotations

import argparse
import math

import numpy as np

from geoloc.io.gtsam_kitti import DEFAULT_GPS_SIGMA_M, convert_gtsam_kitti
from geoloc.types import Drive
from runners._argtypes import help_and_fail, positive_float, positive_int


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "convert",
        help="convert other formats into a generic CSV drive",
        description="Convert other formats into a generic CSV drive (docs/formats/generic_csv.md).",
    )
    parser.set_defaults(func=lambda args: help_and_fail(parser))
    formats = parser.add_subparsers(dest="format", metavar="FORMAT")

    gk = formats.add_parser(
        "gtsam-kitti",
        help="the KITTI IMU/GPS logs shipped in the gtsam wheel",
        description="Write the real KITTI IMU (100 Hz) and GPS (1 Hz) logs of the gtsam wheel as a generic CSV "
        "drive: imu.csv, measurements.csv (position-only GPS, every N-th epoch) and groundtruth.csv (every GPS "
        "epoch, yaw derived from the direction of motion). No geo.json: the logs' geo anchor is unknown.",
    )
    gk.add_argument("--out", required=True, metavar="DIR", help="drive folder to write (created if needed)")
    gk.add_argument(
        "--every-n", type=positive_int, default=1, metavar="N", help="keep every N-th GPS epoch (default 1)"
    )
    gk.add_argument(
        "--gps-sigma-m",
        type=positive_float,
        default=DEFAULT_GPS_SIGMA_M,
        metavar="S",
        help=f"GPS position sigma per axis, metres (default sqrt(0.07) = {DEFAULT_GPS_SIGMA_M:.3f}, GTSAM's example)",
    )
    gk.set_defaults(func=_run_gtsam_kitti)


def _run_gtsam_kitti(args: argparse.Namespace) -> int:
    drive = convert_gtsam_kitti(args.out, every_n=args.every_n, gps_sigma_m=args.gps_sigma_m)
    print(summary(drive))
    return 0


def summary(drive: Drive) -> str:
    """A few lines: IMU samples, rate and duration; ground-truth epochs and duration; measurements; anchor."""
    lines = [f"drive {drive.name!r} in {drive.root}"]
    if drive.imu is not None and len(drive.imu):
        t = drive.imu.t_s
        rate_hz = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else math.nan
        lines.append(f"  imu:          {len(t)} samples, {rate_hz:.1f} Hz, {t[-1] - t[0]:.1f} s from t = {t[0]:.3f} s")
    if drive.ground_truth is not None and len(drive.ground_truth):
        t = drive.ground_truth.t_s
        lines.append(f"  ground truth: {len(t)} epochs, {t[-1] - t[0]:.1f} s from t = {t[0]:.3f} s")
    if drive.measurements:
        kind = "pose" if any(m.has_yaw for m in drive.measurements) else "position-only"
        lines.append(f"  measurements: {len(drive.measurements)} ({kind})")
    lines.append(f"  geo anchor:   {drive.anchor if drive.anchor is not None else 'unknown'}")
    return "\n".join(lines)
