"""The soft triplet loss with soft OHEM (paper equations (5)-(7)): against a direct implementation, its gradient
against finite differences (numerator only), and its hard limit."""

from __future__ import annotations

import math

import pytest
import torch

from geoloc.model.loss import hard_triplet_loss, soft_triplet_loss


def _direct_soft(scores, valid, positive, m, delta):
    """Equations (6)-(7) written out hypothesis by hypothesis."""
    total = 0.0
    for b in range(scores.shape[0]):
        s = scores[b].flatten().tolist()
        v = valid[b].flatten().tolist()
        sp = s[positive[b]]
        num = den = 0.0
        for h, (sh, vh) in enumerate(zip(s, v, strict=True)):
            if h == positive[b] or not vh:
                continue
            d_p, d_n = -sp, -sh
            diff = d_p + m - d_n
            num += delta * math.log1p(math.exp(diff / delta))
            den += 1.0 / (1.0 + math.exp(-diff / delta))
        total += num / den
    return total / scores.shape[0]


def _case(seed=0):
    g = torch.Generator().manual_seed(seed)
    scores = torch.rand(3, 4, 5, 5, generator=g, dtype=torch.float64) * 2 - 1
    valid = torch.rand(3, 4, 5, 5, generator=g) < 0.8
    positive = torch.tensor([7, 31, 99])
    valid.view(3, -1)[torch.arange(3), positive] = True
    return scores, valid, positive


@pytest.mark.parametrize("m,delta", [(0.1, 0.1), (0.2, 0.05)])
def test_soft_loss_matches_direct(m, delta):
    scores, valid, positive = _case()
    got = soft_triplet_loss(scores, valid, positive, m, delta)
    # torch.softplus is linear beyond x = 20 (an error below exp(-20) relative)
    assert float(got) == pytest.approx(_direct_soft(scores, valid, positive.tolist(), m, delta), rel=1e-8)


def test_gradient_through_numerator_only():
    """Autograd equals finite differences of sum(l_soft) / D with the soft count D held at its current value."""
    scores, valid, positive = _case(1)
    m, delta = 0.1, 0.1
    s = scores.clone().requires_grad_(True)
    soft_triplet_loss(s, valid, positive, m, delta).backward()

    def frozen_den_loss(x, den):
        B = x.shape[0]
        flat, v = x.reshape(B, -1), valid.reshape(B, -1).clone()
        v[torch.arange(B), positive] = False
        diff = flat - flat.gather(1, positive[:, None]) + m
        return ((delta * torch.nn.functional.softplus(diff / delta) * v).sum(1) / den).mean()

    with torch.no_grad():
        B = scores.shape[0]
        flat, v = scores.reshape(B, -1), valid.reshape(B, -1).clone()
        v[torch.arange(B), positive] = False
        den = (torch.sigmoid((flat - flat.gather(1, positive[:, None]) + m) / delta) * v).sum(1)
        eps = 1e-6
        for idx in [(0, 0, 1, 2), (1, 1, 1, 1), (2, 3, 4, 4), (0, 0, 1, 2)]:
            e = torch.zeros_like(scores)
            e[idx] = eps
            fd = (frozen_den_loss(scores + e, den) - frozen_den_loss(scores - e, den)) / (2 * eps)
            assert float(s.grad[idx]) == pytest.approx(float(fd), rel=1e-6, abs=1e-10)
        # the positive's gradient: minus the sum over its negatives
        for b in range(3):
            e = torch.zeros_like(scores).reshape(3, -1)
            e[b, positive[b]] = eps
            e = e.reshape(scores.shape)
            fd = (frozen_den_loss(scores + e, den) - frozen_den_loss(scores - e, den)) / (2 * eps)
            assert float(s.grad.reshape(3, -1)[b, positive[b]]) == pytest.approx(float(fd), rel=1e-6)
            assert float(fd) < 0


def test_soft_loss_tends_to_hard_loss():
    scores, valid, positive = _case(2)
    hard = hard_triplet_loss(scores, valid, positive, 0.1)
    soft = soft_triplet_loss(scores, valid, positive, 0.1, 1e-4)
    assert abs(float(soft) - float(hard)) < 2e-3
    assert abs(float(soft) - float(hard)) < 0.1 * abs(float(soft_triplet_loss(scores, valid, positive)) - float(hard))


def test_all_easy_negatives():
    """When the positive beats every negative by far more than the margin, L_hard is 0 and L_soft tends to delta
    (softplus(x) / sigmoid(x) -> 1 as x -> -inf): soft OHEM renormalises, so the positive keeps a unit gradient."""
    scores, valid, positive = _case(3)
    s = torch.full_like(scores, -1.0)
    s.reshape(3, -1)[torch.arange(3), positive] = 1.0
    s.requires_grad_(True)
    loss = soft_triplet_loss(s, valid, positive, 0.1, 0.1)
    assert float(loss.detach()) == pytest.approx(0.1, rel=1e-7)
    assert float(soft_triplet_loss(s.detach(), valid, positive, 0.1, 0.01)) == pytest.approx(0.01, rel=1e-7)
    loss.backward()
    assert s.grad.reshape(3, -1)[torch.arange(3), positive].tolist() == pytest.approx([-1 / 3] * 3, rel=1e-6)
    assert float(hard_triplet_loss(s.detach(), valid, positive)) == 0.0
