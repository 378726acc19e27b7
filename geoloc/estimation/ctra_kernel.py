"""The EKF's compiled kernels (numba; equations: docs/ekf.md): :func:`ctra_pieces` (the CTRA states and Jacobians
of consecutive pieces, behind :func:`geoloc.estimation.ekf.ctra_step`), :func:`propagate` (one epoch's IMU pieces
with the covariance and the transition accumulated in the same loop), :func:`measurement_update` (the gated
Joseph-form update by a planar pose) and :func:`track_up` (the world's up direction seen from the body, carried by
the gyroscope: what removes gravity from the forward acceleration). Python and numpy spent about 0.4 ms a step on
these small products; compiled they take a few microseconds, which is what batch smoothing's gated start (an EKF
run alongside) waits for on long drives.

The products equal numpy's to rounding (tests/test_ekf.py), not bit for bit: their sums run in another order than
BLAS's.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["propagate", "ctra_pieces", "measurement_update", "track_up"]

_N = 6


@numba.njit(cache=True)
def _f123(phi: float) -> tuple[float, float, float, float, float, float]:
    """f1, f2, f3 (real, imaginary), as ekf._f123: the series below |phi| = 1e-2."""
    if abs(phi) < 1e-2:
        p2 = phi * phi
        p4 = p2 * p2
        return (
            1 - p2 / 6 + p4 / 120,
            phi * (0.5 - p2 / 24 + p4 / 720),
            0.5 - p2 / 8 + p4 / 144,
            phi * (1 / 3 - p2 / 30 + p4 / 840),
            1 / 3 - p2 / 10 + p4 / 168,
            phi * (0.25 - p2 / 36 + p4 / 960),
        )
    s, c = math.sin(phi), math.cos(phi)
    p2, p3 = phi * phi, phi * phi * phi
    return (
        s / phi,
        (1 - c) / phi,
        (c + phi * s - 1) / p2,
        (s - phi * c) / p2,
        ((p2 - 2) * s + 2 * phi * c) / p3,
        (2 * phi * s - (p2 - 2) * c - 2) / p3,
    )


@numba.njit(cache=True)
def _ctra(x, w_meas, a_meas, T, bw, ba, F, G) -> None:
    """One piece of length ``T`` with held inputs: the state ``x`` moved in place, its Jacobians ``F = d x' / d x``
    (6, 6) and ``G = d x' / d (w, a)`` (6, 2) written."""
    n = F.shape[0]
    w = w_meas - bw
    a = a_meas - ba
    th, v = x[2], x[3]
    f1r, f1i, f2r, f2i, f3r, f3i = _f123(w * T)
    c, s = math.cos(th), math.sin(th)
    lr = v * T * f1r + a * T * T * f2r
    li = v * T * f1i + a * T * T * f2i
    dx, dy = c * lr - s * li, s * lr + c * li
    dwr = -(v * T * T * f2i + a * T * T * T * f3i)
    dwi = v * T * T * f2r + a * T * T * T * f3r
    dpx_dw, dpy_dw = c * dwr - s * dwi, s * dwr + c * dwi
    dpx_dv, dpy_dv = c * T * f1r - s * T * f1i, s * T * f1r + c * T * f1i
    dpx_da, dpy_da = c * T * T * f2r - s * T * T * f2i, s * T * T * f2r + c * T * T * f2i
    F[:, :] = 0.0
    for i in range(n):
        F[i, i] = 1.0
    F[0, 2], F[1, 2] = -dy, dx
    F[0, 3], F[1, 3] = dpx_dv, dpy_dv
    F[0, 4], F[1, 4] = -dpx_dw, -dpy_dw
    F[0, 5], F[1, 5] = -dpx_da, -dpy_da
    F[2, 4] = -T
    F[3, 5] = -T
    G[:, :] = 0.0
    G[0, 0], G[1, 0], G[2, 0] = dpx_dw, dpy_dw, T
    G[0, 1], G[1, 1], G[3, 1] = dpx_da, dpy_da, T
    x[0] += dx
    x[1] += dy
    x[2] = th + w * T
    x[3] = v + a * T


@numba.njit(cache=True)
def _piece(x, P, Phi, w_meas, a_meas, T, q_w, q_a, q_diag, transition, bw, ba, F, G, FP) -> None:
    """One piece of length ``T`` with held inputs: ``x``, ``P`` (and ``Phi``) updated in place."""
    _ctra(x, w_meas, a_meas, T, bw, ba, F, G)
    n = P.shape[0]  # a run-time bound: constant 6 x 6 x 6 loops unrolled cost seconds of compilation
    # P <- F P F^T + G diag(q_w, q_a) G^T + diag(q_diag) T
    _mul(F, P, FP, False)
    _mul(FP, F, P, True)
    for i in range(n):
        for j in range(n):
            P[i, j] += G[i, 0] * q_w * G[j, 0] + G[i, 1] * q_a * G[j, 1]
        P[i, i] += q_diag[i] * T
    if transition:
        _mul(F, Phi, FP, False)
        Phi[:, :] = FP


