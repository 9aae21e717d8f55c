"""Pool-based active learning (paper Section toy_experiment): one lane = one strategy × seed.

Round r of a lane (`lane_round`):
    train on the training set ∪ the points acquired in rounds < r (from scratch by default)
    → calibrate α (eq. upal) → τ (mean + std of MF over the training latents)
    → test reconstruction error → acquire k pool points with the strategy (rounds < R)
    → record the round.

Pairing: round 0 is the same fit for every strategy of a seed (trained once, shared), and round
r ≥ 1 trains from ``derive_seed(seed, "round", r)`` for every strategy, so strategies of a seed
differ only by the data they acquired.

Files of a lane (`geoal.store.RunStore`), written in this order in every round:
    round-<r>/     model.pt and metrics.json of round r ≥ 1
    acquired.csv   one row per acquired point: round, strategy, seed, pool_index, score,
                   region (when the data have regions), x_0 … x_{D-1}
    rounds.csv     one row per finished round: round, strategy, seed, the test errors (overall
                   and per region), the fit's metrics (`geoal.fit.Fit.metrics`), the pool's
                   `pool_metrics`, round_seconds (the round's wall time in this lane; at
                   round 0 only the acquisition, since the training is shared) and
                   stopped_by (the stopping rule that ended the lane there, else empty)
Resume (`LaneState.read`): rounds in rounds.csv are done; the round in progress reuses its
saved fit and its acquired points if they were written, so nothing is trained or acquired twice.

No MLflow or Prefect here: the caller passes ``on_round`` to record each round where it wants.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
import torch

from geoal import stop
from geoal.acquisition import Strategy, get_strategy
from geoal.config import ExperimentConfig
from geoal.data import Dataset
from geoal.errors import CheckpointError, ConfigError
from geoal.fit import Fit, check_centres, fit
from geoal.geometry import log_magnification_factor
from geoal.model import IWAE
from geoal.seeding import derive_seed
from geoal.stopping import StopRule, get_stop_rule, named
from geoal.store import ACQUIRED, ROUNDS, RunStore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Lane:
    """One strategy × seed lane of a pool experiment."""

    strategy: str
    """The strategy's name (`geoal.acquisition.Strategy.name`)."""
    seed: int
    """The model seed."""

    @property
    def name(self) -> str:
        """``<strategy>-seed<seed>``: the lane's folder and MLflow run name."""
        return f"{self.strategy}-seed{self.seed}"


def lanes(cfg: ExperimentConfig) -> list[Lane]:
    """Every lane of a config, seeds outer."""
    return [Lane(s, seed) for seed in cfg.acquisition.seeds for s in cfg.acquisition.strategy_names]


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
    """Everything a pool run can reject before it starts: every strategy resolves with its
    parameters, the pool holds the budget, and the training set can place the RBF centres.
    Raises `ConfigError`."""
    for spec in cfg.acquisition.strategies:
        get_strategy(spec)
    for spec in cfg.acquisition.stop:
        rule = get_stop_rule(spec)
        labels, k = getattr(rule.params, "labels", None), cfg.acquisition.k
        if labels is not None and labels % k:
            raise ConfigError(f"acquisition.stop: budget labels {labels} is not a multiple of "
                              f"acquisition.k = {k}, so the lane would acquire past it; give "
                              f"labels: {labels // k * k or k}")
    check_budget(cfg, dataset)
    check_centres(cfg, len(dataset.train))


# ----------------------------------------------------------------------------- one round


def region_errors(model: IWAE, dataset: Dataset) -> dict[str, float]:
    """Test reconstruction MSE (decoder mean at the encoder mean; mean over points and
    coordinates), overall and per region when the data carry regions."""
    x = torch.as_tensor(dataset.test)
    with torch.no_grad():
        sq = (model.decoder_mean(model.encoder_means(x)) - x).pow(2).mean(-1)  # (M,)
    out = {"test_recon_error": float(sq.mean())}
    if dataset.test_region is not None and dataset.region_names:
        for label, name in dataset.region_names.items():
            sel = torch.as_tensor(dataset.test_region == label)
            if sel.any():
                out[f"test_recon_error_{name}"] = float(sq[sel].mean())
    return out


def pool_metrics(model: IWAE, dataset: Dataset, acquired: list[int]) -> dict[str, float]:
    """What the stopping rules read of the pool points not acquired yet: their highest MF
    (sqrt det G at z = m(x), paper eq. acqfct; ``pool_max_mf``, read by
    `geoal.stopping.MagnificationBelowThreshold`) and their mean negative IWAE bound
    (``pool_neg_bound``, K = 5, noise from a fixed generator so rounds compare)."""
    x = torch.as_tensor(dataset.pool[remaining(dataset, acquired)])
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        z = model.encoder_means(x)  # (P, d)
        mf = torch.cat([log_magnification_factor(model.embedding, part).exp() for part in z.split(4096)])
        bound = torch.cat([model.bound(part, 5, generator=g) for part in x.split(4096)])
    return {"pool_max_mf": float(mf.max()), "pool_neg_bound": float(-bound.mean())}


