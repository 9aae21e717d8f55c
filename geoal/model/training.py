"""Training the IWAE with Lightning: a two-phase recipe around the paper's joint update.

Phase 1 (warm-up, not in the paper): encoder, decoder mean and a learned *global* decoder σ.
Training the RBF head from step 0 collapses: K-means on an untrained encoder's means gives
centres whose spread (≈0.001–0.04) is tiny against the posterior spread (≈0.3–0.85), so ψ sits
at ζ everywhere and the reconstruction term carries no signal (measured in a prototype; the
two-stage recipe of Arvanitidis et al. 2018 does the same).

Phase 2 (the paper): σ² = 1/ψ(z) with centres from K-means on the trained encoder means and W
initialised at the warm-up precision; everything trained jointly, centres refreshed by K-means
every n steps (warm-started from the previous centres, so each W column keeps its region).

Both phases: Adam, the learning rate constant and then decaying linearly over the last
``lr_decay_fraction`` of the phase (removes checkpoint-to-checkpoint jitter). A training whose
reconstruction MSE stays above ``failure_mse_ratio`` × data variance has failed; it is retried
from a derived seed, with a logged warning.
"""

from __future__ import annotations

import copy
import logging
import os
import sys
import time
import warnings
from dataclasses import dataclass, field

import lightning as L
import torch
from lightning.pytorch.callbacks import TQDMProgressBar
from torch.utils.data import DataLoader, TensorDataset

from geoal import stop
from geoal.config import ExperimentConfig, TrainConfig
from geoal.model.iwae import IWAE, reconstruction_error
from geoal.seeding import derive_seed

log = logging.getLogger(__name__)


def lr_factor(step: int, total: int, decay_fraction: float, final: float) -> float:
    """Multiplier of the learning rate: 1, then linear from 1 to ``final`` over the last part."""
    start = total * (1.0 - decay_fraction)
    if step < start or decay_fraction == 0:
        return 1.0
    progress = min((step - start) / max(total - start, 1.0), 1.0)
    return 1.0 + (final - 1.0) * progress


class IWAEModule(L.LightningModule):
    """One training phase of an `IWAE`: the negative bound, Adam, the learning-rate schedule,
    and (in the RBF phase) the centre refresh every n steps."""

    def __init__(self, model: IWAE, cfg: TrainConfig, x_train: torch.Tensor, total_steps: int):
        super().__init__()
        self.model = model
        self.cfg = cfg
        self.x_train = x_train  # (N, D), for the centre refresh
        self.total_steps = total_steps

    def training_step(self, batch: list[torch.Tensor], batch_idx: int) -> torch.Tensor:
        (x,) = batch  # (B, D)
        loss = -self.model.bound(x, self.cfg.n_importance).mean()
        self.log("train_neg_bound", loss, on_step=False, on_epoch=True, prog_bar=True)
        return loss

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        step = self.global_step
        if self.model.variance == "rbf" and step % self.cfg.centre_refresh_every == 0:
            self.model.refresh_centres(self.x_train)

    def configure_optimizers(self):
        params = [p for p in self.model.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=self.cfg.lr)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt,
            lambda s: lr_factor(
                s, self.total_steps, self.cfg.lr_decay_fraction, self.cfg.lr_final_factor
            ),
        )
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


class _History(L.Callback):
    """Collects the epoch-mean negative bound."""

    def __init__(self, phase: str, sink: list[dict]):
        self.phase = phase
        self.sink = sink

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        value = trainer.callback_metrics.get("train_neg_bound")
        if value is not None:
            self.sink.append(
                {"phase": self.phase, "step": trainer.global_step, "neg_bound": float(value)}
            )


class _Stop(L.Callback):
    """Ends the training with `geoal.stop.Interrupted` at the first step after a stop request
    (Lightning tears the Trainer down and re-raises it; a KeyboardInterrupt would make it call
    ``exit(1)`` in this thread instead)."""

    def on_train_batch_end(self, *_) -> None:
        stop.check()


class _StepBar(TQDMProgressBar):
    """Lightning's progress bar over a phase's optimiser steps (its default restarts every
    epoch, and an epoch of these in-memory loaders is a few steps)."""

    def __init__(self, phase: str):
        super().__init__(refresh_rate=10, leave=False)
        self.phase = phase

    def on_train_epoch_start(self, trainer: L.Trainer, *_) -> None:
        if trainer.current_epoch == 0:
            self.train_progress_bar.reset(total=trainer.max_steps)
            self.train_progress_bar.set_description(f"training ({self.phase})")

    def on_train_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx) -> None:
        n = trainer.global_step
        if self._should_update(n, self.train_progress_bar.total):
            self.train_progress_bar.n = n
            self.train_progress_bar.set_postfix(self.get_metrics(trainer, pl_module))
            self.train_progress_bar.refresh()

    def on_train_epoch_end(self, *_) -> None:
        pass


def show_progress(setting: bool | None) -> bool:
    """The progress-bar setting resolved: None shows the bar when stderr is a terminal and the
    ``CI`` environment variable is not ``true``."""
    if setting is not None:
        return setting
    return sys.stderr.isatty() and os.environ.get("CI", "").lower() != "true"


def _quiet_lightning() -> None:
    """Lightning prints hardware and tips banners for every Trainer; geoal builds many."""
    for name in ("lightning.pytorch", "lightning.fabric", "lightning", "pytorch_lightning",
                 "lightning_fabric"):  # the last two: standalone packages MLflow's extras bring
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")


