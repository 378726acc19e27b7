"""Relative motions (lidar odometry of a closed loop) as CSV: ``OUT/registrations/odometry_<loop>.csv``.

One row per motion: ``t_from_s,t_to_s`` (the two frames' times), ``x_m,y_m,z_m,qx,qy,qz,qw`` (``T_a_b``: the body
at ``t_to_s`` in the body frame at ``t_from_s``, the rotation a unit Hamilton quaternion as in TUM files), then the
upper triangle of the 6x6 covariance over GTSAM's Pose3 tangent (rot_x, rot_y, rot_z, t_x, t_y, t_z; right
perturbation) row by row, ``cov_0_0,cov_0_1,...,cov_5_5`` (21 values). Written with ``repr`` floats, atomically;
``geoloc smooth --registrations measurements_<loop>.csv --odometry odometry_<loop>.csv`` smooths a loop's output
again without the networks.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from geoloc.geometry import make_T
from geoloc.io.atomic import write_text_atomic
from geoloc.io.text import read_lines
from geoloc.io.tum import R_to_quat_xyzw, quat_xyzw_to_R
from geoloc.types import RelativeMotion

__all__ = ["ODOMETRY_COLUMNS", "write_motions_csv", "read_motions_csv"]

_UPPER = [(i, j) for i in range(6) for j in range(i, 6)]
ODOMETRY_COLUMNS = (
    "t_from_s", "t_to_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", *(f"cov_{i}_{j}" for i, j in _UPPER),
)  # fmt: skip


def write_motions_csv(path: str | os.PathLike, motions: Sequence[RelativeMotion]) -> None:
    """Writes the motions (module docstring), atomically."""
    lines = [",".join(ODOMETRY_COLUMNS)]
    for m in motions:
        q = R_to_quat_xyzw(m.T_a_b[None, :3, :3])[0]
        vals = [m.t_from_s, m.t_to_s, *m.T_a_b[:3, 3], *q, *(m.cov[i, j] for i, j in _UPPER)]
        lines.append(",".join(repr(float(v)) for v in vals))
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_motions_csv(path: str | os.PathLike) -> tuple[RelativeMotion, ...]:
    """Reads motions written by :func:`write_motions_csv`.

    Raises:
        ValueError: a wrong header, a row of the wrong length, a value that is not a number, a quaternion that is
            not of unit length, a covariance that is not positive definite, times out of order; the message names
            the file, the line and the problem.
    """
    lines = read_lines(path)
    if not lines or lines[0].strip() != ",".join(ODOMETRY_COLUMNS):
        raise ValueError(f"{path}: line 1: expected the header {','.join(ODOMETRY_COLUMNS[:4])},... (odometry CSV)")
    out: list[RelativeMotion] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(ODOMETRY_COLUMNS):
            raise ValueError(f"{path}: line {n}: {len(cells)} values, expected {len(ODOMETRY_COLUMNS)}")
        try:
            v = np.array([float(c) for c in cells])
        except ValueError as e:
            raise ValueError(f"{path}: line {n}: not a number ({e})") from e
        q = v[5:9]
        if not np.isfinite(v).all():
            raise ValueError(f"{path}: line {n}: non-finite value")
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise ValueError(f"{path}: line {n}: quaternion qx,qy,qz,qw of norm {np.linalg.norm(q):.6f}, expected 1")
        cov = np.zeros((6, 6))
        for (i, j), c in zip(_UPPER, v[9:], strict=True):
            cov[i, j] = cov[j, i] = c
        if out and v[0] < out[-1].t_from_s:
            raise ValueError(f"{path}: line {n}: t_from_s {v[0]!r} before the previous row's")
        try:
            out.append(RelativeMotion(float(v[0]), float(v[1]), make_T(quat_xyzw_to_R(q[None])[0], v[2:5]), cov))
        except ValueError as e:
            raise ValueError(f"{path}: line {n}: {e}") from e
    return tuple(out)
