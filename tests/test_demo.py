"""Smoke run of the demo entry point on a tiny budget (the real command, in a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from geoal.config_loader import load_config
from geoal.experiments import experiment
from geoal.geometry import log_magnification_factor
from geoal.model import load_model

TINY = ["--set", "train.warmup_steps=60", "--set", "train.rbf_steps=60",
        "--set", "model.encoder_hidden=32", "--set", "model.decoder_hidden=32",
        "--set", "model.n_centres=16", "--set", "data.n_train=600"]


#: The config's own threshold rule, not the paper's mean + std: the demo's τ must follow it.
QUANTILE = ["--set", "calibration.threshold=quantile", "--set", "calibration.threshold_quantile=0.9"]


def test_demo_writes_its_figures_model_and_summary(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "geoal.cli", "demo", "configs/toy-quick.yaml", "--out", str(out),
         *TINY, *QUANTILE],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    for name in ("reconstructions.png", "latent_mf.png", "mf_profile.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["alpha_residual"] <= 1e-3 and summary["tau"] > 0
    model, meta = load_model(out / "model.pt")
    assert meta["alpha"] == summary["alpha"] and float(model.rbf.alpha) == summary["alpha"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folder left
    # τ is the 0.9 quantile of the saved model's MF over its training latents
    cfg = load_config("configs/toy-quick.yaml", [a for a in TINY + QUANTILE if a != "--set"])
    x = torch.as_tensor(experiment(cfg).dataset().train)
    with torch.no_grad():
        mf = log_magnification_factor(model.embedding, model.encoder_means(x)).exp()  # float64
    assert summary["tau_rule"] == "quantile"
    assert summary["tau"] == pytest.approx(float(torch.quantile(mf, 0.9)), rel=1e-6)
    assert summary["tau_mean_std"] == pytest.approx(float(mf.mean() + mf.std(correction=0)), rel=1e-6)
