"""TUM trajectory files (what evo reads): one pose per line, ``timestamp tx ty tz qx qy qz qw``.

Timestamps in seconds, translation in metres (``T_world_body``), the rotation as a unit quaternion (Hamilton,
scalar last, ``qw >= 0``). Lines starting with ``#`` are comments. Files are written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from geoloc.io.atomic import write_text_atomic
from geoloc.io.text import read_text
from geoloc.types import PoseSeries

__all__ = ["write_tum", "read_tum", "R_to_quat_xyzw", "quat_xyzw_to_R"]


def R_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotations, shape (N, 3, 3), to unit quaternions (qx, qy, qz, qw) with qw >= 0, shape (N, 4)."""
    R = np.asarray(R, np.float64).reshape(-1, 3, 3)
    # Shepperd's method: pick the largest of the four candidates for numerical stability
    tr = np.trace(R, axis1=1, axis2=2)
    cand = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((len(R), 4))
    for i in range(len(R)):
        m = R[i]
        if k[i] == 0:
            s = 2.0 * np.sqrt(1.0 + tr[i])
            q[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif k[i] == 1:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif k[i] == 2:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def quat_xyzw_to_R(q: np.ndarray) -> np.ndarray:
    """Quaternions (qx, qy, qz, qw), shape (N, 4) (normalised here), to rotations, shape (N, 3, 3)."""
    q = np.asarray(q, np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def write_tum(path: str | os.PathLike, t_s: np.ndarray, T_world_body: np.ndarray, comment: str = "") -> Path:
    """Writes poses as a TUM trajectory, atomically.

    Args:
        path: output file.
        t_s: times, shape (N,).
        T_world_body: poses, shape (N, 4, 4).
        comment: optional first line (written after ``# ``).

    Returns:
        The path written.
    """
    t = np.asarray(t_s, np.float64).reshape(-1)
    T = np.asarray(T_world_body, np.float64)
    if T.shape != (len(t), 4, 4):
        raise ValueError(f"write_tum({path}): T_world_body has shape {T.shape}, expected ({len(t)}, 4, 4)")
    q = R_to_quat_xyzw(T[:, :3, :3]) if len(t) else np.zeros((0, 4))
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    lines += [
        f"{t[i]:.9f} {T[i, 0, 3]:.6f} {T[i, 1, 3]:.6f} {T[i, 2, 3]:.6f} "
        f"{q[i, 0]:.9f} {q[i, 1]:.9f} {q[i, 2]:.9f} {q[i, 3]:.9f}"
        for i in range(len(t))
    ]
    path = Path(path)
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def read_tum(path: str | os.PathLike) -> PoseSeries:
    """Reads a TUM trajectory.

    Raises:
        FileNotFoundError: when the file is missing.
        ValueError: naming the file and line for a malformed line or timestamps that do not increase.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: TUM trajectory not found")
    t, rows = [], []
    for n, line in enumerate(read_text(path, "TUM trajectory").splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise ValueError(f"{path}:{n}: expected 8 values (timestamp tx ty tz qx qy qz qw), got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError as e:
            raise ValueError(f"{path}:{n}: not a number: {e}") from None
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"{path}:{n}: non-finite value")
        if np.linalg.norm(vals[4:]) < 1e-9:
            raise ValueError(f"{path}:{n}: zero quaternion")
        if t and vals[0] <= t[-1]:
            raise ValueError(f"{path}:{n}: timestamp {vals[0]} does not increase (previous {t[-1]})")
        t.append(vals[0])
        rows.append(vals[1:])
    a = np.array(rows, np.float64).reshape(-1, 7)
    T = np.zeros((len(t), 4, 4))
    T[:, :3, :3] = quat_xyzw_to_R(a[:, 3:]) if len(t) else np.zeros((0, 3, 3))
    T[:, :3, 3] = a[:, :3]
    T[:, 3, 3] = 1.0
    return PoseSeries(np.array(t), T)
