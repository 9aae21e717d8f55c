"""α calibration after training (paper eq. upal).

The paper picks α so that ‖max J_μ(z_μ) − max J_σ(z_μ)‖ → 0 over the training latents z_μ:
the mean and the standard deviation then weigh equally in G = J_μᵀJ_μ + J_σᵀJ_σ.

Norm: per latent, the Frobenius norm of the (D, d) Jacobian; "max" is the largest of those
over the training latents. J_μ does not depend on α; J_σ does, through λ_k = α s_k⁻².

max‖J_σ‖ → 0 both as α → 0 (every RBF is flat, σ constant) and as α → ∞ (every RBF is a spike,
σ = ζ^-1/2 at the data), so it has a peak in between and there are usually two crossings of
max‖J_μ‖, or none. No fixed bracket is safe: the log grid is scanned, and of the crossings found
the one nearest (in log α) to the α the model was trained with is bisected — it changes the
trained σ at the data least.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import torch

from geoal.config import CalibrationConfig
from geoal.errors import CalibrationError
from geoal.model.iwae import IWAE


@dataclass(frozen=True)
class AlphaCalibration:
    """Result of `calibrate_alpha`."""

    alpha: float
    """The calibrated α, as the model's float32 parameter holds it (`with_alpha` sets it)."""
    residual: float
    """|max‖J_σ‖ − max‖J_μ‖| / max‖J_μ‖ at ``alpha``."""
    max_jac_mean: float
    """max over training latents of ‖J_μ‖_F."""
    max_jac_std: float
    """max over training latents of ‖J_σ‖_F at ``alpha``."""
    alpha_trained: float
    """α before calibration."""
    n_crossings: int
    """Crossings found on the grid."""
    grid: list[tuple[float, float]] = field(default_factory=list)
    """(α, max‖J_σ‖) on the scanned grid."""


@torch.no_grad()
def _max_jac_norm(jac, z: torch.Tensor) -> float:
    """max over z of ‖J(z)‖_F for ``jac``: (B, d) → (B, D, d), in chunks of 4096 points."""
    return max(float(torch.linalg.matrix_norm(jac(part)).max()) for part in z.split(4096))


def _bisect(jsig, target: float, lo: float, hi: float, at_lo: float,
            cfg: CalibrationConfig) -> tuple[float, float]:
    """Bisection of jsig(log α) = target on [lo, hi] (``at_lo`` = jsig(lo)), to ``cfg.rtol``
    or ``cfg.max_bisections`` steps: the last log α tried and jsig there."""
    mid, value, above = lo, at_lo, at_lo > target
    for _ in range(cfg.max_bisections):
        mid = 0.5 * (lo + hi)
        value = jsig(mid)
        if abs(value - target) <= cfg.rtol * target:
            break
        if (value > target) == above:
            lo = mid
        else:
            hi = mid
    return mid, value


def calibrate_alpha(model: IWAE, z_train: torch.Tensor, cfg: CalibrationConfig) -> AlphaCalibration:
    """Find α with max‖J_σ‖ = max‖J_μ‖ over ``z_train`` to relative tolerance ``cfg.rtol``.

    The scan runs on a copy of the model: ``model`` is left as it was; `with_alpha` applies the
    result.

    Args:
        model: a trained IWAE in ``rbf`` variance mode (not changed).
        z_train: (N, d) encoder means of the training data.
        cfg: grid and tolerance.

    Returns:
        The calibration, with the residual.

    Raises:
        CalibrationError: no crossing on [alpha_min, alpha_max] (the message gives the peak).
    """
    if model.variance != "rbf":
        raise ValueError("calibrate_alpha needs the RBF variance: call switch_to_rbf first")
    work = copy.deepcopy(model)
    rbf = work.rbf
    alpha_trained = float(rbf.alpha)
    with torch.no_grad():  # exact Jacobians: forward mode (J_μ), closed form (J_σ)
        target = _max_jac_norm(lambda z: work.decoder_mean.with_jacobian(z)[1], z_train)

    @torch.no_grad()
    def jsig(log_alpha: float) -> float:
        rbf.alpha.fill_(math.exp(log_alpha))
        return _max_jac_norm(work.std_jacobian, z_train)

    logs = torch.linspace(math.log(cfg.alpha_min), math.log(cfg.alpha_max), cfg.n_grid).tolist()
    values = [jsig(a) for a in logs]
    grid = [(math.exp(a), v) for a, v in zip(logs, values, strict=True)]
    sign = [v - target for v in values]
    brackets = [(i, i + 1) for i in range(len(logs) - 1) if (sign[i] > 0) != (sign[i + 1] > 0)]
    if not brackets:
        peak_a, peak_v = max(grid, key=lambda p: p[1])
        raise CalibrationError(
            f"no α in [{cfg.alpha_min:g}, {cfg.alpha_max:g}] makes max‖J_σ‖ equal max‖J_μ‖ = "
            f"{target:.4g}: the largest max‖J_σ‖ is {peak_v:.4g} at α = {peak_a:.4g}. Widen "
            "calibration.alpha_min/alpha_max, or lower model.zeta (a higher σ cap)"
        )
    ref = math.log(alpha_trained)
    i, j = min(brackets, key=lambda b: abs(0.5 * (logs[b[0]] + logs[b[1]]) - ref))
    mid, value = _bisect(jsig, target, logs[i], logs[j], values[i], cfg)
    rbf.alpha.fill_(math.exp(mid))
    alpha = float(rbf.alpha)  # the value a float32 parameter holds
    return AlphaCalibration(
        alpha=alpha,
        residual=abs(value - target) / target,
        max_jac_mean=target,
        max_jac_std=value,
        alpha_trained=alpha_trained,
        n_crossings=len(brackets),
        grid=grid,
    )


def with_alpha(model: IWAE, alpha: float) -> IWAE:
    """``model`` with its RBF bandwidth scale set to ``alpha`` (in place; returns the model).

    For the model a caller owns, e.g. the one `geoal.fit.fit` just trained."""
    model.rbf.alpha.fill_(alpha)
    return model
