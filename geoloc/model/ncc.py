"""The non-learned baseline: normalised cross-correlation (NCC) of the lidar-lifted image intensity against the
aerial image's intensity, through the same hypotheses as the learned model (the low-level registration of the
related work, e.g. lidar-lifted colours or lidar intensity against orthophotos).

For each hypothesis, over the cells valid in both maps (n cells), with aerial grey values a and ground grey
values g:

    NCC = (sum a g - sum a sum g / n) / sqrt((sum a^2 - (sum a)^2 / n) (sum g^2 - (sum g)^2 / n))

Every sum is one FFT cross-correlation (of a, a^2 or the aerial mask against g, g^2 or the ground mask).
"""

from __future__ import annotations

import numpy as np
import torch

from geoloc.model.config import ModelConfig
from geoloc.model.grid import splat_rotations
from geoloc.model.lifting import lift_features
from geoloc.model.matching import ScoreVolume, fft_size

__all__ = ["ncc_volume", "ncc_scores", "grey"]

_LUMA = torch.tensor([0.299, 0.587, 0.114])


def grey(image: torch.Tensor) -> torch.Tensor:
    """Luma of RGB images, (..., 3, H, W) -> (..., 1, H, W)."""
    return (image * _LUMA.to(image.device).view(3, 1, 1)).sum(dim=-3, keepdim=True)


def ncc_volume(
    aerial: torch.Tensor,
    aerial_valid: torch.Tensor,
    ground: list[dict],
    rotations_deg: np.ndarray,
    cfg: ModelConfig,
    search_px: int,
    alpha: float,
    source: str = "colour",
) -> ScoreVolume:
    """NCC scores of all hypotheses, with the layout and validity rules of :func:`geoloc.model.matching.correlate`.

    Args:
        aerial: (B, 3, A, A) RGB in [0, 1]; aerial_valid: (B, A, A) bool.
        ground: B dicts of :func:`geoloc.model.registration.ground_batch`.
        rotations_deg: (R,).
        cfg: grid size and mpp.
        search_px: D.
        alpha: minimum overlap share.
        source: ``colour`` (grey value of the lifted images) or ``intensity`` (lidar intensity).
    """
    points = []
    for g in ground:
        xy, vals = [], []
        for f in [g, *g.get("past", ())]:
            if source == "intensity":
                vals.append(f["intensity"][:, None])
            else:
                vals.append(lift_features([grey(im) for im in f["images"]], f["grid_uv"], f["seen"]))  # (N, 1)
            xy.append(f["xy"])
        points.append((torch.cat(xy), torch.cat(vals)))
    return ncc_scores(aerial, aerial_valid, points, rotations_deg, cfg, search_px, alpha)


def ncc_scores(
    aerial: torch.Tensor,
    aerial_valid: torch.Tensor,
    points: list[tuple[torch.Tensor, torch.Tensor]],
    rotations_deg: np.ndarray,
    cfg: ModelConfig,
    search_px: int,
    alpha: float,
) -> ScoreVolume:
    """NCC scores of lifted ground values: per sample the points' (N, 2) grid-frame positions and (N, 1) values."""
    B, _, A, _ = aerial.shape
    G = cfg.grid_size_px
    D = int(search_px)
    N = fft_size(A, G, D)
    off = (A - G) // 2
    va = aerial_valid.to(aerial.dtype)
    a = grey(aerial)[:, 0] * va
    grids, masks = [], []
    for xy, vals in points:
        grid, valid = splat_rotations(xy, vals, rotations_deg, G, cfg.mpp, normalize=False)
        grids.append(grid[:, 0])
        masks.append(valid)
    gg = torch.stack(grids)  # (B, R, G, G)
    mg = torch.stack(masks).to(aerial.dtype)
    gg = gg * mg

    def f(x):
        return torch.fft.rfft2(x, s=(N, N))

    def corr(fa, fg):
        return torch.fft.irfft2(fa[:, None] * fg.conj(), s=(N, N))

    fa, faa, fva = f(a), f(a * a), f(va)
    fg, fgg, fmg = f(gg), f(gg * gg), f(mg)
    sums = [corr(fa, fg), corr(fa, fmg), corr(faa, fmg), corr(fva, fg), corr(fva, fgg), corr(fva, fmg)]
    idx = (torch.arange(-D, D + 1, device=aerial.device) + off) % N
    s_ag, s_a, s_aa, s_g, s_gg, n = (x[:, :, idx][:, :, :, idx] for x in sums)
    n = n.round()
    n_ground = mg.sum(dim=(-1, -2))[:, :, None, None]
    overlap = n / n_ground.clamp(min=1.0)
    nn_ = n.clamp(min=1.0)
    cov = s_ag - s_a * s_g / nn_
    var = (s_aa - s_a * s_a / nn_).clamp(min=0) * (s_gg - s_g * s_g / nn_).clamp(min=0)
    valid = (overlap >= alpha) & (n > 2) & (var > 1e-12)
    scores = torch.where(valid, cov / var.clamp(min=1e-12).sqrt(), torch.full_like(cov, -1.0)).clamp(-1.0, 1.0)
    return ScoreVolume(scores, overlap, valid, np.asarray(rotations_deg, np.float64), cfg.mpp, D)
