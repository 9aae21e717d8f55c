"""Acquisition: the threshold τ on the magnification factor (paper Section methods-active-learning).

Imports torch only.
"""

from __future__ import annotations

import torch


def threshold(mf: torch.Tensor, log_space: bool = False) -> float:
    """τ(Ω) = mean(Ω) + sqrt(Var(Ω)), Ω the MF over the training latents (paper's τ).

    Var is the population variance (1/N), as the paper writes it.

    When each fits: MF is heavy-tailed (it multiplies the stretch of both latent directions),
    so a handful of training latents at cluster edges can dominate mean and std, and τ then sits
    far above the bulk. The paper's rule (``log_space=False``) fits when MF over the training
    set is roughly symmetric; with a long right tail (skewness of log MF well below that of MF),
    ``log_space=True`` applies the same rule to log MF and returns exp(mean + std of log MF),
    a geometric-mean threshold that tracks the bulk.

    Args:
        mf: (N,) magnification factors, positive.
        log_space: apply the rule to log MF.

    Returns:
        τ on the MF scale.
    """
    mf = torch.as_tensor(mf, dtype=torch.float64).flatten()
    if mf.numel() == 0 or not torch.isfinite(mf).all() or (mf <= 0).any():
        raise ValueError("threshold needs a non-empty set of finite, positive MF values")
    if log_space:
        v = mf.log()
        return float(torch.exp(v.mean() + v.std(unbiased=False)))
    return float(mf.mean() + mf.std(unbiased=False))
