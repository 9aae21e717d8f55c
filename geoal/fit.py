"""One calibrated fit, shared by the pool and stream loops: train → calibrate α (eq. upal) →
τ = mean + std of MF over the training latents (paper Section methods-threshold)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from geoal.acquisition import threshold
from geoal.config import ExperimentConfig
from geoal.geometry import log_magnification_factor
from geoal.model import IWAE, calibrate_alpha, train_iwae, with_alpha


@dataclass(frozen=True)
class Fit:
    """A trained model with its calibrated α and threshold, as a round uses it and as
    `geoal.store.RunStore.save_fit` writes it (model.pt + metrics.json)."""

    model: IWAE
    """The trained model, α set to the calibrated value, eval mode."""
    latents: torch.Tensor
    """(N, d) encoder means of the training data."""
    metrics: dict[str, float]
    """The round's scalars: train_neg_bound, train_recon_mse, tau, alpha, alpha_residual,
    n_train, train_seconds, attempts, training_failed (a pool round prepends its test errors)."""

    @property
    def tau(self) -> float:
        """The MF threshold τ."""
        return self.metrics["tau"]


def fit(cfg: ExperimentConfig, x: torch.Tensor, seed: int, init: IWAE | None = None) -> Fit:
    """Train on ``x`` (N, D) from ``seed`` (or warm-started from ``init``), calibrate α, τ."""
    result = train_iwae(cfg, x, seed=seed, init=init)
    z = result.model.encoder_means(x)  # (N, d)
    calib = calibrate_alpha(result.model, z, cfg.calibration)
    model = with_alpha(result.model, calib.alpha)
    with torch.no_grad():
        tau = threshold(log_magnification_factor(model.embedding, z).exp())
    history = result.history
    metrics = {
        "train_neg_bound": history[-1]["neg_bound"] if history else float("nan"),
        "train_recon_mse": result.recon_mse,
        "tau": tau,
        "alpha": calib.alpha,
        "alpha_residual": calib.residual,
        "n_train": float(len(z)),
        "train_seconds": result.seconds,
        "attempts": float(result.attempts),
        "training_failed": float(result.failed),
    }
    return Fit(model, z, metrics)
