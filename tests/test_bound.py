"""The IWAE bound against a linear-Gaussian model, where log p(x) is closed form."""

from __future__ import annotations

import math

import torch
from torch.distributions import MultivariateNormal, Normal

from geoal.model import iwae_bound, log_normal_diag, log_standard_normal


def _linear_gaussian(seed: int = 0, d: int = 2, D: int = 3, noise: float = 0.5):
    """p(z) = N(0, I), p(x|z) = N(Az + b, noise² I)  ⇒  p(x) = N(b, AAᵀ + noise² I),
    p(z|x) = N(S Aᵀ(x − b)/noise², S),  S = (I + AᵀA/noise²)⁻¹."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(D, d, generator=g, dtype=torch.float64)
    b = torch.randn(D, generator=g, dtype=torch.float64)
    x = torch.randn(4, D, generator=g, dtype=torch.float64)  # (B, D)
    log_px = MultivariateNormal(b, A @ A.T + noise**2 * torch.eye(D)).log_prob(x)  # (B,)
    S = torch.linalg.inv(torch.eye(d, dtype=torch.float64) + A.T @ A / noise**2)
    post_mean = (x - b) @ A @ S.T / noise**2  # (B, d)
    return A, b, x, noise, log_px, post_mean, S


def _terms(q: MultivariateNormal, A, b, x, noise, k: int, g: torch.Generator):
    eps = torch.randn(k, *q.mean.shape, generator=g, dtype=torch.float64)  # (K, B, d)
    z = q.mean + torch.einsum("bij,kbj->kbi", q.scale_tril, eps)  # (K, B, d)
    log_px_z = Normal(z @ A.T + b, noise).log_prob(x).sum(-1)  # (K, B)
    log_pz = log_standard_normal(z)  # (K, B)
    return log_px_z, log_pz, q.log_prob(z)


def test_exact_posterior_gives_log_px_for_every_k():
    A, b, x, noise, log_px, m, S = _linear_gaussian()
    q = MultivariateNormal(m, S.expand(len(x), -1, -1))
    g = torch.Generator().manual_seed(1)
    for k in (1, 2, 10, 100):
        bound = iwae_bound(*_terms(q, A, b, x, noise, k, g))
        torch.testing.assert_close(bound, log_px, atol=1e-10, rtol=0)


def test_wrong_proposal_bound_rises_with_k_and_stays_below_log_px():
    A, b, x, noise, log_px, m, S = _linear_gaussian(seed=3)
    q = MultivariateNormal(m + 0.8, 2.5 * S.expand(len(x), -1, -1))
    g = torch.Generator().manual_seed(2)
    means = []
    for k in (1, 5, 50):
        reps = torch.stack([iwae_bound(*_terms(q, A, b, x, noise, k, g)) for _ in range(600)])
        means.append(reps.mean(0))  # (B,)
    gap = [float((log_px - mk).min()) for mk in means]
    assert all(gk > 0 for gk in gap), gap
    assert (means[1] > means[0] + 0.02).all() and (means[2] > means[1] + 0.02).all(), means


def test_k1_is_the_elbo_and_large_log_weights_are_stable():
    lw = torch.randn(1, 7, dtype=torch.float64)
    zero = torch.zeros_like(lw)
    torch.testing.assert_close(iwae_bound(lw, zero, zero), lw[0])
    big = torch.full((5, 3), -1e4, dtype=torch.float64)
    out = iwae_bound(big, torch.zeros_like(big), torch.zeros_like(big))
    torch.testing.assert_close(out, torch.full((3,), -1e4, dtype=torch.float64))
    mixed = torch.tensor([[-1e4], [-1e4 + math.log(3.0)]], dtype=torch.float64)
    expect = torch.tensor([-1e4 + math.log(4.0) - math.log(2.0)], dtype=torch.float64)
    torch.testing.assert_close(iwae_bound(mixed, 0 * mixed, 0 * mixed), expect)


def test_log_densities_match_torch_distributions():
    g = torch.Generator().manual_seed(0)
    x, m = torch.randn(2, 6, 4, generator=g, dtype=torch.float64)
    s = torch.rand(6, 4, generator=g, dtype=torch.float64) + 0.1
    torch.testing.assert_close(log_normal_diag(x, m, s), Normal(m, s).log_prob(x).sum(-1))
    torch.testing.assert_close(log_standard_normal(x), Normal(0.0, 1.0).log_prob(x).sum(-1))
