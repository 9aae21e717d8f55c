"""Two-phase training: it learns, it is deterministic, the RBF switch does not collapse,
failed trainings are retried, and models round-trip through a file."""

from __future__ import annotations

import logging
import sys

import pytest
import torch

from geoal.model import CheckpointError, load_model, reconstruction_error, save_model, train_iwae
from tests.conftest import tiny_config


def test_training_lowers_the_negative_bound(trained_toy):
    result, _ = trained_toy
    warm = [h["neg_bound"] for h in result.history if h["phase"] == "warmup"]
    rbf = [h["neg_bound"] for h in result.history if h["phase"] == "rbf"]
    assert warm[-1] < warm[0] - 1.0
    assert rbf[-1] < warm[0] - 1.0


def test_switch_to_rbf_does_not_collapse(trained_toy):
    """Collapse = ψ at ζ on the data and a reconstruction no better than the data mean."""
    result, x = trained_toy
    model = result.model
    assert model.variance == "rbf" and not result.failed
    z = model.encoder_means(x)
    psi = model.rbf(z)  # (N, D)
    assert float(psi.detach().median()) > 10 * model.rbf.zeta
    assert reconstruction_error(model, x) < 0.1 * float(x.var(0).mean())


def test_same_seed_same_weights(toy_data):
    x = torch.as_tensor(toy_data.train[:600])
    cfg = tiny_config(warmup_steps=30, rbf_steps=30, centre_refresh_every=10)
    a, b = train_iwae(cfg, x, seed=7), train_iwae(cfg, x, seed=7)
    c = train_iwae(cfg, x, seed=8)
    sa, sb, sc = a.model.state_dict(), b.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_failed_training_is_retried_and_reported(toy_data, caplog):
    x = torch.as_tensor(toy_data.train[:300])
    cfg = tiny_config(warmup_steps=5, rbf_steps=5, failure_mse_ratio=1e-9, max_retries=2)
    with caplog.at_level(logging.WARNING, logger="geoal.model.training"):
        result = train_iwae(cfg, x, seed=1)
    assert result.attempts == 3 and result.failed
    assert sum("training failed" in r.message for r in caplog.records) == 3


def test_save_load_round_trip(trained_toy, tmp_path):
    result, x = trained_toy
    path = save_model(result.model, tmp_path / "m.pt", meta={"tau": 1.5})
    model, meta = load_model(path)
    assert meta == {"tau": 1.5} and model.variance == "rbf"
    z = torch.randn(50, 2)
    torch.testing.assert_close(model.embedding(z), result.model.embedding(z), rtol=0, atol=0)


def test_corrupt_model_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(CheckpointError, match="not a readable geoal model"):
        load_model(bad)
    with pytest.raises(CheckpointError, match="no such model file"):
        load_model(tmp_path / "missing.pt")


def test_the_progress_bar_counts_a_phases_steps_and_follows_ci(toy_data, capsys, monkeypatch):
    """The bar runs over the optimiser steps of each phase (not restarting every epoch of the
    few-batch data); auto mode shows it only in a terminal without CI=true."""
    from geoal.model.training import show_progress

    x = torch.as_tensor(toy_data.train[:600])  # 4 batches per epoch
    train_iwae(tiny_config(warmup_steps=30, rbf_steps=20, progress_bar=True), x)
    out = capsys.readouterr()
    text = (out.out + out.err).replace("\r", "\n")
    assert "training (warmup)" in text and "30/30" in text
    assert "training (rbf)" in text and "20/20" in text
    assert "Epoch" not in text
    assert show_progress(True) and not show_progress(False)
    monkeypatch.setenv("CI", "true")
    assert not show_progress(None)  # CI=true: quiet whatever the terminal
    monkeypatch.setenv("CI", "")
    assert show_progress(None) == sys.stderr.isatty()


def test_a_stop_request_ends_training_at_its_next_step(toy_data):
    """`geoal.stop.request` (what a SIGTERM or Ctrl-C of the command sends the task threads)
    ends a training in another thread after one step, with `Interrupted`, not at its end."""
    import threading

    from geoal import stop

    x = torch.as_tensor(toy_data.train)
    cfg = tiny_config(warmup_steps=100_000)  # minutes if it ran to the end
    outcome: dict = {}

    def train() -> None:
        try:
            train_iwae(cfg, x)
        except stop.Interrupted as err:
            outcome["err"] = err

    stop.request()
    try:
        worker = threading.Thread(target=train)
        worker.start()
        worker.join(timeout=60)
        assert not worker.is_alive() and isinstance(outcome.get("err"), stop.Interrupted)
    finally:
        stop.clear()
    assert not stop.requested()


