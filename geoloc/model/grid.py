"""Top-down ground grids (paper III-B, feature projection): lidar points with features, turned by each rotation
hypothesis, projected along z onto a grid of ``q`` metres per pixel; features of points in one cell are
max-pooled, then normalised to unit length.

Grid frame: as the aerial crop's (:mod:`geoloc.model.matching`): G x G cells, the body origin at the centre
``((G-1)/2, (G-1)/2)``, x forward = -v (up), y left = -u. A point ``(x, y)`` of the body frame, turned by
``theta`` counter-clockwise to ``(x', y')``, falls in cell ``u = round(cu - y'/q)``, ``v = round(cv - x'/q)``.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["splat_rotations", "grid_cells"]


def grid_cells(xy_body_m: torch.Tensor, rotations_rad: torch.Tensor, grid_px: int, mpp: float) -> torch.Tensor:
    """Cell index ``v * G + u`` of every point under every rotation; -1 outside the grid.

    Args:
        xy_body_m: shape (N, 2), points in the body frame (x forward, y left), metres.
        rotations_rad: shape (R,).
        grid_px: G.
        mpp: q.

    Returns:
        shape (R, N) int64.
    """
    c, s = torch.cos(rotations_rad)[:, None], torch.sin(rotations_rad)[:, None]
    x, y = xy_body_m[:, 0][None], xy_body_m[:, 1][None]
    xr = c * x - s * y
    yr = s * x + c * y
    centre = (grid_px - 1) / 2.0
    u = torch.floor(centre - yr / mpp + 0.5).long()
    v = torch.floor(centre - xr / mpp + 0.5).long()
    inside = (u >= 0) & (u < grid_px) & (v >= 0) & (v < grid_px)
    return torch.where(inside, v * grid_px + u, torch.full_like(u, -1))


def splat_rotations(
    xy_body_m: torch.Tensor,
    features: torch.Tensor,
    rotations_deg: np.ndarray,
    grid_px: int,
    mpp: float,
    normalize: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ground grids ``M_G`` of all rotation hypotheses.

    Args:
        xy_body_m: shape (N, 2), the points' x, y in the body frame (or any frame the grid is to be drawn in).
        features: shape (N, c), the points' lifted features.
        rotations_deg: shape (R,), counter-clockwise.
        grid_px: G.
        mpp: q.
        normalize: make each cell's feature a unit vector (the learned features; False for raw values).

    Returns:
        grid: shape (R, c, G, G), unit vectors (or the max-pooled values) in valid cells, zero elsewhere
            (differentiable in ``features``);
        valid: shape (R, G, G) bool, cells that hold at least one point.
    """
    N, c = features.shape
    R = len(rotations_deg)
    rot = torch.as_tensor(np.deg2rad(np.asarray(rotations_deg, np.float64)), dtype=xy_body_m.dtype).to(xy_body_m.device)
    cells = grid_cells(xy_body_m, rot, grid_px, mpp)  # (R, N)
    n_cells = grid_px * grid_px
    keep = cells >= 0
    flat = (cells + torch.arange(R, device=cells.device)[:, None] * n_cells)[keep]  # (K,) over all rotations
    src = features[None].expand(R, N, c)[keep]  # (K, c)
    out = torch.zeros(R * n_cells, c, dtype=features.dtype, device=features.device)
    out = out.scatter_reduce(0, flat[:, None].expand(-1, c), src, "amax", include_self=False)
    valid = torch.zeros(R * n_cells, dtype=torch.bool, device=features.device)
    valid[flat] = True
    out = out * valid[:, None]
    if normalize:
        out = torch.nn.functional.normalize(out, dim=1, eps=1e-6)
    grid = out.view(R, grid_px, grid_px, c).permute(0, 3, 1, 2)
    return grid, valid.view(R, grid_px, grid_px)
