"""The soft triplet loss with soft online hard example mining (paper III-D, equations (5) to (7)).

With the distance ``d_h = -S_h`` of hypothesis h, the positive ``h_p`` and the negatives ``h_n``:

    Delta(h_n) = d_{h_p} + m - d_{h_n}
    l_soft(h_n) = delta * ln(1 + exp(Delta(h_n) / delta))
    L_soft = sum_n l_soft(h_n) / sum_n sigmoid(Delta(h_n) / delta)

The denominator, the soft count of hard negatives (``d l_soft / d Delta``), is treated as a constant: the
gradient flows through the numerator only, as the paper says. When every negative is easy, L_soft tends to
delta (not 0) and the positive keeps a unit gradient: soft OHEM renormalises by the soft count. The sums are
taken in float64 so that very easy negatives (sigmoid far below float32's range) keep that behaviour.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["soft_triplet_loss", "hard_triplet_loss"]


def soft_triplet_loss(
    scores: torch.Tensor, valid: torch.Tensor, positive: torch.Tensor, margin: float = 0.1, delta: float = 0.1
) -> torch.Tensor:
    """L_soft, averaged over the batch.

    Args:
        scores: S of every hypothesis, shape (B, ...) (e.g. (B, R, 2D+1, 2D+1)).
        valid: shape like ``scores``, bool: hypotheses that take part (overlap >= alpha).
        positive: shape (B,) int64: the flat index of each sample's positive hypothesis in ``scores[b]``.
        margin: m.
        delta: the temperature.

    Returns:
        scalar.
    """
    B = scores.shape[0]
    s = scores.reshape(B, -1).double()
    v = valid.reshape(B, -1)
    s_pos = s.gather(1, positive[:, None])  # (B, 1)
    neg = v.clone()
    neg.scatter_(1, positive[:, None], False)
    x = (s - s_pos + margin) / delta  # Delta / delta, with Delta = d_p + m - d_n = S_n - S_p + m
    l_soft = delta * F.softplus(x, threshold=50.0)
    weight = torch.sigmoid(x).detach()
    num = (l_soft * neg).sum(dim=1)
    den = (weight * neg).sum(dim=1).clamp(min=1e-300)
    return (num / den).mean().to(scores.dtype)


def hard_triplet_loss(
    scores: torch.Tensor, valid: torch.Tensor, positive: torch.Tensor, margin: float = 0.1
) -> torch.Tensor:
    """L_hard (equation (5)): the mean hinge over the negatives that violate the margin (0 when none do)."""
    B = scores.shape[0]
    s = scores.reshape(B, -1)
    v = valid.reshape(B, -1).clone()
    v.scatter_(1, positive[:, None], False)
    diff = s - s.gather(1, positive[:, None]) + margin
    hard = (diff > 0) & v
    num = (diff.clamp(min=0) * hard).sum(dim=1)
    return (num / hard.sum(dim=1).clamp(min=1)).mean()
