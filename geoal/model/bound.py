"""The importance-weighted bound (paper eq. K) and the Gaussian log-densities it needs."""

from __future__ import annotations

import math

import torch

_LOG_2PI = math.log(2.0 * math.pi)


def log_normal_diag(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, diag std²), summed over the last dimension.

    Args:
        x, mean, std: broadcastable tensors (..., D); std > 0.

    Returns:
        (...,) log-density.
    """
    z = (x - mean) / std
    return -0.5 * (z.pow(2) + _LOG_2PI).sum(-1) - torch.log(std).sum(-1)


def log_standard_normal(z: torch.Tensor) -> torch.Tensor:
    """log N(z; 0, I) summed over the last dimension: (..., d) → (...)."""
    return -0.5 * (z.pow(2) + _LOG_2PI).sum(-1)


def iwae_bound(log_px_z: torch.Tensor, log_pz: torch.Tensor, log_qz: torch.Tensor) -> torch.Tensor:
    """The IWAE bound per data point (paper eq. K, Burda et al. 2016).

    L_K(x) = log (1/K) Σ_k w_k,  log w_k = log p(x|z_k) + log p(z_k) − log q(z_k|x),
    with z_1..z_K ~ q(z|x). K = 1 is the ELBO.

    Algorithmic note: evaluated as logsumexp_k(log w_k) − log K, which is exact and stable for
    log-weights of any magnitude (e.g. −1e4, where exp underflows).

    Args:
        log_px_z: (K, B) log-likelihood of each x under each sample.
        log_pz: (K, B) prior log-density of each sample.
        log_qz: (K, B) proposal log-density of each sample.

    Returns:
        (B,) bound per data point.
    """
    if not (log_px_z.shape == log_pz.shape == log_qz.shape) or log_px_z.dim() != 2:
        raise ValueError(
            "iwae_bound expects three (K, B) tensors, got "
            f"{tuple(log_px_z.shape)}, {tuple(log_pz.shape)}, {tuple(log_qz.shape)}"
        )
    log_w = log_px_z + log_pz - log_qz  # (K, B)
    return torch.logsumexp(log_w, dim=0) - math.log(log_w.shape[0])
