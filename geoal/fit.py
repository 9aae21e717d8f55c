"""One calibrated fit, shared by the pool and stream loops: train → calibrate α (eq. upal) →
τ from the MF over the training latents (the paper's mean + std, Section methods-threshold, or
the quantile rule of `geoal.config.CalibrationConfig.threshold`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from geoal.acquisition import quantile_threshold, threshold
from geoal.config import ExperimentConfig
from geoal.errors import ConfigError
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
    tau: float
    """The MF threshold τ (`tau_of`)."""
    alpha: float
    """The RBF variance scale α of the model: the calibrated one (eq. upal;
    `geoal.model.calibrate_alpha`) times ``calibration.alpha_scale``."""
    metrics: dict[str, float]
    """The round's other scalars: train_neg_bound, train_recon_mse, alpha_residual, n_train,
    train_steps (both phases' steps, `scaled_steps`), train_seconds, attempts, training_failed,
    restart_kept, tau_mean_std (the paper's τ over all training latents, whatever rule gave
    tau; a pool round prepends its test errors; round 0 of a stream run with
    ``stream.initial_restarts`` > 1 adds initial_restart and check_errors,
    `geoal.stream.initial_fit`)."""

    def record(self) -> dict[str, float]:
        """Every scalar of the fit, τ and α first: what metrics.json and rounds.csv hold."""
        return {"tau": self.tau, "alpha": self.alpha, **self.metrics}

    @classmethod
    def from_record(cls, model: IWAE, latents: torch.Tensor, record: dict[str, float]) -> Fit:
        """The fit whose `record` is ``record``."""
        rest = dict(record)
        return cls(model, latents, rest.pop("tau"), rest.pop("alpha"), rest)


def fit(cfg: ExperimentConfig, x: torch.Tensor, seed: int, init: IWAE | None = None,
        n_initial: int | None = None) -> Fit:
    """Train on ``x`` (N, D) from ``seed`` (or warm-started from ``init``), calibrate α, τ.

    ``n_initial``: the first rows of ``x`` that are the initial data set (the rest are
    demonstrations); ``calibration.threshold_data: initial`` computes τ over those only, and
    ``train.steps_scale: data`` scales the step budget by len(x) / n_initial and
    ``train.demo_repeats`` repeats the rest in the training data (`repeated`)."""
    run = scaled_steps(cfg, len(x), n_initial)
    # train.demo_repeats > 1 is a deviation (named in TrainConfig.demo_repeats): the training's
    # rows repeat the demonstrations; α, τ and the latents below are of x as recorded
    result = train_iwae(run, repeated(x, n_initial, cfg.train.demo_repeats), seed=seed, init=init)
    z = result.model.encoder_means(x)  # (N, d)
    calib = calibrate_alpha(result.model, z, cfg.calibration)
    # calibration.alpha_scale ≠ 1 is a deviation from eq. upal (CalibrationConfig.alpha_scale)
    model = with_alpha(result.model, calib.alpha * cfg.calibration.alpha_scale)
    alpha = float(model.rbf.alpha)  # as the float32 parameter holds it
    tau, tau_mean_std = tau_of(model, z, cfg, n_initial)
    history = result.history
    metrics = {
        "train_neg_bound": history[-1]["neg_bound"] if history else float("nan"),
        "train_recon_mse": result.recon_mse,
        "tau_mean_std": tau_mean_std,
        "alpha_residual": calib.residual,
        "n_train": float(len(z)),
        "train_steps": float(run.train.warmup_steps + run.train.rbf_steps),
        "train_seconds": result.seconds,
        "attempts": float(result.attempts),
        "training_failed": float(result.failed),
        "restart_kept": float(result.restart),
    }
    return Fit(model, z, tau, alpha, metrics)


def repeated(x: torch.Tensor, n_initial: int | None, repeats: int) -> torch.Tensor:
    """The training rows of ``x`` (N, D): the first ``n_initial`` once, the rest (a stream run's
    demonstrations) ``repeats`` times — (n_initial + repeats (N − n_initial), D); ``x`` itself
    without ``n_initial`` or with ``repeats`` 1. A deviation, named in
    `geoal.config.TrainConfig.demo_repeats`."""
    if not n_initial or repeats == 1 or len(x) == n_initial:
        return x
    return torch.cat([x, *[x[n_initial:]] * (repeats - 1)])


def scaled_steps(cfg: ExperimentConfig, n: int, n_initial: int | None) -> ExperimentConfig:
    """``cfg`` with the step budget of a training on ``n`` points, of which the first
    ``n_initial`` are the initial data: unchanged under ``train.steps_scale: fixed`` or without
    ``n_initial``; under ``data`` (a deviation, named in `geoal.config.TrainConfig.steps_scale`)
    ``warmup_steps`` and ``rbf_steps`` times n / n_initial, rounded, so every round trains as
    many epochs as round 0."""
    t = cfg.train
    if t.steps_scale == "fixed" or not n_initial or n == n_initial:
        return cfg
    f = n / n_initial
    train = t.model_copy(update={"warmup_steps": round(t.warmup_steps * f),
                                 "rbf_steps": max(1, round(t.rbf_steps * f))})
    return cfg.model_copy(update={"train": train})


@torch.no_grad()
def tau_of(model: IWAE, z: torch.Tensor, cfg: ExperimentConfig, n_initial: int | None = None,
           ) -> tuple[float, float]:
    """(τ by ``cfg.calibration``'s rule, the paper's mean + std over all of ``z``) for ``model``
    and its training latents ``z`` (N, d), the first ``n_initial`` of them the initial data."""
    c = cfg.calibration
    mf = log_magnification_factor(model.embedding, z).exp()  # (N,)
    ref = mf[:n_initial] if c.threshold_data == "initial" and n_initial else mf
    paper = threshold(mf)  # paper Section methods-threshold: mean + std over the training latents
    if c.threshold == "mean_std":
        return (paper if ref is mf else threshold(ref)), paper
    # deviation (named in CalibrationConfig.threshold): the quantile the path's maximum reaches
    return quantile_threshold(ref, c.threshold_quantile), paper


def check_centres(cfg: ExperimentConfig, n_train: int) -> None:
    """K-means places ``model.n_centres`` RBF centres on the training latents: it needs at least
    as many points. Raises `ConfigError` before anything runs."""
    if n_train < cfg.model.n_centres:
        raise ConfigError(f"model.n_centres: {cfg.model.n_centres} RBF centres need at least as "
                          f"many training points, the data have {n_train}; lower model.n_centres "
                          f"(e.g. --set model.n_centres={max(1, n_train // 4)}) or add data")
