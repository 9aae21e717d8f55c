"""Shared by the benchmarks: the trained toy model (trained once, cached under outputs/bench/)."""

from __future__ import annotations

import time

import torch

from geoal import settings
from geoal.config import load_config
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
