"""Top-down ground grids (paper III-B, feature projection): lidar points with features, turned by each rotation
hypothesis, projected along z onto a grid of ``q`` metres per pixel; features of points in one cell are
max-pooled, then normalised to unit length.

Grid frame: as the aerial crop's (:mod:`geoloc.model.matching`): G x G cells, the body origin at the centre
``((G-1)/2, (G-1)/2)``, x forward = -v (up), y left = -u. A point ``(x, y)`` of the body frame, turned by
``theta`` counter-clockwise to ``(x', y')``, falls in cell ``u = round(cu - y'/q)``, ``v = round(cv - x'/q)``.
"""

from __future__ import annotations

import numba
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
    rotations_rad = rotations_rad.double()
    c, s = torch.cos(rotations_rad)[:, None], torch.sin(rotations_rad)[:, None]
    x, y = xy_body_m[:, 0].double()[None], xy_body_m[:, 1].double()[None]  # float64, as the numba kernel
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
    rot64 = np.deg2rad(np.asarray(rotations_deg, np.float64))
    if features.device.type == "cpu" and not (torch.is_grad_enabled() and features.requires_grad):
        # inference: one compiled loop (15x faster than the scatter below; the same cells and maxima, tested)
        grid_np = np.zeros((R, grid_px, grid_px, c), np.float32)  # channels last: one cache line per point
        valid_np = np.zeros((R, grid_px, grid_px), np.bool_)
        _splat_max(xy_body_m.double().cpu().numpy(), features.float().cpu().numpy(), np.cos(rot64), np.sin(rot64),
                   float(mpp), bool(normalize), grid_np, valid_np)  # fmt: skip
        grid = torch.from_numpy(grid_np).permute(0, 3, 1, 2).contiguous()
        return grid.to(features.dtype), torch.from_numpy(valid_np)
    rot = torch.as_tensor(rot64, device=xy_body_m.device)
    cells = grid_cells(xy_body_m, rot, grid_px, mpp)  # (R, N)
    n_cells = grid_px * grid_px
    trash = R * n_cells  # points outside the grid go to one extra cell, dropped at the end (no boolean indexing)
    flat = torch.where(cells >= 0, cells + torch.arange(R, device=cells.device)[:, None] * n_cells, trash)
    out = torch.full((trash + 1, c), -torch.inf, dtype=features.dtype, device=features.device)
    out = out.scatter_reduce(0, flat.reshape(-1, 1).expand(-1, c), features.repeat(R, 1), "amax", include_self=True)
    out = out[:trash]
    valid = out[:, 0] > -torch.inf
    out = out.masked_fill(~valid[:, None], 0.0)
    if normalize:
        out = out / out.norm(dim=1, keepdim=True).clamp(min=1e-6)
    grid = out.view(R, grid_px, grid_px, c).permute(0, 3, 1, 2)
    return grid, valid.view(R, grid_px, grid_px)


@numba.njit(cache=True)
def _splat_max(xy, feats, cos_r, sin_r, mpp, normalize, grid, valid):  # pragma: no cover (compiled)
    R, G, c = grid.shape[0], grid.shape[1], grid.shape[3]
    centre = (G - 1) / 2.0
    for r in range(R):
        for n in range(xy.shape[0]):
            xr = cos_r[r] * xy[n, 0] - sin_r[r] * xy[n, 1]
            yr = sin_r[r] * xy[n, 0] + cos_r[r] * xy[n, 1]
            u = int(np.floor(centre - yr / mpp + 0.5))
            v = int(np.floor(centre - xr / mpp + 0.5))
            if u < 0 or u >= G or v < 0 or v >= G:
                continue
            if not valid[r, v, u]:
                valid[r, v, u] = True
                for k in range(c):
                    grid[r, v, u, k] = feats[n, k]
            else:
                for k in range(c):
                    if feats[n, k] > grid[r, v, u, k]:
                        grid[r, v, u, k] = feats[n, k]
        if normalize:
            for v in range(G):
                for u in range(G):
                    if valid[r, v, u]:
                        s = 0.0
                        for k in range(c):
                            s += grid[r, v, u, k] * grid[r, v, u, k]
                        s = max(np.sqrt(s), 1e-6)
                        for k in range(c):
                            grid[r, v, u, k] /= s
