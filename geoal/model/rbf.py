"""The RBF-network precision of the decoder (paper Section methods-geodesic).

ψ(z) = W v(z) + ζ,   v_k(z) = exp(−λ_k d(z, c_k)),   σ²(z) = 1 / ψ(z),

with centres c_k from K-means on the encoder means and W ≥ 0 (parameterised as softplus of
a free matrix) learned by back-propagation. Far from every centre v → 0, so ψ → ζ and σ → ζ^-1/2.

Deviations from the paper, named here and where they are used:

* ζ > 0 — the paper writes ψ = W v; without a floor the variance is unbounded away from the
  data. ζ caps it (as Arvanitidis et al. 2018 do).
* d is the squared distance by default (Arvanitidis et al.); the paper's text writes the plain
  norm, available as ``distance="norm"``, smoothed as sqrt(‖z − c‖² + ε²) so that the gradient
  stays finite at a centre.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from geoal.model.networks import widened

#: v_k = exp(−min(λ_k d, EXP_CAP)): v never drops below e^-87 ≈ 1.6e-38, the smallest normal
#: float32. Not a modelling choice: subnormal v made the CPU's exp 30× and the ψ matmul 10×
#: slower (measured on the pendulum model, where 70 % of v underflow); next to ζ ≥ 1e-6 the
#: change of ψ is below 1e-37.
EXP_CAP = 87.0


def _inverse_softplus(y: torch.Tensor) -> torch.Tensor:
    """softplus⁻¹(y) for y > 0, stable for large y."""
    return y + torch.log(-torch.expm1(-y))


def bandwidth_scales(
    centres: torch.Tensor, latents: torch.Tensor | None, labels: torch.Tensor | None, rule: str
) -> torch.Tensor:
    """The length scale s_k in λ_k = α · s_k⁻².

    Args:
        centres: (C, d) RBF centres.
        latents: (N, d) latents that were clustered (needed for ``cluster_spread``).
        labels: (N,) cluster index of each latent (needed for ``cluster_spread``).
        rule: ``paper`` — s_k = (1/C) Σ_i ‖c_k − c_i‖ (the paper's formula, the sum running over
            all C centres, c_k itself included); ``cluster_spread`` — s_k = mean over the
            latents of cluster k of ‖z − c_k‖ (Arvanitidis et al. 2018, their ½κ⁻² absorbed
            into α). Clusters with fewer than two members take the median spread.

    Returns:
        (C,) positive scales.
    """
    if rule == "paper":
        s = torch.cdist(centres, centres).mean(dim=1)  # (C,)
    elif rule == "cluster_spread":
        if latents is None or labels is None:
            raise ValueError("bandwidth rule 'cluster_spread' needs the clustered latents")
        dist = (latents - centres[labels]).norm(dim=1)  # (N,)
        n_members = torch.bincount(labels, minlength=len(centres)).to(dist.dtype)  # (C,)
        total = torch.zeros(len(centres), dtype=dist.dtype).index_add_(0, labels, dist)
        s = total / n_members.clamp(min=1)
        ok = n_members >= 2
        s = torch.where(ok, s, s[ok].median() if ok.any() else torch.ones_like(s))
    else:
        raise ValueError(f"unknown bandwidth rule {rule!r}: use 'paper' or 'cluster_spread'")
    return s.clamp(min=1e-6)


class RBFPrecision(nn.Module):
    """ψ(z) = W v(z) + ζ: (B, d) → (B, D), positive everywhere.

    Buffers (saved with the model): ``centres`` (C, d), ``scales`` (C,) the s_k of
    `bandwidth_scales`, ``alpha`` () the curvature hyperparameter α.
    """

    def __init__(
        self,
        z_dim: int,
        x_dim: int,
        n_centres: int,
        zeta: float,
        distance: str = "squared",
        norm_eps: float = 1e-3,
        rule: str = "paper",
        alpha: float = 1.0,
    ):
        super().__init__()
        if distance not in ("squared", "norm"):
            raise ValueError(f"unknown RBF distance {distance!r}: use 'squared' or 'norm'")
        self.zeta = zeta
        self.distance = distance
        self.norm_eps = norm_eps
        self.rule = rule
        self.register_buffer("centres", torch.zeros(n_centres, z_dim))
        self.register_buffer("scales", torch.ones(n_centres))
        self.register_buffer("alpha", torch.tensor(float(alpha)))
        self.raw_weight = nn.Parameter(torch.zeros(x_dim, n_centres))  # W = softplus(raw) ≥ 0

    @property
    def weight(self) -> torch.Tensor:
        """W ≥ 0, (D, C)."""
        return F.softplus(self.raw_weight)

    def bandwidth(self) -> torch.Tensor:
        """λ_k = α · s_k⁻² (paper, Section methods-geodesic): (C,)."""
        return self.alpha / self.scales.pow(2)

    def _exponent(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """λ_k d(z, c_k) (B, C), with z − c_k (B, C, d) and d (B, C), in z's dtype."""
        diff = z.unsqueeze(-2) - self.centres.to(z.dtype)  # (B, C, d)
        d2 = diff.pow(2).sum(-1)  # (B, C)
        # Deviation (named): squared distance by default; the paper's norm smoothed at zero.
        d = d2 if self.distance == "squared" else torch.sqrt(d2 + self.norm_eps**2)
        return self.bandwidth().to(z.dtype) * d, diff, d

    def activations(self, z: torch.Tensor) -> torch.Tensor:
        """v_k(z) = exp(−λ_k d(z, c_k)): (B, d) → (B, C)."""
        return torch.exp(-self._exponent(z)[0].clamp(max=EXP_CAP))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """ψ(z): (B, d) → (B, D)."""
        # Deviation (named): the floor ζ, which the paper leaves implicit, caps σ at ζ^-1/2.
        with torch.autocast(z.device.type, enabled=False):  # float32 under mixed precision
            return self.activations(widened(z)) @ self.weight.T + self.zeta

    def with_jacobian(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ψ(z) (B, D) and ∂ψ/∂z (B, D, d) in closed form.

        ∂ψ_i/∂z = Σ_k W_ik ∂v_k/∂z with ∂v_k/∂z = −λ_k v_k ∂d_k/∂z, where ∂d_k/∂z = 2 (z − c_k)
        for the squared distance and (z − c_k) / d_k for the smoothed norm.
        """
        a, diff, d = self._exponent(z)  # (B, C), (B, C, d), (B, C)
        dd = 2 * diff if self.distance == "squared" else diff / d.unsqueeze(-1)  # ∂d_k/∂z
        lam = self.bandwidth().to(z.dtype)  # (C,)
        v = torch.exp(-a.clamp(max=EXP_CAP))  # (B, C)
        w = self.weight.to(z.dtype)  # (D, C)
        lv = torch.where(a > EXP_CAP, 0.0, lam * v)  # the clamp's derivative is 0 (no subnormals)
        dv = -lv.unsqueeze(-1) * dd  # (B, C, d)
        B, C, k = dv.shape
        dpsi = (w @ dv.transpose(0, 1).reshape(C, B * k)).view(-1, B, k).transpose(0, 1)  # one GEMM
        return v @ w.T + self.zeta, dpsi  # (B, D), (B, D, d)

    @torch.no_grad()
    def fit_centres(self, latents: torch.Tensor, seed: int, warm: bool = False) -> None:
        """Place the centres by K-means on ``latents`` (N, d) and recompute the scales.

        Args:
            latents: encoder means of the training data.
            seed: K-means seed (deterministic).
            warm: start from the current centres (a refresh). Keeps each centre's identity, so
                the learned column W[:, k] stays attached to the same region of latent space.
        """
        n_centres = self.centres.shape[0]
        if latents.shape[0] < n_centres:
            raise ValueError(
                f"{latents.shape[0]} training points cannot place {n_centres} RBF centres: "
                "lower model.n_centres"
            )
        from sklearn.cluster import KMeans  # 1.7 s to import: only where centres are placed

        data = latents.detach().double().cpu().numpy()
        if warm:
            km = KMeans(n_centres, init=self.centres.double().cpu().numpy(), n_init=1)
        else:
            km = KMeans(n_centres, n_init=4, random_state=seed)
        km.fit(data)
        centres = torch.as_tensor(np.asarray(km.cluster_centers_), dtype=self.centres.dtype)
        labels = torch.as_tensor(km.labels_, dtype=torch.long)
        self.centres.copy_(centres)
        self.scales.copy_(bandwidth_scales(centres, latents.to(centres.dtype), labels, self.rule))

    @torch.no_grad()
    def init_weight(self, latents: torch.Tensor, target_precision: torch.Tensor) -> None:
        """Set W so that ψ ≈ ``target_precision`` (D,) on average over ``latents`` (N, d).

        W_dk = (β_d − ζ) / mean_n Σ_k v_k(z_n), so that the precision at the data starts where the
        warm-up phase's global precision ended, instead of learning it from a neutral start.
        """
        mass = self.activations(latents).sum(-1).mean().clamp(min=1e-12)  # ()
        w = ((target_precision - self.zeta).clamp(min=1e-6) / mass).unsqueeze(-1)  # (D, 1)
        self.raw_weight.copy_(_inverse_softplus(w.expand_as(self.raw_weight)))
