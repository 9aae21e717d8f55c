"""The demo: train the toy model, calibrate α, compute τ (`geoal.fit.fit`: the config's
calibration rule, as a run's round 0), and draw what the model learned.

Writes to one folder (atomically: a temporary sibling is filled, then swapped in):
    reconstructions.png   training data, their reconstructions and the test data
    latent_mf.png         log MF over the latent space with the training latents and a geodesic
    mf_profile.png        MF along that geodesic, with τ
    model.pt              the trained model (`geoal.model.load_model`)
    summary.json          config, α calibration, τ (the config's rule, and the paper's
                          mean + std beside it), errors, timings
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from geoal import plots
from geoal.config import ExperimentConfig
from geoal.data import Dataset
from geoal.data.toy import CLUSTERS
from geoal.errors import ConfigError
from geoal.fit import fit
from geoal.geometry import geodesic, log_magnification_factor, log_mf_grid
from geoal.model import reconstruction_error, save_model
from geoal.store import save_figures

log = logging.getLogger(__name__)


def demo_end_points(model, dataset: Dataset, z_train: torch.Tensor):
    """End points of the demo's geodesic: for the toy data, the latents of the two cluster
    centres (the transition between them); otherwise the training latents at both ends of the
    first principal axis."""
    if dataset.train_region is not None and dataset.dim == 2:
        z = model.encoder_means(torch.as_tensor(CLUSTERS, dtype=torch.float32))
        return z[0], z[1]
    centred = z_train - z_train.mean(0)
    axis = torch.linalg.svd(centred, full_matrices=False).Vh[0]
    proj = centred @ axis
    return z_train[proj.argmin()], z_train[proj.argmax()]


def run_demo(cfg: ExperimentConfig, dataset: Dataset, out: Path) -> dict:
    """Train, calibrate, draw; write everything into ``out``. Returns the summary."""
    if cfg.model.z_dim != 2:
        raise ConfigError(f"model.z_dim: the demo draws a 2-D latent map, got {cfg.model.z_dim}; "
                          "use --set model.z_dim=2")
    t0 = time.perf_counter()
    x_train = torch.as_tensor(dataset.train)
    x_test = torch.as_tensor(dataset.test)
    log.info("training on %d points (%d + %d steps)...", len(x_train),
             cfg.train.warmup_steps, cfg.train.rbf_steps)
    result = fit(cfg, x_train, cfg.seed)  # train, calibrate α, τ by cfg.calibration's rule
    model, z_train, m = result.model, result.latents, result.metrics  # z_train (N, 2)
    tau = result.tau
    with torch.no_grad():
        log_mf_train = log_magnification_factor(model.embedding, z_train)  # (N,)
        grid = log_mf_grid(model.embedding, z_train)
        recon = model.decoder_mean(z_train)

    z0, z1 = demo_end_points(model, dataset, z_train)
    geo = geodesic(model.embedding, z0, z1, latents=z_train)

    summary = {
        "config": cfg.model_dump(mode="json"),
        "train_seconds": round(m["train_seconds"], 2),
        "attempts": int(m["attempts"]),
        "training_failed": bool(m["training_failed"]),
        "train_recon_mse": m["train_recon_mse"],
        "test_recon_mse": reconstruction_error(model, x_test),
        "final_train_neg_bound": m["train_neg_bound"],
        "alpha": result.alpha,
        "alpha_residual": m["alpha_residual"],
        "tau": tau,
        "tau_rule": cfg.calibration.threshold,
        "tau_mean_std": m["tau_mean_std"],
        "mf_train_median": float(log_mf_train.exp().median()),
        "geodesic": {
            "z0": z0.tolist(), "z1": z1.tolist(), "method": geo.method, "length": geo.length,
            "start_length": geo.start_length, "max_mf": geo.max_mf, "max_mf_over_tau": geo.max_mf / tau,
            "mf_spacing": geo.mf_spacing, "seconds": round(geo.seconds, 3),
        },
    }
    figures = {
        "reconstructions.png": plots.reconstructions(
            dataset.train, recon.numpy(), dataset.test,
            title=f"{cfg.name}: training data and reconstructions"),
        "latent_mf.png": plots.latent_mf_map(
            grid, z_train,
            curves=[geo.points.numpy()], curve_labels=["geodesic"],
            title=f"{cfg.name}: log MF, training latents, a geodesic"),
        "mf_profile.png": plots.mf_profile(
            geo.t.numpy(), geo.mf.numpy(), tau, labels=["geodesic"],
            title=f"{cfg.name}: MF along the geodesic (spacing {geo.mf_spacing:.2g})"),
    }
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    _write_folder(out, figures, model, summary)
    log.info("wrote %s (train %.1f s, α = %.4g, τ = %.4g, test MSE %.4g)",
             out, m["train_seconds"], result.alpha, tau, summary["test_recon_mse"])
    return summary


def _write_folder(out: Path, figures: dict, model, summary: dict) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        save_figures(tmp, figures)
        save_model(model, tmp / "model.pt", meta={"tau": summary["tau"], "alpha": summary["alpha"]})
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, default=_plain))
        if out.exists():
            old = out.with_name(f".{out.name}-old")
            shutil.rmtree(old, ignore_errors=True)
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value)}")
