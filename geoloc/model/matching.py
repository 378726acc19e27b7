"""Feature map alignment (paper III-C): the similarity S of every pixel-spaced translation and every rotation
hypothesis at once, by FFT cross-correlation.

Frames and pixels. The aerial feature map ``M_A`` (shape (c, A_h, A_w)) is the aerial crop's, taken at the prior
pose with its heading up (``geoloc.aerial.crop``): crop pixel ``(u, v)``, centre ``((A_w-1)/2, (A_h-1)/2)``;
the crop's body-like frame has x forward = -v and y left = -u, ``q`` metres per pixel. The ground grid ``M_G``
(shape (R, c, G, G), one grid per rotation hypothesis, :mod:`geoloc.model.grid`) has the body origin at its
centre ``((G-1)/2, (G-1)/2)`` and the same axes. Hypothesis ``(r, dv, du)`` puts the ground grid's centre on
aerial pixel ``(cu_A + du, cv_A + dv)``; its score is

    S(r, dv, du) = sum_{x in X} <M_A(x + off + (dv, du)), M_G[r](x)> / |X|,   off = ((A_h - G) / 2, (A_w - G) / 2),

over the cells X valid in both maps (features are unit vectors, so each term is a cosine similarity). The pose
of hypothesis ``(r, dv, du)`` in the crop frame is ``forward = -dv q``, ``left = -du q``, ``yaw = rotation[r]``
(:func:`hypothesis_poses`); :func:`crop_to_world` turns it into the world frame.

The correlation is circular over an FFT size ``N >= (A + G) / 2 + D`` per axis (:func:`fft_size`), which makes
every shift ``|d| <= D`` exact: nothing wraps around into real content.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from geoloc.geometry import rot_z, wrap_angle_rad

__all__ = [
    "paper_rotations_deg",
    "fft_size",
    "ScoreVolume",
    "correlate",
    "correlate_direct",
    "hypothesis_poses",
    "crop_to_world",
]


def paper_rotations_deg(n: int = 21, max_deg: float = 8.0, power: float = 1.5) -> np.ndarray:
    """The rotation hypotheses: ``n`` angles from ``-max_deg`` to ``+max_deg``, denser near 0.

    The paper (IV-B) uses 21 from -8 to +8 degrees "with the sampling density increasing for values closer to 0"
    without a formula; geoloc spaces them as ``max_deg * sign(x) * |x|^power`` over evenly spaced ``x`` in [-1, 1]
    (power 1.5: 0.25 deg apart at 0, 1.2 deg at the ends).

    Returns:
        shape (n,) float64 degrees, increasing; contains 0 when n is odd.
    """
    if n < 1:
        raise ValueError(f"rotation count {n}: must be >= 1")
    if n == 1:
        return np.zeros(1)
    x = np.linspace(-1.0, 1.0, n)
    return max_deg * np.sign(x) * np.abs(x) ** power


def fft_size(aerial_px: int, grid_px: int, search_px: int) -> int:
    """The smallest FFT-friendly size (2^a 3^b 5^c) >= (aerial + grid) / 2 + search: shifts up to ``search_px``
    are exact."""
    need = math.ceil((aerial_px + grid_px) / 2 + search_px)
    n = need
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


@dataclass(frozen=True, eq=False)
class ScoreVolume:
    """Scores of a set of pose hypotheses relative to an aerial crop.

    Attributes:
        scores: shape (B, R, 2D+1, 2D+1) float: S in [-1, 1]; -1 where ``valid`` is False.
        overlap: shape (B, R, 2D+1, 2D+1) float: share of the valid ground cells that fall on valid aerial
            pixels.
        valid: shape (B, R, 2D+1, 2D+1) bool: overlap >= alpha (and at least one cell).
        rotations_deg: shape (R,) float64: the rotation of each hypothesis, degrees (counter-clockwise).
        mpp: metres per pixel of both maps.
        search_px: D: shifts ``-D..D`` pixels along v (rows) and u (columns).
    """

    scores: torch.Tensor
    overlap: torch.Tensor
    valid: torch.Tensor
    rotations_deg: np.ndarray
    mpp: float
    search_px: int


def correlate(
    aerial: torch.Tensor,
    aerial_valid: torch.Tensor,
    grid: torch.Tensor,
    grid_valid: torch.Tensor,
    rotations_deg: np.ndarray,
    mpp: float,
    search_px: int,
    alpha: float,
) -> ScoreVolume:
    """S for every rotation and every shift within ``search_px``, by FFT.

    Args:
        aerial: M_A, shape (B, c, A_h, A_w); unit feature vectors where valid (zero elsewhere is not required).
        aerial_valid: shape (B, A_h, A_w) bool.
        grid: M_G, shape (B, R, c, G, G); unit feature vectors in valid cells.
        grid_valid: shape (B, R, G, G) bool.
        rotations_deg: shape (R,), the rotation of each grid.
        mpp: metres per pixel.
        search_px: D.
        alpha: hypotheses with an overlap share below alpha are invalid (paper: 0.3 training, 0.6 inference).

    Returns:
        The score volume; differentiable in ``aerial`` and ``grid``.
    """
    B, c, Ah, Aw = aerial.shape
    R, G = grid.shape[1], grid.shape[-1]
    if grid.shape != (B, R, c, G, G) or grid_valid.shape != (B, R, G, G) or aerial_valid.shape != (B, Ah, Aw):
        raise ValueError(
            f"correlate: shapes aerial {tuple(aerial.shape)}, aerial_valid {tuple(aerial_valid.shape)}, grid "
            f"{tuple(grid.shape)}, grid_valid {tuple(grid_valid.shape)} do not fit (B, c, A, A), (B, A, A), "
            "(B, R, c, G, G), (B, R, G, G)"
        )
    if (Ah - G) % 2 or (Aw - G) % 2:
        raise ValueError(f"correlate: aerial size {Ah}x{Aw} and grid size {G} must differ by an even number")
    D = int(search_px)
    Nh, Nw = fft_size(Ah, G, D), fft_size(Aw, G, D)
    off_v, off_u = (Ah - G) // 2, (Aw - G) // 2
    va = aerial_valid.to(aerial.dtype)
    vg = grid_valid.to(grid.dtype)
    a = aerial * va[:, None]
    g = grid * vg[:, :, None]

    fa = torch.fft.rfft2(a, s=(Nh, Nw))  # (B, c, Nh, Nw/2+1)
    fg = torch.fft.rfft2(g, s=(Nh, Nw))  # (B, R, c, Nh, Nw/2+1)
    # cross-correlation: sum over channels of FFT(a) * conj(FFT(g)), one inverse FFT per rotation
    # sum_c FFT(a) conj(FFT(g)) = conj(sum_c conj(FFT(a)) FFT(g)): conjugating the small aerial term is cheaper
    num = torch.fft.irfft2((fa.conj()[:, None] * fg).sum(dim=2).conj(), s=(Nh, Nw))
    iv = (torch.arange(-D, D + 1, device=aerial.device) + off_v) % Nh
    iu = (torch.arange(-D, D + 1, device=aerial.device) + off_u) % Nw
    num = num[:, :, iv][:, :, :, iu]
    if off_v >= D and off_u >= D and bool(aerial_valid.all()):
        # every shifted grid cell falls on a valid aerial pixel: the count is the grid's own, no FFT needed
        cnt = vg.sum(dim=(-1, -2))[:, :, None, None].expand_as(num)
    else:
        fva = torch.fft.rfft2(va, s=(Nh, Nw))
        fvg = torch.fft.rfft2(vg, s=(Nh, Nw))
        cnt = torch.fft.irfft2(fva[:, None] * fvg.conj(), s=(Nh, Nw))
        cnt = cnt[:, :, iv][:, :, :, iu].round()  # exact integers up to FFT round-off
    return _volume(num, cnt, vg, rotations_deg, mpp, D, alpha)


def _volume(num, cnt, grid_valid, rotations_deg, mpp, search_px, alpha) -> ScoreVolume:
    """Scores, overlap shares and validity from the correlation sums (B, R, 2D+1, 2D+1) and the count of cells."""
    n_ground = grid_valid.sum(dim=(-1, -2))[:, :, None, None]
    overlap = cnt / n_ground.clamp(min=1.0)
    valid = (overlap >= alpha) & (cnt > 0)
    scores = torch.where(valid, num / cnt.clamp(min=1.0), torch.full_like(num, -1.0)).clamp(-1.0, 1.0)
    return ScoreVolume(scores, overlap, valid, np.asarray(rotations_deg, np.float64), float(mpp), int(search_px))


def correlate_direct(
    aerial: torch.Tensor,
    aerial_valid: torch.Tensor,
    grid: torch.Tensor,
    grid_valid: torch.Tensor,
    rotations_deg: np.ndarray,
    mpp: float,
    search_px: int,
    alpha: float,
) -> ScoreVolume:
    """The same as :func:`correlate` by explicit shifting and summing (for tests and the speed benchmark)."""
    B, c, Ah, Aw = aerial.shape
    R, G = grid.shape[1], grid.shape[-1]
    D = int(search_px)
    off_v, off_u = (Ah - G) // 2, (Aw - G) // 2
    pad = D + max(G, Ah, Aw)
    va = aerial_valid.to(aerial.dtype)
    a = torch.nn.functional.pad(aerial * va[:, None], (pad, pad, pad, pad))
    vap = torch.nn.functional.pad(va, (pad, pad, pad, pad))
    vg = grid_valid.to(grid.dtype)
    g = grid * vg[:, :, None]
    S = 2 * D + 1
    num = torch.zeros(B, R, S, S, dtype=aerial.dtype)
    cnt = torch.zeros(B, R, S, S, dtype=aerial.dtype)
    for i, dv in enumerate(range(-D, D + 1)):
        for j, du in enumerate(range(-D, D + 1)):
            v0, u0 = pad + off_v + dv, pad + off_u + du
            win = a[:, :, v0 : v0 + G, u0 : u0 + G]  # (B, c, G, G)
            wv = vap[:, v0 : v0 + G, u0 : u0 + G]
            num[:, :, i, j] = torch.einsum("bchw,brchw->br", win, g)
            cnt[:, :, i, j] = torch.einsum("bhw,brhw->br", wv, vg)
    return _volume(num, cnt, vg, rotations_deg, mpp, D, alpha)


def hypothesis_poses(rotations_deg: np.ndarray, search_px: int, mpp: float) -> np.ndarray:
    """The pose of every hypothesis in the crop frame (x forward = up in the crop, y left).

    Returns:
        shape (R, 2D+1, 2D+1, 3) float64 (read-only, cached): (forward_m, left_m, yaw_rad) for index
        (r, dv + D, du + D).
    """
    return _hypothesis_poses(tuple(float(r) for r in np.asarray(rotations_deg).ravel()), int(search_px), float(mpp))


@functools.lru_cache(maxsize=8)
def _hypothesis_poses(rotations_deg: tuple[float, ...], search_px: int, mpp: float) -> np.ndarray:
    D = int(search_px)
    d = np.arange(-D, D + 1, dtype=np.float64)
    R = len(rotations_deg)
    out = np.empty((R, 2 * D + 1, 2 * D + 1, 3))
    out[..., 0] = -d[None, :, None] * mpp
    out[..., 1] = -d[None, None, :] * mpp
    out[..., 2] = np.deg2rad(np.asarray(rotations_deg, np.float64))[:, None, None]
    out.setflags(write=False)
    return out


def grid_resolution_var(rotations_deg: np.ndarray, mpp: float) -> np.ndarray:
    """Variances of a uniform draw within one hypothesis cell (what the grid cannot resolve): (forward_m^2,
    left_m^2, yaw_rad^2), shape (3,); the yaw spacing is the finest of the rotation set."""
    rot = np.deg2rad(np.asarray(rotations_deg, np.float64))
    rot_step = float(np.min(np.diff(rot))) if len(rot) > 1 else math.radians(1.0)
    return np.array([mpp**2 / 12.0, mpp**2 / 12.0, rot_step**2 / 12.0])


def crop_to_world(prior_xy_yaw: np.ndarray, pose_crop: np.ndarray) -> np.ndarray:
    """Poses of the crop frame (forward_m, left_m, yaw_rad), shape (..., 3), to the world frame (x_m, y_m, yaw_rad),
    for a crop taken at ``prior_xy_yaw`` = (x_m, y_m, yaw_rad) with the prior heading up.

    Yaw is wrapped to [-pi, pi)."""
    x0, y0, psi = (float(v) for v in prior_xy_yaw)
    p = np.asarray(pose_crop, np.float64)
    R = rot_z(psi)[:2, :2]
    out = np.empty_like(p)
    out[..., :2] = p[..., :2] @ R.T + (x0, y0)
    out[..., 2] = wrap_angle_rad(psi + p[..., 2])
    return out