def fit_round(cfg: ExperimentConfig, dataset: Dataset, acquired: list[int], seed: int,
              init: IWAE | None = None) -> Fit:
    """Train on the training set ∪ acquired, calibrate α, τ; the test errors lead the metrics."""
    result = fit(cfg, training_set(dataset, acquired), seed, init)
    return replace(result, metrics={**region_errors(result.model, dataset), **result.metrics})


def round_seed(seed: int, round_: int) -> int:
    """Training seed of a round: the lane seed at round 0, derived afterwards (same for every
    strategy of a seed, so that strategies pair)."""
    return seed if round_ == 0 else derive_seed(seed, "round", round_)


def acquire(strategy: Strategy, model: IWAE, dataset: Dataset, acquired: list[int], k: int,
            generator: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
    """k pool points not acquired yet: their pool indices (k,) and scores (k,)."""
    left = remaining(dataset, acquired)
    if len(left) < k:
        raise ConfigError(f"acquisition.k = {k} but only {len(left)} pool points are left")
    idx, scores = strategy.select(model, torch.as_tensor(dataset.pool[left]), k, generator)
    return left[idx.numpy()], scores.numpy()


def provenance(dataset: Dataset, idx: np.ndarray, scores: np.ndarray, round_: int,
               lane: Lane) -> pd.DataFrame:
    """acquired.csv rows of the points ``idx`` (k,) acquired in ``round_`` by ``lane``."""
    frame = pd.DataFrame({"round": round_, "strategy": lane.strategy, "seed": lane.seed,
                          "pool_index": idx.astype(np.int64), "score": scores.astype(np.float64)})
    if dataset.pool_region is not None and dataset.region_names:
        frame["region"] = [dataset.region_names[int(v)] for v in dataset.pool_region[idx]]
    for d in range(dataset.dim):
        frame[f"x_{d}"] = dataset.pool[idx, d].astype(np.float64)
    return frame


# ----------------------------------------------------------------------------- a lane


@dataclass(frozen=True)
class LaneState:
    """Where a lane stands between rounds."""

    round: int
    """The next round to run (rounds 0 .. round − 1 are done)."""
    acquired: tuple[int, ...]
    """Pool indices acquired in rounds < ``round``, in acquisition order."""
    pending: tuple[int, ...] = ()
    """Pool indices acquired in round ``round`` before an interruption (reused, not re-acquired)."""
    fit: Fit | None = None
    """The fit of round ``round − 1`` (the warm start of round ``round``), when known."""
    stopped: bool = False
    """True when a stopping rule ended the lane after round ``round − 1``."""

    @classmethod
    def read(cls, store: RunStore, lane: Lane, cfg: ExperimentConfig, dataset: Dataset,
             round_zero: Fit) -> LaneState:
        """The state the lane's files describe (a new lane: round 0, nothing acquired).

        Raises:
            CheckpointError: the files belong to another lane or are inconsistent.
        """
        done, got = store.table(ROUNDS), store.table(ACQUIRED)
        _check_lane(store, done, got, lane, cfg.acquisition.k, cfg.acquisition.rounds)
        start = len(done)
        acquired = tuple(got[got["round"] < start]["pool_index"]) if len(got) else ()
        pending = tuple(got[got["round"] == start]["pool_index"]) if len(got) else ()
        prev = round_zero  # the warm start of the next round: needed only if one is left to run
        if 1 < start <= cfg.acquisition.rounds and cfg.acquisition.warm_start:
            prev = store.load_fit(start - 1, training_set(dataset, list(acquired[: -cfg.acquisition.k])))
        return cls(start, tuple(int(i) for i in acquired), tuple(int(i) for i in pending), prev,
                   _stopped(done))


def lane_round(cfg: ExperimentConfig, dataset: Dataset, strategy: Strategy, lane: Lane,
               store: RunStore, state: LaneState, round_zero: Fit,
               rules: list[StopRule] | None = None) -> tuple[dict[str, float], LaneState]:
    """Run round ``state.round`` of a lane (module docstring); its metrics and the next state.

    ``rules``: the lane's stopping rules (`geoal.stopping`); when one fires on the history up
    to this round, the round acquires nothing and names it in ``stopped_by``."""
    acq, r, t0 = cfg.acquisition, state.round, time.perf_counter()
    acquired = list(state.acquired)
    if r == 0:
        current = round_zero
    else:
        init = state.fit.model if acq.warm_start and state.fit is not None else None
        current, _ = store.fit_or_load(r, training_set(dataset, acquired), lambda: fit_round(
            cfg, dataset, acquired, round_seed(lane.seed, r), init))
    pool = pool_metrics(current.model, dataset, acquired)
    row = {"round": r, "strategy": lane.strategy, "seed": lane.seed, **current.record(), **pool}
    done = store.table(ROUNDS)
    history = pd.DataFrame([row]) if done.empty else pd.concat([done, pd.DataFrame([row])],
                                                               ignore_index=True)
    idx: list[int] = list(state.pending)  # acquired before an interruption: it did not stop
    stopped_by = "" if idx else next(
        (rule.name for rule in rules or [] if r < acq.rounds and rule.stop(history)), "")
    if r < acq.rounds and not idx and not stopped_by:
        gen = torch.Generator().manual_seed(derive_seed(lane.seed, "acquire", strategy.name, r))
        picks, scores = acquire(strategy, current.model, dataset, acquired, acq.k, gen)
        store.append(ACQUIRED, provenance(dataset, picks, scores, r, lane))
        idx = picks.tolist()
    metrics = {**current.record(), **pool, "round_seconds": time.perf_counter() - t0}
    row.update(round_seconds=metrics["round_seconds"], stopped_by=stopped_by)
    store.append(ROUNDS, pd.DataFrame([row]))
    log.info("  %-12s seed %d round %d/%d: test error %.4g, τ %.3g, α %.3g, n_train %d%s",
             lane.strategy, lane.seed, r, acq.rounds, metrics["test_recon_error"], metrics["tau"],
             metrics["alpha"], metrics["n_train"], f", stopped by {stopped_by}" if stopped_by else "")
    return metrics, LaneState(r + 1, tuple(acquired + idx), (), current, bool(stopped_by))


def run_lane(cfg: ExperimentConfig, dataset: Dataset, strategy: Strategy, lane: Lane,
             round_zero: Fit, store: RunStore,
             on_round: Callable[[int, dict[str, float]], None] | None = None) -> pd.DataFrame:
    """Rounds 0..R of one lane from the seed's shared round-0 fit, continuing what an
    interrupted call left in ``store``.

    Args:
        on_round: called with (round, metrics) after each round this call runs.

    Returns:
        rounds.csv as a frame: one row per round.

    Raises:
        CheckpointError: the lane's files belong to another lane or are inconsistent.
    """
    state = LaneState.read(store, lane, cfg, dataset, round_zero)
    done = state.round > cfg.acquisition.rounds or state.stopped
    if state.round:
        log.info("  %-12s seed %d: rounds 0..%d done in an earlier flow run%s", lane.strategy,
                 lane.seed, state.round - 1, "" if done else ", continuing")
    rules = [get_stop_rule(spec) for spec in cfg.acquisition.stop]
    while state.round <= cfg.acquisition.rounds and not state.stopped:
        stop.check()
        metrics, next_state = lane_round(cfg, dataset, strategy, lane, store, state, round_zero, rules)
        if on_round is not None:
            on_round(state.round, metrics)
        state = next_state
    return store.table(ROUNDS)


def _check_lane(store: RunStore, done: pd.DataFrame, got: pd.DataFrame, lane: Lane, k: int,
                rounds: int) -> None:
    """The files an earlier call left must be this lane's: rounds 0..n−1 finished, k distinct
    points acquired in each finished round < R, and k or none in round n (one append)."""
    def bad(why: str) -> CheckpointError:
        return CheckpointError(f"{store.folder}: {why}; move the folder away to start the lane afresh")

    for frame, name in ((done, "rounds.csv"), (got, "acquired.csv")):
        if len(frame) and (set(frame["strategy"]) != {lane.strategy} or set(frame["seed"]) != {lane.seed}):
            raise bad(f"{name} belongs to another lane (expected {lane.strategy}, seed {lane.seed})")
    if len(done) and done["round"].tolist() != list(range(len(done))):
        raise bad("rounds.csv does not list rounds 0, 1, … in order")
    counts = got.groupby("round").size().to_dict() if len(got) else {}
    stopped = _stopped(done)
    full = range(min(len(done) - int(stopped), rounds))
    if stopped and (counts.get(len(done) - 1) or any(r >= len(done) for r in counts)):
        raise bad("acquired.csv holds points of rounds after the lane stopped")
    if (any(counts.get(r) != k for r in full)
            or any(r not in full and (r != len(done) or c != k) for r, c in counts.items())
            or (len(got) and not got["pool_index"].is_unique)):
        raise bad(f"acquired.csv does not hold k = {k} distinct points per finished round")


def _stopped(done: pd.DataFrame) -> bool:
    """Whether rounds.csv ``done`` ends with a round a stopping rule ended the lane after."""
    return bool(len(done)) and "stopped_by" in done and bool(named(done["stopped_by"]).iloc[-1])
