"""Pool-based active learning (paper Section toy_experiment): one lane = one strategy × seed.

Round r of a lane:
    train on the training set ∪ the points acquired in rounds < r (from scratch by default)
    → calibrate α (eq. upal) → τ (mean + std of MF over the training latents)
    → test reconstruction error → acquire k pool points with the strategy (rounds < R)
    → persist the acquired points with provenance (round, strategy, seed, score).

Pairing: round 0 is the same model for every strategy of a seed (`fit_round` once, shared), and
round r ≥ 1 trains from ``derive_seed(seed, "round", r)`` for every strategy, so strategies of a
seed differ only by the data they acquired.

Files of a lane folder (each written atomically in every round, so a crash loses at most the
round in progress and never an acquired point; `run_lane` continues from them):
    acquired.csv   one row per acquired point: round, strategy, seed, pool_index, score,
                   region, x_0 … x_{D-1}
    rounds.csv     one row per finished round: the metrics of `ROUND_METRICS`, per-region test
                   errors, alpha_residual, train_seconds, attempts, training_failed and
                   round_seconds (the round's wall time in this lane; at round 0 only the
                   acquisition, since the training is shared)
    round-<r>/     model.pt and metrics.json of round r ≥ 1 (`save_fit`)

No MLflow or Prefect here: the flow passes ``on_round`` to record each round where it wants.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from geoal.acquisition import Strategy, get_strategy
from geoal.config import ConfigError, ExperimentConfig
from geoal.data import Dataset
from geoal.data.toy import REGION_NAMES
from geoal.fit import fit
from geoal.model import IWAE, CheckpointError, load_model, save_model
from geoal.seeding import derive_seed

log = logging.getLogger(__name__)

ROUND_METRICS = ("test_recon_error", "train_neg_bound", "tau", "alpha", "n_train")
"""Metrics every round records (plus per-region test errors when the data have regions)."""


# ----------------------------------------------------------------------------- the pool


def training_set(dataset: Dataset, acquired: list[int] | np.ndarray) -> torch.Tensor:
    """The round's training data: the initial training set, then the acquired pool points in
    acquisition order. (N + A, D) float32."""
    extra = dataset.pool[np.asarray(acquired, dtype=np.int64)]
    return torch.as_tensor(np.concatenate([dataset.train, extra.reshape(-1, dataset.dim)]))


def remaining(dataset: Dataset, acquired: list[int] | np.ndarray) -> np.ndarray:
    """Indices of the pool points not yet acquired, ascending. (P − A,) int64."""
    mask = np.ones(len(dataset.pool), dtype=bool)
    mask[np.asarray(acquired, dtype=np.int64)] = False
    return np.flatnonzero(mask)


def check_budget(cfg: ExperimentConfig, dataset: Dataset) -> None:
    """The pool must hold ``rounds × k`` points. Raises `ConfigError` before anything runs."""
    need = cfg.acquisition.rounds * cfg.acquisition.k
    if need > len(dataset.pool):
        raise ConfigError(
            f"acquisition: {cfg.acquisition.rounds} rounds × k = {cfg.acquisition.k} need {need} "
            f"pool points, the pool has {len(dataset.pool)}; lower acquisition.k or acquisition.rounds"
        )


def check_run(cfg: ExperimentConfig, dataset: Dataset) -> None:
    """Everything a run can reject before it starts: every strategy resolves, and the pool holds
    the budget. Raises `ConfigError`."""
    for spec in cfg.acquisition.strategies:
        get_strategy(spec, cfg.acquisition)
    check_budget(cfg, dataset)


# ----------------------------------------------------------------------------- one round


@dataclass
class RoundFit:
    """A round's trained, calibrated model and its metrics."""

    model: IWAE
    """Trained model with the calibrated α."""
    metrics: dict[str, float]
    """`ROUND_METRICS`, per-region test errors, alpha_residual, train_seconds, attempts."""


def region_errors(model: IWAE, dataset: Dataset) -> dict[str, float]:
    """Test reconstruction MSE (decoder mean at the encoder mean; mean over points and
    coordinates), overall and per region when the data carry regions."""
    x = torch.as_tensor(dataset.test)
    with torch.no_grad():
        sq = (model.decoder_mean(model.encoder_means(x)) - x).pow(2).mean(-1)  # (M,)
    out = {"test_recon_error": float(sq.mean())}
    if dataset.test_region is not None:
        for label, name in REGION_NAMES.items():
            sel = torch.as_tensor(dataset.test_region == label)
            if sel.any():
                out[f"test_recon_error_{name}"] = float(sq[sel].mean())
    return out


