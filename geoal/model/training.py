"""Training the IWAE with Lightning: a two-phase recipe around the paper's joint update.

Phase 0 (``train.init: pca`` only, not in the paper): the encoder mean regresses the data's
whitened principal-component scores and the decoder mean maps them back (`pca_init`).

Phase 1 (warm-up, not in the paper): encoder, decoder mean and a learned *global* decoder σ.
Training the RBF head from step 0 collapses: K-means on an untrained encoder's means gives
centres whose spread (≈0.001–0.04) is tiny against the posterior spread (≈0.3–0.85), so ψ sits
at ζ everywhere and the reconstruction term carries no signal (measured in a prototype; the
two-stage recipe of Arvanitidis et al. 2018 does the same).

Phase 2 (the paper): σ² = 1/ψ(z) with centres from K-means on the trained encoder means and W
initialised at the warm-up precision; everything trained jointly, centres refreshed by K-means
every n steps (warm-started from the previous centres, so each W column keeps its region).

The loop is Lightning Fabric's (device placement, the precision's autocast, backward) around a
plain step: Lightning's Trainer cost ≈ 6 ms per step beyond such a loop at the toy's sizes
(measured, benchmarks/bench_pool_flow.py), more than the step itself under bf16.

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
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import lightning as L
import torch
from tqdm.auto import tqdm

from geoal import stop
from geoal.config import ExperimentConfig, TrainConfig
from geoal.machine import resolve_device, resolve_precision
from geoal.model.iwae import IWAE, reconstruction_error
from geoal.seeding import derive_seed, restart_seed

log = logging.getLogger(__name__)


def lr_factor(step: int, total: int, decay_fraction: float, final: float) -> float:
    """Multiplier of the learning rate: 1, then linear from 1 to ``final`` over the last part."""
    start = total * (1.0 - decay_fraction)
    if step < start or decay_fraction == 0:
        return 1.0
    progress = min((step - start) / max(total - start, 1.0), 1.0)
    return 1.0 + (final - 1.0) * progress


def show_progress(setting: bool | None) -> bool:
    """The progress-bar setting resolved: None shows the bar when stderr is a terminal and the
    ``CI`` environment variable is not ``true``."""
    if setting is not None:
        return setting
    return sys.stderr.isatty() and os.environ.get("CI", "").lower() != "true"


class Batches:
    """Shuffled mini-batches of an in-memory tensor, epoch after epoch, without end.

    The same batches as ``DataLoader(TensorDataset(x), batch_size, shuffle=True, drop_last,
    generator)`` — one ``randperm`` per epoch from ``generator`` — gathered by one index
    instead of B single-row reads and a collate (≈ 1 ms per step at B = 150, measured).
    """

    def __init__(self, x: torch.Tensor, batch_size: int, generator: torch.Generator):
        self.x = x  # (N, D)
        self.batch_size = min(batch_size, len(x))
        self.drop_last = len(x) >= batch_size
        self.generator = generator

    @property
    def per_epoch(self) -> int:
        """Batches per pass over the data."""
        n, b = len(self.x), self.batch_size
        return n // b if self.drop_last else -(-n // b)

    def __iter__(self):
        while True:
            # DataLoader draws its iterator's base seed first; drawn here too, same batches
            torch.empty((), dtype=torch.int64).random_(generator=self.generator)
            perm = torch.randperm(len(self.x), generator=self.generator).to(self.x.device)
            for i in range(self.per_epoch):
                yield self.x[perm[i * self.batch_size:(i + 1) * self.batch_size]]  # (B, D)


def _fit(
    model: IWAE,
    cfg: TrainConfig,
    x_train: torch.Tensor,
    steps: int,
    seed: int,
    phase: str,
    history: list[dict],
    fabric: L.Fabric,
    loss_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
    lr: float | None = None,
    decay: bool = True,
) -> None:
    """One phase: ``steps`` Adam steps on the negative bound (paper eq. K) under ``fabric``'s
    precision, the learning-rate schedule, the RBF centre refresh every n steps (phase 2), and
    the epoch-mean loss appended to ``history`` (key ``neg_bound``).

    ``loss_fn`` (a batch of rows of ``x_train`` → scalar) replaces the negative bound, ``lr``
    the config's rate, and ``decay=False`` keeps the rate constant (phase 0, `pca_init`)."""
    params = [p for p in model.parameters() if p.requires_grad]
    # fused: one kernel for all parameters (0.8–1.5 ms per toy step less than foreach, 2 cores)
    opt = torch.optim.Adam(params, lr=cfg.lr if lr is None else lr, fused=True)
    decay_fraction = cfg.lr_decay_fraction if decay else 0.0
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: lr_factor(s, steps, decay_fraction, cfg.lr_final_factor)
    )
    if loss_fn is None:
        def loss_fn(x):  # x: (B, D)
            return -model.bound(x, cfg.n_importance).mean()
    batches = Batches(
        x_train, cfg.batch_size, torch.Generator().manual_seed(derive_seed(seed, "loader", phase))
    )
    refresh = model.variance == "rbf"
    total, count = torch.zeros((), device=x_train.device), 0  # the epoch's sum of losses
    bar = tqdm(total=steps, desc=f"training ({phase})", leave=False,
               disable=not show_progress(cfg.progress_bar), mininterval=0.5)
    try:
        for step, x in enumerate(batches, start=1):  # x: (B, D)
            opt.zero_grad(set_to_none=True)
            with fabric.autocast():
                loss = loss_fn(x)
            fabric.backward(loss)
            opt.step()
            sched.step()
            total += loss.detach().float()
            count += 1
            if refresh and step % cfg.centre_refresh_every == 0:
                model.refresh_centres(x_train)
            if count == batches.per_epoch or step == steps:
                history.append({"phase": phase, "step": step, "neg_bound": float(total / count)})
                total.zero_()
                count = 0
                bar.set_postfix(neg_bound=f"{history[-1]['neg_bound']:.3g}", refresh=False)
            bar.update()
            stop.check()
            if step == steps:
                break
    finally:
        bar.refresh()  # the phase's last count, also when it ran faster than mininterval
        bar.close()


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
    precision: str = "32-true"
    """The Lightning precision the training ran in (``TrainConfig.precision`` resolved)."""
    device: str = "cpu"
    """The device it ran on (the model is returned on the CPU)."""
    restart: int = 0
    """Which of ``train.restarts`` trainings was kept (0 with a single one)."""
    restart_bounds: list[float] = field(default_factory=list)
    """Each restart's `training_bound` (NaN with a single training: not computed)."""


