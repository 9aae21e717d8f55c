"""Jacobians, the pull-back metric tensor and the magnification factor.

For a smooth map f: R^d → R^D (for a trained IWAE, the embedding z ↦ [μ(z), σ(z)]), the
pull-back metric is G(z) = J(z)ᵀ J(z) with J = ∂f/∂z. With f = [μ, σ] this is the paper's
expected metric E[G] = J_μᵀJ_μ + J_σᵀJ_σ (Section methods-geodesic), and the magnification
factor MF(z) = sqrt(det G(z)) is the paper's acquisition function (eq. acqfct).

Nothing here assumes a particular network: f is any differentiable callable (B, d) → (B, D)
that treats rows independently.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.func import jacfwd, jacrev, vmap

Map = Callable[[torch.Tensor], torch.Tensor]

#: Default floor added to G before its log-determinant (see `log_magnification_factor`).
METRIC_EPS = 1e-12


def jacobian(f: Map, z: torch.Tensor, chunk_size: int | None = None) -> torch.Tensor:
    """Exact, batched Jacobian of a row-wise map.

    A map with a ``jacobian`` method of its own (z (B, d) → (B, D, d), e.g. `geoal.model.
    Embedding`: hand-written forward mode) is asked for it. Otherwise forward mode (``jacfwd``)
    under ``vmap``: d tangent passes, the right choice for d ≪ D (here d = 2, D up to 512);
    reverse mode is used when d > D.

    Args:
        f: (B, d) → (B, D), each output row depending only on its input row.
        z: (B, d) points.
        chunk_size: evaluate at most this many points at once (bounded memory); None = all.

    Returns:
        (B, D, d) with J[b, i, j] = ∂f_i/∂z_j at z[b].
    """
    if z.dim() != 2:
        raise ValueError(f"jacobian expects z of shape (B, d), got {tuple(z.shape)}")
    exact = getattr(f, "jacobian", None)  # a map that knows its Jacobian (IWAE.embedding)
    if exact is not None:
        parts = z.split(chunk_size) if chunk_size else (z,)
        return torch.cat([exact(part) for part in parts]) if len(z) else exact(z)

    def single(zz: torch.Tensor) -> torch.Tensor:  # (d,) → (D,)
        return f(zz.unsqueeze(0)).squeeze(0)

    d = z.shape[1]
    D = single(z[0]).shape[0] if z.shape[0] else 0
    jac = vmap(jacfwd(single) if d <= D else jacrev(single))
    if chunk_size is None or z.shape[0] <= chunk_size:
        return jac(z)
    return torch.cat([jac(part) for part in z.split(chunk_size)])


def value_and_jacobian(f: Map, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """f(z) (B, D) and its Jacobian (B, D, d): from one forward-mode pass where the map has a
    ``with_jacobian`` of its own (`geoal.model.Embedding`), else ``f(z)`` and `jacobian`."""
    both = getattr(f, "with_jacobian", None)
    if both is not None:
        return both(z)
    return f(z), jacobian(f, z)


def metric_tensor(
    f: Map, z: torch.Tensor, chunk_size: int | None = None, float64: bool = False
) -> torch.Tensor:
    """Pull-back metric G(z) = J(z)ᵀ J(z).

    Args:
        f: (B, d) → (B, D) map; for an IWAE, ``model.embedding`` gives J_μᵀJ_μ + J_σᵀJ_σ.
        z: (B, d) points.
        chunk_size: see `jacobian`.
        float64: form JᵀJ in float64 (squaring a float32 Jacobian loses half its digits); a map
            with its own ``jacobian`` computes J itself in float64.

    Returns:
        (B, d, d) symmetric positive semi-definite.
    """
    if float64 and hasattr(f, "jacobian"):  # an exact Jacobian is computed in float64 itself
        z = z.double()
    J = jacobian(f, z, chunk_size)  # (B, D, d)
    if float64:
        J = J.double()
    return J.transpose(1, 2) @ J


def half_logdet(G: torch.Tensor, eps: float = METRIC_EPS) -> torch.Tensor:
    """½ log det(G + εI) of a batch of PSD matrices (B, d, d) → (B,).

    Algorithmic note: Cholesky, log MF = Σ_i log L_ii — never a raw det of a squared Jacobian.
    Matrices whose Cholesky fails numerically fall back to the eigenvalues clamped at ε.
    The floor ε (a deviation from the paper's sqrt(det G)) keeps log MF finite where G is
    singular, e.g. far from the data, where a saturated tanh decoder and a σ capped at ζ^-1/2
    make J exactly zero: there MF = ε^(d/2) instead of 0.
    """
    d = G.shape[-1]
    Gr = G + eps * torch.eye(d, dtype=G.dtype, device=G.device)
    L, info = torch.linalg.cholesky_ex(Gr)
    out = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (B,)
    bad = info > 0
    if bad.any():
        evals = torch.linalg.eigvalsh(Gr[bad]).clamp(min=eps)
        out = out.masked_scatter(bad, 0.5 * torch.log(evals).sum(-1))
    return out


def half_logdet_of_jacobian(J: torch.Tensor, eps: float = METRIC_EPS) -> torch.Tensor:
    """½ log det(JᵀJ + εI) from Jacobians (B, D, d), formed in float64: (B,)."""
    J = J.double()
    return half_logdet(J.transpose(1, 2) @ J, eps)


def log_magnification_factor(
    f: Map,
    z: torch.Tensor,
    chunk_size: int | None = 1024,
    float64: bool = True,
    eps: float = METRIC_EPS,
) -> torch.Tensor:
    """log MF(z) = ½ log det G(z) (paper eq. acqfct, in log form for stability).

    Args:
        f: (B, d) → (B, D) map.
        z: (B, d) points.
        chunk_size: points per Jacobian evaluation (memory is O(chunk_size · D · d)).
        float64: form G and its Cholesky factor in float64 (default; recommended, as stochman
            recommends log-volume over volume).
        eps: floor added to G (see `half_logdet`).

    Returns:
        (B,) log MF, in float64 if ``float64`` else in z's dtype.
    """
    parts = []
    for part in z.split(chunk_size or max(len(z), 1)):
        parts.append(half_logdet(metric_tensor(f, part, float64=float64), eps))
    return torch.cat(parts) if parts else torch.zeros(0, dtype=torch.float64 if float64 else z.dtype)


def magnification_factor(f: Map, z: torch.Tensor, **kwargs) -> torch.Tensor:
    """MF(z) = sqrt(det G(z)) (paper eq. acqfct): exp of `log_magnification_factor`, (B,)."""
    return torch.exp(log_magnification_factor(f, z, **kwargs))


@torch.no_grad()
def log_mf_grid(
    f: Map, latents: torch.Tensor, n: int = 200, pad: float = 0.25
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """log MF (paper eq. acqfct, via `log_magnification_factor`) of ``f`` on a square n × n grid
    over the latents' bounding box (2-D latents), the box padded by ``pad`` of its larger side on
    every side — the paper's MF maps (Figs. toy_data_b, pendulum_latent_*, franka_latent_*).

    Args:
        f: the map (B, 2) → (B, D).
        latents: (N, 2) points whose bounding box the grid covers.
        n: grid points per axis.
        pad: padding as a fraction of the box's larger side.

    Returns:
        xs (n,), ys (n,), and log MF (n, n) with rows along ys (``log_mf[i, j]`` at (xs[j], ys[i])).
    """
    lo, hi = latents.min(0).values, latents.max(0).values
    span = (hi - lo).max()
    mid = 0.5 * (lo + hi)
    lo, hi = mid - (0.5 + pad) * span, mid + (0.5 + pad) * span
    xs = torch.linspace(float(lo[0]), float(hi[0]), n)
    ys = torch.linspace(float(lo[1]), float(hi[1]), n)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    grid = torch.stack([gx.flatten(), gy.flatten()], 1)  # (n·n, 2), y outer
    return xs, ys, log_magnification_factor(f, grid).view(n, n)
