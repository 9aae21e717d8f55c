"""Shared by the benchmarks: the trained toy model (trained once, cached under outputs/bench/),
a stream config's round 0 trained afresh, a saved round at another α, the per-seed tables."""

from __future__ import annotations

import dataclasses
import time

import torch

from geoal import settings
from geoal.config_loader import load_config
from geoal.data import make_toy
from geoal.model import calibrate_alpha, load_model, save_model, train_iwae, with_alpha

CACHE = settings.OUTPUTS_DIR / "bench" / "toy-model.pt"


def toy_model():
    """(model, training latents) of configs/toy-quick.yaml, α calibrated."""
    cfg = load_config(settings.PROJECT_ROOT / "configs" / "toy-quick.yaml")
    ds = make_toy(cfg.data.n_train, cfg.data.n_test, cfg.data.n_pool, cfg.data.noise, cfg.data.seed)
    x = torch.as_tensor(ds.train)
    if CACHE.exists():
        model, _ = load_model(CACHE)
    else:
        model = train_iwae(cfg, x).model
        model = with_alpha(model, calibrate_alpha(model, model.encoder_means(x), cfg.calibration).alpha)
        save_model(model, CACHE)
    for p in model.parameters():
        p.requires_grad_(False)
    return model, model.encoder_means(x)


def best_of(fn, repeats: int = 3) -> float:
    """The fastest of ``repeats`` wall times of ``fn()``, in seconds."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def stream_fit(name: str):
    """(config, round-0 `Fit`, anchor latents (A, d)) of configs/<name>.yaml, seed 0: trained,
    calibrated and saved under outputs/bench/ once, read back after that."""
    import json

    from geoal.experiments import experiment
    from geoal.fit import Fit, fit

    cfg = load_config(settings.PROJECT_ROOT / "configs" / f"{name}.yaml")
    exp = experiment(cfg)
    x = torch.as_tensor(exp.initial_data(), dtype=torch.float32)
    path = settings.OUTPUTS_DIR / "bench" / f"{name}-round0.pt"
    if path.exists():
        model, meta = load_model(path)
        result = Fit.from_record(model, model.encoder_means(x), meta["metrics"])
    else:
        result = fit(cfg, x, cfg.seed)
        save_model(result.model, path, meta={"metrics": json.loads(json.dumps(result.record()))})
    for p in result.model.parameters():
        p.requires_grad_(False)
    anchors = result.model.encoder_means(torch.as_tensor(exp.oracle.anchor_observations()))
    return cfg, result, anchors


def round_zero_fit(config: str, seed: int, sets: list[str] = (), threads: int | None = None):
    """(config, experiment, initial data x0 (N, D), round 0's `Fit`) of the stream config at
    ``config`` on ``seed``, trained afresh as the loop's round 0 (`geoal.stream.initial_fit`,
    nothing saved), at ``threads`` torch threads (default: the config's)."""
    from geoal.experiments import experiment
    from geoal.stream import initial_fit

    cfg = load_config(config, [*sets, f"seed={seed}"])
    exp = experiment(cfg)
    torch.set_num_threads(threads or cfg.torch_threads or torch.get_num_threads())
    x0 = exp.initial_data()
    return cfg, exp, x0, initial_fit(cfg, torch.as_tensor(x0, dtype=torch.float32), seed)


def at_alpha(fit_, cfg, n_initial: int, alpha: float):
    """``fit_`` with its model's RBF α (paper eq. upal) set to ``alpha`` (in place) and τ
    recomputed under it (`geoal.fit.tau_of`; the first ``n_initial`` latents the initial data):
    the model a run with the matching ``calibration.alpha_scale`` decides with, α being set after
    training."""
    from geoal.fit import tau_of

    model = with_alpha(fit_.model, alpha)
    return dataclasses.replace(fit_, alpha=float(model.rbf.alpha),  # as `geoal.fit.fit` records it
                               tau=tau_of(model, fit_.latents, cfg, n_initial)[0])


def run_rounds(run_id: str, script: str):
    """A stream run's config (dict) and rounds table, from the MLflow store of
    ``MLFLOW_TRACKING_URI`` and the run's folder under ``GEOAL_OUTPUTS``; exits naming the run
    when its folder is missing."""
    from geoal import runs, tracking
    from geoal.store import RunStore

    cfg = tracking.run_config(settings.mlflow_tracking_uri(), run_id) or {}
    folder = runs.folder_of(settings.OUTPUTS_DIR, run_id)
    if folder is None:
        raise SystemExit(f"{script}: no folder of run {run_id} under {settings.OUTPUTS_DIR}")
    return cfg, RunStore(folder).table("rounds")


def rule_of(cfg: dict) -> str:
    """The rule that decided a stream run (``stream.decision``; ``mf`` before it existed)."""
    spec = cfg.get("stream", {}).get("decision", "mf")
    return spec if isinstance(spec, str) else str(spec["name"])


def ratio_key(rounds, pair: str) -> str:
    """The rounds-table column of the deciding rule's ratio for ``pair`` (``ratio_<pair>``),
    or the paper's ``max_mf_over_tau_<pair>`` in a table that has none."""
    return f"ratio_{pair}" if f"ratio_{pair}" in rounds else f"max_mf_over_tau_{pair}"


def wall_seconds(run_id: str) -> float | None:
    """The parent run's wall time in the MLflow store."""
    from geoal import tracking

    return tracking.run_seconds(settings.mlflow_tracking_uri(), run_id)


def verdict(run_id: str, rounds, before: bool, after: bool, stopped: bool) -> dict:
    """The columns every per-seed table ends with: retrainings, whether the loop stopped by
    itself, the two patterns, training and wall seconds."""
    wall = wall_seconds(run_id)
    return {"retrainings": int(rounds.iloc[-1]["round"]), "stopped itself": stopped,
            "before ok": before, "after ok": after,
            "train s": round(float(rounds["train_seconds"].sum())),
            "wall s": None if wall is None else round(wall)}


def seed_main(summary) -> None:
    """A per-seed script's entry: ``summary(run_id)`` of every run id on the command line."""
    import sys

    seed_table([summary(r) for r in sys.argv[1:]])


def seed_table(rows: list[dict]) -> None:
    """Print per-seed rows (each with ``before ok`` and ``after ok``) and the counts."""
    import pandas as pd

    from geoal.report import markdown

    table = pd.DataFrame(rows)
    print(markdown(table, digits=3))
    print(f"\nbefore as the paper: {int(table['before ok'].sum())}/{len(table)}; "
          f"after as the paper: {int(table['after ok'].sum())}/{len(table)}")