def train_once(
    cfg: ExperimentConfig, x_train: torch.Tensor, seed: int, init: IWAE | None = None,
    fabric: L.Fabric | None = None,
) -> tuple[IWAE, list[dict]]:
    """One two-phase training from the initialisation given by ``seed``.

    With ``init`` (a warm start, not in the paper; ``train.warm_phases``): a copy of that model,
    its α reset to the training α. ``rbf``: its centres refreshed on ``x_train``, trained for the
    RBF phase only. ``both``: its σ back to the global warm-up value, then both phases as from
    scratch, without ``train.init``.
    ``x_train`` (N, D) and the model live on ``fabric``'s device (None: a float32 CPU Fabric).
    """
    fabric = fabric or L.Fabric(accelerator="cpu", devices=1, precision="32-true")
    L.seed_everything(seed, workers=True, verbose=False)
    history: list[dict] = []
    if init is not None:
        model = copy.deepcopy(init).to(fabric.device).train()
        with torch.no_grad():
            model.rbf.alpha.fill_(cfg.model.alpha)
        if cfg.train.warm_phases == "rbf":
            model.refresh_centres(x_train)
            _fit_rbf_phase(model, cfg.train, x_train, seed, history, fabric)
            return model.eval(), history
        model.variance = "global"
    else:
        model = IWAE(cfg.model).to(fabric.device)
    fixed = cfg.train.warmup_std  # deviation (named in TrainConfig): σ fixed in the warm-up
    if init is not None and cfg.train.warm_warmup_std is not None:
        fixed = cfg.train.warm_warmup_std  # a warm start's own (TrainConfig.warm_warmup_std)
    with torch.no_grad():  # start the warm-up variance low (it learns slowly from neutral)
        std = x_train.std(0).clamp(min=1e-3) * cfg.train.init_std_fraction
        if fixed is not None:
            std = torch.full_like(std, fixed)
        model.log_std_global.copy_(std.log())
    model.log_std_global.requires_grad_(fixed is None)
    if cfg.train.init == "pca" and init is None:  # deviation (named in TrainConfig.init)
        pca_init(model, cfg.train, x_train, seed, history, fabric)
    if cfg.train.warmup_steps:
        _fit(model, cfg.train, x_train, cfg.train.warmup_steps, seed, "warmup", history, fabric)
    model.log_std_global.requires_grad_(True)
    model.switch_to_rbf(x_train, seed=seed)
    _fit_rbf_phase(model, cfg.train, x_train, seed, history, fabric)
    return model.eval(), history


def pca_scores(x: torch.Tensor, d: int) -> torch.Tensor:
    """The data's top-d principal-component scores, each scaled to unit variance (the prior's):
    (N, D) → (N, d). Signs follow the SVD (deterministic for given data)."""
    xc = x - x.mean(0)
    _, _, vh = torch.linalg.svd(xc, full_matrices=False)  # vh (min(N, D), D)
    p = xc @ vh[:d].T  # (N, d)
    return p / p.std(0).clamp(min=1e-12)


