"""One calibrated fit, shared by the pool and stream loops: train → calibrate α (eq. upal) →
τ = mean + std of MF over the training latents (paper Section methods-threshold)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from geoal.acquisition import threshold
from geoal.config import ExperimentConfig
from geoal.geometry import log_magnification_factor
from geoal.model import IWAE, AlphaCalibration, TrainResult, calibrate_alpha, train_iwae


@dataclass
class Fit:
    """A trained model with its calibrated α and threshold."""

    model: IWAE
    """The trained model, α set to the calibrated value, eval mode."""
    latents: torch.Tensor
    """(N, d) encoder means of the training data."""
    tau: float
    """The MF threshold τ."""
    calibration: AlphaCalibration
    """The α calibration."""
    train: TrainResult
    """How training went (seconds, attempts, history)."""

    def metrics(self) -> dict[str, float]:
        """Scalars every round records."""
        history = self.train.history
        return {
            "train_neg_bound": history[-1]["neg_bound"] if history else float("nan"),
            "train_recon_mse": self.train.recon_mse,
            "tau": self.tau,
            "alpha": self.calibration.alpha,
            "alpha_residual": self.calibration.residual,
            "n_train": float(len(self.latents)),
            "train_seconds": self.train.seconds,
            "attempts": float(self.train.attempts),
            "training_failed": float(self.train.failed),
        }


def fit(cfg: ExperimentConfig, x: torch.Tensor, seed: int, init: IWAE | None = None) -> Fit:
    """Train on ``x`` (N, D) from ``seed`` (or warm-started from ``init``), calibrate α, τ."""
    result = train_iwae(cfg, x, seed=seed, init=init)
    model = result.model
    z = model.encoder_means(x)  # (N, d)
    calib = calibrate_alpha(model, z, cfg.calibration)
    with torch.no_grad():
        tau = threshold(log_magnification_factor(model.embedding, z).exp())
    return Fit(model, z, tau, calib, result)