def _fit(
    model: IWAE,
    cfg: TrainConfig,
    x_train: torch.Tensor,
    steps: int,
    seed: int,
    phase: str,
    history: list[dict],
) -> None:
    loader = DataLoader(
        TensorDataset(x_train),
        batch_size=min(cfg.batch_size, len(x_train)),
        shuffle=True,
        drop_last=len(x_train) >= cfg.batch_size,
        num_workers=0,
        generator=torch.Generator().manual_seed(derive_seed(seed, "loader", phase)),
    )
    _quiet_lightning()
    trainer = L.Trainer(  # a new Trainer per phase
        max_steps=steps,
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=show_progress(cfg.progress_bar),
        num_sanity_val_steps=0,
        deterministic=True,
        callbacks=[_History(phase, history), _Stop()]
        + ([_StepBar(phase)] if show_progress(cfg.progress_bar) else []),
    )
    trainer.fit(IWAEModule(model, cfg, x_train, steps), loader)


@dataclass
class TrainResult:
    """A trained model and how it got there."""

    model: IWAE
    """The trained model (RBF variance on), in eval mode."""
    seed: int
    """The seed of the attempt that was kept."""
    attempts: int
    """Trainings run (1 + retries)."""
    recon_mse: float
    """Reconstruction MSE on the training data (decoder mean at the encoder mean)."""
    failed: bool
    """True if every attempt failed the check (the best one is returned)."""
    seconds: float
    """Wall time of all attempts."""
    history: list[dict] = field(default_factory=list)
    """Epoch-mean negative bound of the kept attempt: dicts with phase, step, neg_bound."""


def train_once(
    cfg: ExperimentConfig, x_train: torch.Tensor, seed: int, init: IWAE | None = None
) -> tuple[IWAE, list[dict]]:
    """One two-phase training from the initialisation given by ``seed``.

    With ``init`` (a warm start, not in the paper): a copy of that model, its α reset to the
    training α and its centres refreshed on ``x_train``, trained for the RBF phase only.
    """
    L.seed_everything(seed, workers=True, verbose=False)
    history: list[dict] = []
    if init is not None:
        model = copy.deepcopy(init).train()
        with torch.no_grad():
            model.rbf.alpha.fill_(cfg.model.alpha)
        model.refresh_centres(x_train)
        _fit_rbf_phase(model, cfg.train, x_train, seed, history)
        return model.eval(), history
    model = IWAE(cfg.model)
    with torch.no_grad():  # start the warm-up variance low (it learns slowly from neutral)
        std = x_train.std(0).clamp(min=1e-3) * cfg.train.init_std_fraction
        if cfg.train.warmup_std is not None:  # deviation (named in TrainConfig): σ fixed
            std = torch.full_like(std, cfg.train.warmup_std)
        model.log_std_global.copy_(std.log())
    model.log_std_global.requires_grad_(cfg.train.warmup_std is None)
    if cfg.train.warmup_steps:
        _fit(model, cfg.train, x_train, cfg.train.warmup_steps, seed, "warmup", history)
    model.log_std_global.requires_grad_(True)
    model.switch_to_rbf(x_train, seed=seed)
    _fit_rbf_phase(model, cfg.train, x_train, seed, history)
    return model.eval(), history


def _fit_rbf_phase(
    model: IWAE, cfg: TrainConfig, x_train: torch.Tensor, seed: int, history: list[dict]
) -> None:
    """Phase 2. With ``rbf_phase = variance`` (a deviation from the paper's joint update) the
    encoder and decoder mean are frozen for the phase and unfrozen after it."""
    frozen = [model.encoder, model.decoder_mean] if cfg.rbf_phase == "variance" else []
    for module in frozen:
        module.requires_grad_(False)
    try:
        _fit(model, cfg, x_train, cfg.rbf_steps, seed, "rbf", history)
    finally:
        for module in frozen:
            module.requires_grad_(True)


def train_iwae(
    cfg: ExperimentConfig,
    x_train: torch.Tensor,
    seed: int | None = None,
    init: IWAE | None = None,
) -> TrainResult:
    """Train with failure detection and deterministic retries.

    Args:
        cfg: the experiment config (model, train).
        x_train: (N, D) float32 training data.
        seed: initialisation seed; None uses ``cfg.seed``. Attempt a uses derive_seed(seed, a).
        init: warm start from this model (see `train_once`); None trains from scratch.

    Returns:
        The kept attempt (the first that passes the check, else the best).
    """
    seed = cfg.seed if seed is None else seed
    baseline = float(x_train.var(0).mean())  # MSE of predicting the data mean
    t0 = time.perf_counter()
    best: tuple[float, IWAE, list[dict], int] | None = None
    attempt = 0
    for attempt in range(cfg.train.max_retries + 1):
        s = seed if attempt == 0 else derive_seed(seed, "retry", attempt)
        model, history = train_once(cfg, x_train, s, init)
        mse = reconstruction_error(model, x_train)
        ok = mse == mse and mse <= cfg.train.failure_mse_ratio * baseline  # mse == mse: not NaN
        if best is None or (mse == mse and mse < best[0]):
            best = (mse, model, history, s)
        if ok:
            break
        log.warning(
            "training failed (seed %d): reconstruction MSE %.4g > %.2f × data variance %.4g%s",
            s, mse, cfg.train.failure_mse_ratio, baseline,
            "; retrying from a derived seed" if attempt < cfg.train.max_retries else "",
        )
    assert best is not None
    mse, model, history, s = best
    failed = not (mse <= cfg.train.failure_mse_ratio * baseline)
    return TrainResult(
        model, s, attempt + 1, mse, failed, time.perf_counter() - t0, history
    )