def fit_round(
    cfg: ExperimentConfig,
    dataset: Dataset,
    acquired: list[int],
    seed: int,
    init: IWAE | None = None,
) -> RoundFit:
    """Train on the training set ∪ acquired, calibrate α, compute τ and the test errors."""
    result = fit(cfg, training_set(dataset, acquired), seed, init)
    metrics = {**region_errors(result.model, dataset), **result.metrics()}
    return RoundFit(result.model, metrics)


def round_seed(seed: int, round_: int) -> int:
    """Training seed of a round: the lane seed at round 0, derived afterwards (same for every
    strategy of a seed, so that strategies pair)."""
    return seed if round_ == 0 else derive_seed(seed, "round", round_)


def acquire(
    strategy: Strategy,
    model: IWAE,
    dataset: Dataset,
    acquired: list[int],
    k: int,
    generator: torch.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """k pool points not acquired yet: their pool indices (k,) and scores (k,)."""
    left = remaining(dataset, acquired)
    if len(left) < k:
        raise ConfigError(f"acquisition.k = {k} but only {len(left)} pool points are left")
    idx, scores = strategy.select(model, torch.as_tensor(dataset.pool[left]), k, generator)
    return left[idx.numpy()], scores.numpy()


# ----------------------------------------------------------------------------- files


def _write_csv(frame: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    frame.to_csv(tmp, index=False)
    os.replace(tmp, path)


def read_acquired(lane_dir: Path) -> pd.DataFrame:
    """The lane's acquired points (empty frame if none yet)."""
    path = Path(lane_dir) / "acquired.csv"
    return pd.read_csv(path) if path.is_file() else pd.DataFrame()


def read_rounds(lane_dir: Path) -> pd.DataFrame:
    """The lane's finished rounds (empty frame if none yet)."""
    path = Path(lane_dir) / "rounds.csv"
    return pd.read_csv(path) if path.is_file() else pd.DataFrame()


def _append(lane_dir: Path, name: str, rows: pd.DataFrame) -> None:
    path = lane_dir / name
    old = pd.read_csv(path) if path.is_file() else None
    _write_csv(rows if old is None else pd.concat([old, rows], ignore_index=True), path)


def save_fit(fit: RoundFit, folder: Path) -> None:
    """Persist a round's model and metrics (model.pt, then metrics.json: a folder with
    metrics.json is complete)."""
    folder.mkdir(parents=True, exist_ok=True)
    save_model(fit.model, folder / "model.pt", meta={"alpha": fit.metrics["alpha"]})
    tmp = folder / ".metrics.json.tmp"
    tmp.write_text(json.dumps(fit.metrics, indent=2))
    os.replace(tmp, folder / "metrics.json")


def load_fit(folder: Path) -> RoundFit:
    """Read what `save_fit` wrote. Raises `CheckpointError` for a missing or corrupt model."""
    model, _ = load_model(folder / "model.pt")
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        raise CheckpointError(f"{folder / 'metrics.json'}: unreadable round metrics; "
                              f"delete {folder} to retrain that round") from None
    return RoundFit(model, metrics)


def has_fit(folder: Path) -> bool:
    """Whether ``folder`` holds a round `save_fit` finished writing (delete model.pt to make a
    resumed run retrain that round)."""
    return (folder / "metrics.json").is_file() and (folder / "model.pt").is_file()


# ----------------------------------------------------------------------------- a lane


def run_lane(
    cfg: ExperimentConfig,
    dataset: Dataset,
    strategy: Strategy,
    seed: int,
    round_zero: RoundFit,
    lane_dir: Path,
    on_round: Callable[[int, dict[str, float]], None] | None = None,
) -> pd.DataFrame:
    """Rounds 0..R of one strategy × seed lane, starting from the seed's shared round-0 fit.

    Continues what an interrupted call left in ``lane_dir``: rounds listed in rounds.csv are not
    recomputed; the round in progress reuses its saved model (``round-<r>/``) and its acquired
    points if they were written, so nothing is trained or acquired twice. Round r's files are
    written in the order model → acquired.csv → rounds.csv.

    Args:
        cfg: the experiment (``cfg.acquisition`` holds k, R, warm_start).
        dataset: training, test and pool data.
        strategy: the acquisition strategy.
        seed: the lane's seed.
        round_zero: the seed's round-0 model and metrics (shared by its strategies).
        lane_dir: folder for acquired.csv, rounds.csv and round-<r>/ (created).
        on_round: called after each round this call finishes with (round, metrics).

    Returns:
        rounds.csv as a frame: one row per round, columns round, strategy, seed and the metrics.

    Raises:
        CheckpointError: the lane folder holds files of another lane or of an inconsistent run.
    """
    acq = cfg.acquisition
    lane_dir.mkdir(parents=True, exist_ok=True)
    done, got = read_rounds(lane_dir), read_acquired(lane_dir)
    start = len(done)
    _check_lane(lane_dir, done, got, strategy.name, seed, acq.k, acq.rounds)
    acquired = got[got["round"] < start]["pool_index"].tolist() if len(got) else []
    pending = got[got["round"] == start] if len(got) else got  # acquired, round not finished
    fit = round_zero
    if start > 1 and acq.warm_start:
        fit = load_fit(lane_dir / f"round-{start - 1}")
    if start:
        log.info("  %-12s seed %d: rounds 0..%d done in an earlier flow run%s", strategy.name, seed,
                 start - 1, "" if start > acq.rounds else ", continuing")
    for r in range(start, acq.rounds + 1):
        t0 = time.perf_counter()
        if r > 0:
            folder = lane_dir / f"round-{r}"
            if has_fit(folder):
                fit = load_fit(folder)
            else:
                fit = fit_round(cfg, dataset, acquired, round_seed(seed, r),
                                init=fit.model if acq.warm_start else None)
                save_fit(fit, folder)
        if r < acq.rounds:
            if r == start and len(pending):
                idx = pending["pool_index"].to_numpy()
            else:
                gen = torch.Generator().manual_seed(derive_seed(seed, "acquire", strategy.name, r))
                idx, scores = acquire(strategy, fit.model, dataset, acquired, acq.k, gen)
                _append(lane_dir, "acquired.csv", _provenance(dataset, idx, scores, r, strategy.name, seed))
            acquired += idx.tolist()
        metrics = {**fit.metrics, "round_seconds": time.perf_counter() - t0}
        _append(lane_dir, "rounds.csv",
                pd.DataFrame([{"round": r, "strategy": strategy.name, "seed": seed, **metrics}]))
        log.info("  %-12s seed %d round %d/%d: test error %.4g, τ %.3g, α %.3g, n_train %d",
                 strategy.name, seed, r, acq.rounds, metrics["test_recon_error"],
                 metrics["tau"], metrics["alpha"], metrics["n_train"])
        if on_round is not None:
            on_round(r, metrics)
    return read_rounds(lane_dir)


def _check_lane(lane_dir: Path, done: pd.DataFrame, got: pd.DataFrame, strategy: str, seed: int,
                k: int, rounds: int) -> None:
    """The files an earlier call left must be this lane's: rounds 0..n−1 finished, k distinct
    points acquired in each finished round < R, and k or none in round n (one append)."""
    def bad(why: str) -> CheckpointError:
        return CheckpointError(f"{lane_dir}: {why}; move the folder away to start the lane afresh")

    for frame, name in ((done, "rounds.csv"), (got, "acquired.csv")):
        if len(frame) and (set(frame["strategy"]) != {strategy} or set(frame["seed"]) != {seed}):
            raise bad(f"{name} belongs to another lane (expected {strategy}, seed {seed})")
    if len(done) and done["round"].tolist() != list(range(len(done))):
        raise bad("rounds.csv does not list rounds 0, 1, … in order")
    counts = got.groupby("round").size().to_dict() if len(got) else {}
    full = range(min(len(done), rounds))
    if (any(counts.get(r) != k for r in full)
            or any(r not in full and (r != len(done) or c != k) for r, c in counts.items())
            or (len(got) and not got["pool_index"].is_unique)):
        raise bad(f"acquired.csv does not hold k = {k} distinct points per finished round")


def _provenance(dataset: Dataset, idx: np.ndarray, scores: np.ndarray, round_: int,
                strategy: str, seed: int) -> pd.DataFrame:
    frame = pd.DataFrame({"round": round_, "strategy": strategy, "seed": seed,
                          "pool_index": idx.astype(np.int64), "score": scores.astype(np.float64)})
    if dataset.pool_region is not None:
        frame["region"] = [REGION_NAMES[int(v)] for v in dataset.pool_region[idx]]
    for d in range(dataset.dim):
        frame[f"x_{d}"] = dataset.pool[idx, d].astype(np.float64)
    return frame