def pca_init(
    model: IWAE, cfg: TrainConfig, x_train: torch.Tensor, seed: int, history: list[dict],
    fabric: L.Fabric,
) -> None:
    """Phase 0 of ``init: pca`` (a deviation, named in `TrainConfig.init`): ``init_steps`` Adam
    steps at the constant rate ``init_lr`` on ‖m(x) − p(x)‖² + ‖μ(p(x)) − x‖² per point,
    p = `pca_scores`, so the encoder mean starts on the principal plane and the decoder mean
    inverts it. The variances get no gradient. The epoch-mean loss goes to ``history`` (phase
    ``init``)."""
    p = pca_scores(x_train.float(), model.cfg.z_dim)  # (N, d)
    xp = torch.cat([x_train, p.to(x_train.dtype)], dim=1)  # (N, D + d): one batch index for both
    dim = x_train.shape[1]

    def loss(b: torch.Tensor) -> torch.Tensor:  # b: (B, D + d)
        x, target = b[:, :dim], b[:, dim:]
        m = model.encode(x)[0]  # (B, d)
        return ((m - target) ** 2).sum(-1).mean() + ((model.decoder_mean(target) - x) ** 2).sum(-1).mean()

    _fit(model, cfg, xp, cfg.init_steps, seed, "init", history, fabric, loss_fn=loss,
         lr=cfg.init_lr, decay=False)


def _fit_rbf_phase(
    model: IWAE, cfg: TrainConfig, x_train: torch.Tensor, seed: int, history: list[dict],
    fabric: L.Fabric,
) -> None:
    """Phase 2. With ``rbf_phase = variance`` (a deviation from the paper's joint update) the
    encoder and decoder mean are frozen for the phase and unfrozen after it."""
    frozen = [model.encoder, model.decoder_mean] if cfg.rbf_phase == "variance" else []
    for module in frozen:
        module.requires_grad_(False)
    try:
        _fit(model, cfg, x_train, cfg.rbf_steps, seed, "rbf", history, fabric)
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
        x_train: (N, D) float32 training data (on any device).
        seed: initialisation seed; None uses ``cfg.seed``. Attempt a uses derive_seed(seed, a).
        init: warm start from this model (see `train_once`); None trains from scratch.

    With ``train.restarts`` > 1, that many such trainings from derived seeds, and the one with
    the highest `training_bound` is kept (a passing one before a failed one).

    Returns:
        The kept attempt (the first that passes the check, else the best), on the CPU.
    """
    seed = cfg.seed if seed is None else seed
    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg, device)
    for name in ("lightning.fabric", "lightning.pytorch.utilities.rank_zero", "lightning_fabric",
                 "pytorch_lightning.utilities.rank_zero"):  # the last two: MLflow's extras
        logging.getLogger(name).setLevel(logging.WARNING)  # a precision banner per Fabric
    fabric = L.Fabric(accelerator=device.type, devices=1, precision=precision)
    x_train = x_train.to(fabric.device)
    t0 = time.perf_counter()
    results, bounds = [], []
    for restart in range(cfg.train.restarts):  # model selection when > 1 (named in TrainConfig)
        s = restart_seed(seed, restart)
        results.append(_with_retries(cfg, x_train, s, init, fabric))
        bounds.append(training_bound(results[-1].model, x_train, cfg.train.n_importance, seed)
                      if cfg.train.restarts > 1 else float("nan"))
    # a passing training before a failed one, then the highest bound (one training: no choice)
    kept = min(range(len(results)), key=lambda i: (results[i].failed, -bounds[i]))
    if cfg.train.restarts > 1:
        log.info("restarts: training bounds %s; kept restart %d",
                 ", ".join(f"{b:.6g}" for b in bounds), kept)
    best = results[kept]
    return replace(best, model=best.model.cpu(), seconds=time.perf_counter() - t0,
                   precision=precision, device=device.type, restart=kept, restart_bounds=bounds)


@torch.no_grad()
def training_bound(model: IWAE, x: torch.Tensor, k: int, seed: int, chunk: int = 4096) -> float:
    """The mean IWAE bound (paper eq. K) over the training data, K samples, noise from ``seed``
    (every restart is scored with the same noise)."""
    g = torch.Generator(device=x.device).manual_seed(derive_seed(seed, "bound"))
    model = model.to(x.device)
    total = sum(float(model.bound(part, k, g).sum()) for part in x.split(chunk))
    return total / len(x)


def _with_retries(cfg: ExperimentConfig, x_train: torch.Tensor, seed: int, init: IWAE | None,
                  fabric: L.Fabric) -> TrainResult:
    """One training with failure detection and deterministic retries (the model still on
    ``fabric``'s device; `train_iwae` fills in the time, precision, device and restart)."""
    baseline = float(x_train.var(0).mean())  # MSE of predicting the data mean
    best: tuple[float, IWAE, list[dict], int] | None = None
    attempt = 0
    for attempt in range(cfg.train.max_retries + 1):
        s = seed if attempt == 0 else derive_seed(seed, "retry", attempt)
        model, history = train_once(cfg, x_train, s, init, fabric)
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
    return TrainResult(model, s, attempt + 1, mse, failed, 0.0, history)
