"""Uniform B-splines (values, derivatives and exact integrals), the smoothing kernels and the arc-length resampling
that the motion is built from."""

from __future__ import annotations

import math

import numpy as np

from geoloc.sim.town import polyline_lengths_m


class _UniformBSpline:
    """Uniform B-spline ``f(x)`` of degree ``p`` over [x0, x0 + (K - p) h] with control points of shape (K, D).

    Control point ``k`` weighs the cardinal B-spline ``N_p((x - x0) / h + p - k)``, with
    ``N_p(y) = 1/p! sum_j (-1)^j C(p+1, j) (y - j)_+^p``; derivatives and the integral follow term by term.
    """

    def __init__(self, ctrl: np.ndarray, x0: float, h: float, degree: int = 3):
        self.ctrl = np.asarray(ctrl, np.float64)
        if self.ctrl.ndim == 1:
            self.ctrl = self.ctrl[:, None]
        self.p = int(degree)
        if len(self.ctrl) < self.p + 1:
            raise ValueError(f"a degree-{self.p} B-spline needs at least {self.p + 1} control points")
        self.x0, self.h = float(x0), float(h)
        self.n_seg = len(self.ctrl) - self.p
        j = np.arange(self.p + 2)
        self._coef = (-1.0) ** j * np.array([math.comb(self.p + 1, int(i)) for i in j])
        # 1 - Phi(p - k) for the control points whose support starts before x0 (Phi: integral of N_p)
        k = np.arange(len(self.ctrl))
        self._before = self._cardinal(np.maximum(self.p - k, 0).astype(np.float64)[:, None], -1)[:, 0]
        full = self.ctrl * (1.0 - self._before)[:, None]
        self._cum_full = np.vstack([np.zeros((1, self.ctrl.shape[1])), np.cumsum(full, axis=0)])

    @property
    def x_end(self) -> float:
        return self.x0 + self.n_seg * self.h

    def _cardinal(self, y: np.ndarray, order: int) -> np.ndarray:
        """``d^order N_p / dy^order`` at ``y`` (order -1: the integral from -inf)."""
        e = self.p - order
        out = np.zeros_like(y)
        for j, c in enumerate(self._coef):
            out += c * np.maximum(y - j, 0.0) ** e
        return out / math.factorial(e)

    def _locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = (np.asarray(x, np.float64) - self.x0) / self.h
        i = np.clip(np.floor(r).astype(np.int64), 0, self.n_seg - 1)
        return i, r - i

    def eval(self, x: np.ndarray, order: int = 0) -> np.ndarray:
        """Value (order 0) or derivative of order 1..p at ``x``, shape (len(x), D)."""
        if not 0 <= order <= self.p:
            raise ValueError(f"derivative order {order} not supported by a degree-{self.p} spline")
        i, u = self._locate(x)
        m = np.arange(self.p + 1)
        w = self._cardinal(u[:, None] + self.p - m[None, :], order)  # (n, p+1)
        out = np.einsum("nm,nmd->nd", w, self.ctrl[i[:, None] + m[None, :]])
        return out / self.h**order

    def integral(self, x: np.ndarray) -> np.ndarray:
        """``int_{x0}^{x} f``, exact, shape (len(x), D)."""
        i, u = self._locate(x)
        m = np.arange(self.p + 1)
        idx = i[:, None] + m[None, :]
        w = self._cardinal(u[:, None] + self.p - m[None, :], -1) - self._before[idx]
        return self.h * (self._cum_full[i] + np.einsum("nm,nmd->nd", w, self.ctrl[idx]))


def _padded_ctrl(points: np.ndarray, n_pad: int) -> np.ndarray:
    """Control points extended by linear extrapolation (an odd-degree spline then starts and ends on the ends)."""
    k = np.arange(n_pad, 0, -1)[:, None]
    d0, d1 = points[1] - points[0], points[-1] - points[-2]
    return np.vstack([points[0] - k * d0, points, points[-1] + k[::-1] * d1])


def _gaussian_kernel(sigma_samples: float) -> np.ndarray:
    if sigma_samples <= 0:
        return np.ones(1)
    r = int(math.ceil(3 * sigma_samples))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_samples) ** 2)
    return k / k.sum()


def _hann_kernel(half_width_samples: float) -> np.ndarray:
    r = int(math.ceil(half_width_samples))
    if r <= 0:
        return np.ones(1)
    k = 0.5 + 0.5 * np.cos(np.pi * np.arange(-r, r + 1) / (r + 1))
    return k / k.sum()


def _convolve_valid(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``np.convolve(x, k, mode="valid")`` along axis 0, summed tap by tap in a fixed order.

    np.convolve sums through BLAS's ``ddot``, whose summation order depends on the CPU's kernel; this gives the
    same bits on every CPU (docs/CONVENTIONS.md, "Reproducible across machines").
    """
    n = len(x) - len(k) + 1
    out = np.zeros((n,) + x.shape[1:])
    for j, kj in enumerate(k[::-1]):
        out += kj * x[j : j + n]
    return out


def _smooth_odd(x: np.ndarray, sigma_samples: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with point reflection at the ends (keeps end points and end slopes)."""
    k = _gaussian_kernel(sigma_samples)
    r = len(k) // 2
    if r == 0 or len(x) < 2:
        return x.copy()
    r = min(r, len(x) - 1)
    k = _gaussian_kernel(min(sigma_samples, r / 3))
    r = len(k) // 2
    pre = 2 * x[0] - x[r:0:-1]
    post = 2 * x[-1] - x[-2 : -r - 2 : -1]
    xp = np.concatenate([pre, x, post])
    return _convolve_valid(xp, k)


def _resample_polyline(path_xy_m: np.ndarray, ds_m: float) -> tuple[np.ndarray, float]:
    """Points at equal arc-length spacing (about ``ds_m``) and that spacing."""
    seg = np.linalg.norm(np.diff(path_xy_m, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    p = path_xy_m[keep]
    s = polyline_lengths_m(p)
    n = max(int(math.ceil(s[-1] / ds_m)), 3)
    s_new = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(s_new, s, p[:, 0]), np.interp(s_new, s, p[:, 1])], axis=1), float(s[-1] / n)
