"""The RBF precision head ψ(z) = W v(z) + ζ."""

from __future__ import annotations

import torch

from geoal.model.rbf import RBFPrecision, bandwidth_scales


def _head(distance: str = "squared", seed: int = 0) -> RBFPrecision:
    g = torch.Generator().manual_seed(seed)
    head = RBFPrecision(z_dim=2, x_dim=3, n_centres=8, zeta=1e-2, distance=distance, alpha=2.0)
    latents = torch.rand(400, 2, generator=g) * 2 - 1  # inside [-1, 1]²
    head.fit_centres(latents, seed=0)
    with torch.no_grad():
        head.raw_weight.copy_(torch.randn(3, 8, generator=g))
    return head


def test_precision_positive_and_at_least_zeta_everywhere():
    head = _head()
    z = torch.cat([torch.randn(1000, 2) * 3, torch.randn(10, 2) * 1e3])
    psi = head(z)
    assert (psi >= head.zeta).all() and torch.isfinite(psi).all()


def test_sigma_grows_with_distance_from_all_centres():
    """Along z(t) = t·u with t ≥ max_k c_k·u every distance ‖z − c_k‖ grows, every v_k falls,
    so with W ≥ 0 the precision falls and σ = ψ^-1/2 rises (strictly, until it hits ζ^-1/2)."""
    head = _head()
    for angle in torch.linspace(0, 6.0, 7):
        u = torch.stack([torch.cos(angle), torch.sin(angle)])
        t0 = float((head.centres @ u).max())
        z = torch.linspace(t0, t0 + 3.0, 200)[:, None] * u  # (200, 2)
        sigma = head(z).rsqrt()  # (200, 3)
        assert (sigma[1:] > sigma[:-1]).all(), angle


def test_finite_far_away_with_finite_gradient():
    for distance in ("squared", "norm"):
        head = _head(distance)
        z = torch.tensor([[1e3, 0.0], [0.0, -1e3], [7e2, 7e2]], requires_grad=True)
        sigma = head(z).rsqrt()
        torch.testing.assert_close(sigma, torch.full_like(sigma, head.zeta**-0.5))
        sigma.sum().backward()
        assert torch.isfinite(z.grad).all()


def test_smoothed_norm_has_finite_gradient_at_a_centre():
    head = _head("norm")
    z = head.centres[:1].clone().requires_grad_(True)
    head(z).sum().backward()
    assert torch.isfinite(z.grad).all()


def test_refresh_moves_centres_and_keeps_their_identity():
    head = _head()
    old = head.centres.clone()
    g = torch.Generator().manual_seed(5)
    shifted = torch.rand(400, 2, generator=g) * 2 - 1 + torch.tensor([0.05, -0.03])
    head.fit_centres(shifted, seed=0, warm=True)
    moved = (head.centres - old).norm(dim=1)
    assert (moved > 1e-4).any()
    nearest = torch.cdist(head.centres, old).argmin(dim=1)
    assert torch.equal(nearest, torch.arange(len(old)))  # centre k is still centre k


def test_bandwidth_rules():
    c = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    s = bandwidth_scales(c, None, None, "paper")
    # mean over all three centres (self included), as the paper's Σ_i^K / K
    torch.testing.assert_close(s, torch.tensor([3.0, 1.0 + 5**0.5, 2.0 + 5**0.5]) / 3)
    z = torch.tensor([[0.1, 0.0], [-0.3, 0.0], [1.0, 0.5], [1.0, -0.5], [0.0, 2.0], [0.0, 2.2]])
    labels = torch.tensor([0, 0, 1, 1, 2, 2])
    spread = bandwidth_scales(c, z, labels, "cluster_spread")
    torch.testing.assert_close(spread, torch.tensor([0.2, 0.5, 0.1]))