def test_pca_scores_recover_a_linear_plane():
    from geoal.model.training import pca_scores

    g = torch.Generator().manual_seed(0)
    p = torch.randn(2000, 2, generator=g) * torch.tensor([3.0, 1.0])  # two distinct variances
    basis, _ = torch.linalg.qr(torch.randn(10, 2, generator=g))  # (10, 2) orthonormal
    x = p @ basis.T + 5.0 + 1e-3 * torch.randn(2000, 10, generator=g)
    s = pca_scores(x, 2)
    assert torch.allclose(s.std(0), torch.ones(2), atol=1e-4)  # whitened, like the prior
    for k in range(2):  # each score is its generating coordinate, up to sign and scale
        corr = torch.corrcoef(torch.stack([s[:, k], p[:, k]]))[0, 1]
        assert abs(float(corr)) > 0.9999


def test_pca_init_starts_the_encoder_on_the_principal_plane(toy_data):
    import lightning as L

    from geoal.model import IWAE
    from geoal.model.training import pca_init, pca_scores

    x = torch.as_tensor(toy_data.train)
    cfg = tiny_config(init="pca", init_steps=400)
    torch.manual_seed(0)
    model = IWAE(cfg.model)
    target = pca_scores(x, 2)
    before = float(((model.encoder_means(x) - target) ** 2).mean())
    history: list[dict] = []
    pca_init(model, cfg.train, x, 0, history, L.Fabric(accelerator="cpu", devices=1))
    after = float(((model.encoder_means(x) - target) ** 2).mean())
    assert after < 0.05 * before and after < 0.05  # unit-variance scores: 5 % of their variance
    assert history and history[0]["phase"] == "init"
    with torch.no_grad():
        recon = float(((model.decoder_mean(target) - x) ** 2).mean())
    assert recon < 0.5 * float(x.var(0).mean())  # the decoder mean inverts the scores


def test_restarts_keep_the_training_with_the_highest_bound(toy_data):
    from geoal.model.training import training_bound

    x = torch.as_tensor(toy_data.train)
    cfg = tiny_config(restarts=2)
    result = train_iwae(cfg, x, seed=3)
    assert len(result.restart_bounds) == 2 and result.restart_bounds[0] != result.restart_bounds[1]
    assert result.restart == max(range(2), key=lambda r: result.restart_bounds[r])
    # the kept model is the one that scored that bound (same noise for every restart)
    kept = training_bound(result.model, x, cfg.train.n_importance, 3)
    assert kept == pytest.approx(max(result.restart_bounds), rel=1e-5)
    single = train_iwae(tiny_config(), x, seed=3)  # restart 0 is the single training
    assert training_bound(single.model, x, cfg.train.n_importance, 3) == pytest.approx(
        result.restart_bounds[0], rel=1e-6)
    assert single.restart == 0 and len(single.restart_bounds) == 1


def test_steps_scale_data_keeps_the_epochs_of_round_zero(toy_data):
    from geoal.fit import fit, scaled_steps

    base = tiny_config(warmup_steps=30, rbf_steps=20, max_retries=0)
    cfg = base.model_copy(update={"train": base.train.model_copy(update={"steps_scale": "data"})})
    grown = scaled_steps(cfg, 1500, 1000)
    assert (grown.train.warmup_steps, grown.train.rbf_steps) == (45, 30)
    assert scaled_steps(cfg, 1000, 1000) is cfg and scaled_steps(cfg, 1500, None) is cfg
    assert scaled_steps(base, 1500, 1000) is base  # fixed: the paper's budget in every round
    x = torch.as_tensor(toy_data.train[:750])
    done = fit(cfg, x, seed=0, n_initial=500)
    assert done.metrics["train_steps"] == 75.0  # (30 + 20) × 750 / 500


def test_demo_repeats_train_on_each_demonstration_k_times_and_keep_the_recorded_latents(toy_data):
    from geoal.fit import fit, repeated

    x = torch.as_tensor(toy_data.train[:700])
    rows = repeated(x, 500, 3)  # the initial 500 once, the 200 demonstrated rows three times
    assert rows.shape == (500 + 3 * 200, x.shape[1])
    assert torch.equal(rows[:700], x) and torch.equal(rows[700:900], x[500:])
    assert torch.equal(rows[900:], x[500:])
    assert repeated(x, None, 3) is x and repeated(x, 500, 1) is x and repeated(x, 700, 3) is x
    base = tiny_config(warmup_steps=30, rbf_steps=20, max_retries=0)
    cfg = base.model_copy(update={"train": base.train.model_copy(update={"demo_repeats": 3})})
    done = fit(cfg, x, seed=0, n_initial=500)
    assert done.latents.shape == (700, 2)  # α, τ and the latents: each recorded row once
    assert torch.allclose(done.latents, done.model.encoder_means(x))
    plain = fit(base, x, seed=0, n_initial=500)
    assert not torch.equal(plain.latents, done.latents)  # the repeats changed the training