@numba.njit(cache=True)
def ctra_pieces(
    x0: np.ndarray, yaw_rate_radps: np.ndarray, accel_mps2: np.ndarray, dt_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CTRA over consecutive pieces with held measured inputs (biases not removed): the states after each
    piece (K, 6) and the Jacobians ``F_k`` (K, 6, 6) and ``G_k`` (K, 6, 2), for ekf.ctra_step."""
    K = len(dt_s)
    states, F, G = np.empty((K, _N)), np.empty((K, _N, _N)), np.empty((K, _N, 2))
    x = x0.copy()
    for k in range(K):
        _ctra(x, yaw_rate_radps[k], accel_mps2[k], dt_s[k], x0[4], x0[5], F[k], G[k])
        states[k] = x
    return states, F, G


@numba.njit(cache=True)
def _mul(A: np.ndarray, B: np.ndarray, out: np.ndarray, b_transposed: bool) -> None:
    """``out = A @ B`` (or ``A @ B.T``) for square matrices, ``out`` not ``A`` or ``B``."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += A[i, m] * (B[j, m] if b_transposed else B[m, j])
            out[i, j] = acc


@numba.njit(cache=True)
def propagate(
    x0: np.ndarray,
    P0: np.ndarray,
    t0_s: float,
    t_s: float,
    t_samples_s: np.ndarray,
    u_samples: np.ndarray,
    u0: np.ndarray,
    t_u0_s: float,
    max_gap_s: float,
    q_input: np.ndarray,
    q_gap: np.ndarray,
    q_diag: np.ndarray,
    transition: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """CTRA from ``t0_s`` to ``t_s`` through the IMU samples between, the covariance along.

    The intervals start at ``t0_s`` and at each sample; each holds its input (``u0`` for the first, sampled at
    ``t_u0_s``; then each sample's) for at most ``max_gap_s`` after the input's time, and is bridged beyond that
    (zero inputs: the biases; gap noise densities). Pieces of zero length are skipped.

    Args:
        x0: the state at ``t0_s``, shape (6,) (ekf.STATE_NAMES).
        P0: its covariance, shape (6, 6).
        t_samples_s: the samples' times, in (t0_s, t_s], shape (n,).
        u_samples: their inputs (body yaw rate, forward acceleration; biases not removed), shape (n, 2).
        u0: the input held from ``t0_s``, shape (2,).
        q_input, q_gap: input noise densities, held and bridged, shape (2,) (divided by each piece's length).
        q_diag: process noise densities of the state, shape (6,) (times each piece's length).
        transition: also accumulate the transition.

    Returns:
        the state at ``t_s`` (6,), its covariance (6, 6), the transition (6, 6) (identity unless
        ``transition``), the number of pieces and the number of gaps that began.
    """
    x = x0.copy()
    P = P0.copy()
    Phi = np.eye(_N)
    bw, ba = x0[4], x0[5]
    F = np.zeros((_N, _N))
    G = np.zeros((_N, 2))
    FP = np.zeros((_N, _N))
    n = len(t_samples_s)
    pieces = gaps = 0
    for i in range(n + 1):
        a = t0_s if i == 0 else t_samples_s[i - 1]
        b = t_s if i == n else t_samples_s[i]
        t_u = t_u0_s if i == 0 else t_samples_s[i - 1]
        w_meas = u0[0] if i == 0 else u_samples[i - 1, 0]
        a_meas = u0[1] if i == 0 else u_samples[i - 1, 1]
        cut = t_u + max_gap_s
        d_hold = max(min(b, cut) - a, 0.0)
        d_gap = max(b - max(a, cut), 0.0)
        if d_gap > 0 and a <= cut:
            gaps += 1
        if d_hold > 0:
            _piece(x, P, Phi, w_meas, a_meas, d_hold, q_input[0] / d_hold, q_input[1] / d_hold, q_diag, transition,
                   bw, ba, F, G, FP)  # fmt: skip
            pieces += 1
        if d_gap > 0:
            _piece(x, P, Phi, bw, ba, d_gap, q_gap[0] / d_gap, q_gap[1] / d_gap, q_diag, transition, bw, ba, F, G,
                   FP)  # fmt: skip
            pieces += 1
    return x, P, Phi, pieces, gaps


@numba.njit(cache=True)
def _inverse_small(S: np.ndarray) -> np.ndarray:
    """The inverse of a 2 x 2 or 3 x 3 matrix (adjugate over determinant; the update's S is positive definite)."""
    out = np.empty_like(S)
    if S.shape[0] == 2:
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        out[0, 0], out[0, 1] = S[1, 1] / det, -S[0, 1] / det
        out[1, 0], out[1, 1] = -S[1, 0] / det, S[0, 0] / det
        return out
    for i in range(3):
        for j in range(3):  # cofactor of S[j, i]
            r0, r1 = (j + 1) % 3, (j + 2) % 3
            c0, c1 = (i + 1) % 3, (i + 2) % 3
            out[i, j] = S[r0, c0] * S[r1, c1] - S[r0, c1] * S[r1, c0]
    det = S[0, 0] * out[0, 0] + S[0, 1] * out[1, 0] + S[0, 2] * out[2, 0]
    return out / det


@numba.njit(cache=True)
def measurement_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, cov_z: np.ndarray, gate_d2: float
) -> tuple[float, bool, np.ndarray, np.ndarray]:
    """The EKF's update by a planar pose or position measurement (``h(x) = x[:d]``), gated, Joseph form.

    Args:
        x: the state, shape (6,) (ekf.STATE_NAMES; x, y, yaw first).
        P: its covariance, shape (6, 6).
        z: the measurement (x_m, y_m[, yaw_rad]) in the world frame, shape (d,), d = 2 or 3.
        cov_z: its covariance, shape (d, d).
        gate_d2: the largest squared Mahalanobis distance accepted (``inf``: no gate).

    Returns:
        (squared Mahalanobis distance of the innovation, accepted, the state and covariance after: new arrays
        when accepted, ``x`` and ``P`` themselves when not). The yaw of the innovation and of the state after is
        wrapped to [-pi, pi).
    """
    d = z.shape[0]
    y = np.empty(d)
    for i in range(d):
        y[i] = z[i] - x[i]
    if d == 3:
        y[2] = (y[2] + math.pi) % (2.0 * math.pi) - math.pi
    S_inv = _inverse_small(P[:d, :d] + cov_z)
    d2 = 0.0
    for i in range(d):
        for j in range(d):
            d2 += y[i] * S_inv[i, j] * y[j]
    if d2 > gate_d2:
        return d2, False, x, P
    K = np.zeros((_N, d))  # P H^T S^-1, H = [I_d 0]
    for i in range(_N):
        for j in range(d):
            for m in range(d):
                K[i, j] += P[i, m] * S_inv[m, j]
    x_new = x.copy()
    for i in range(_N):
        for j in range(d):
            x_new[i] += K[i, j] * y[j]
    x_new[2] = (x_new[2] + math.pi) % (2.0 * math.pi) - math.pi
    IKH = np.eye(_N)
    IKH[:, :d] -= K
    A = np.empty((_N, _N))
    _mul(IKH, P, A, False)
    P_new = np.empty((_N, _N))
    _mul(A, IKH, P_new, True)
    KR = np.zeros((_N, d))
    for i in range(_N):
        for j in range(d):
            for m in range(d):
                KR[i, j] += K[i, m] * cov_z[m, j]
    for i in range(_N):
        for j in range(_N):
            for m in range(d):
                P_new[i, j] += KR[i, m] * K[j, m]
    return d2, True, x_new, P_new


@numba.njit(cache=True)
def track_up(up0_body: np.ndarray, gyro_body_radps: np.ndarray, dt_s: np.ndarray, level_rate_hz: float) -> np.ndarray:
    """The world's up direction in the body frame, ``u = R_world_body^T e_z``, carried through a run of IMU samples
    by the body's angular velocity (``du/dt = -omega x u``, each sample's rate held over its interval: ``u' =
    Exp(-omega dt) u``, Rodrigues' formula), drawn towards the level (the body's own z) at ``level_rate_hz``
    (``u' += level_rate_hz dt (e_z - u)``: a first-order decay of the tilt, which bounds the gyroscope's angle
    random walk), renormalised.

    Args:
        up0_body: ``u`` at the first sample's time, shape (3,).
        gyro_body_radps: angular velocity of the body in the body frame per sample, shape (K, 3).
        dt_s: how long each sample's rate is held, shape (K,).
        level_rate_hz: 1 / the decay's time constant (0: none).

    Returns:
        ``u`` at each sample's time (the first is ``up0``) and after the last interval, shape (K + 1, 3).
    """
    k_n = gyro_body_radps.shape[0]
    out = np.empty((k_n + 1, 3))
    u0, u1, u2 = up0_body[0], up0_body[1], up0_body[2]
    out[0, 0], out[0, 1], out[0, 2] = u0, u1, u2
    for k in range(k_n):
        # rotate u about the axis omega by -|omega| dt
        wx, wy, wz = gyro_body_radps[k, 0], gyro_body_radps[k, 1], gyro_body_radps[k, 2]
        w_norm_radps = math.sqrt(wx * wx + wy * wy + wz * wz)
        th = w_norm_radps * dt_s[k]
        if th > 1e-12:
            ax, ay, az = wx / w_norm_radps, wy / w_norm_radps, wz / w_norm_radps
            c, s = math.cos(th), -math.sin(th)
            dot = ax * u0 + ay * u1 + az * u2
            cx, cy, cz = ay * u2 - az * u1, az * u0 - ax * u2, ax * u1 - ay * u0
            u0, u1, u2 = (
                u0 * c + cx * s + ax * dot * (1 - c),
                u1 * c + cy * s + ay * dot * (1 - c),
                u2 * c + cz * s + az * dot * (1 - c),
            )
        if th > 1e-12 or level_rate_hz > 0.0:
            f = min(level_rate_hz * dt_s[k], 1.0)
            u0, u1, u2 = u0 - f * u0, u1 - f * u1, u2 + f * (1.0 - u2)
            norm = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
        out[k + 1, 0], out[k + 1, 1], out[k + 1, 2] = u0, u1, u2
    return out
