"""The pool bookkeeping, the comparison statistics, the MLflow tracker, warm starts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoal.config import AcquisitionConfig, ConfigError
from geoal.pool import check_budget, region_errors, remaining, training_set
from tests.conftest import tiny_config


def test_acquired_points_leave_the_pool_and_join_the_training_set_once(toy_data):
    acquired = [5, 17, 3, 599, 42]
    x = training_set(toy_data, acquired)
    left = remaining(toy_data, acquired)
    assert len(x) == len(toy_data.train) + 5
    np.testing.assert_array_equal(x[: len(toy_data.train)].numpy(), toy_data.train)
    np.testing.assert_array_equal(x[len(toy_data.train):].numpy(), toy_data.pool[acquired])
    assert len(left) == len(toy_data.pool) - 5 and not set(left) & set(acquired)
    assert sorted([*left, *acquired]) == list(range(len(toy_data.pool)))  # none lost
    assert len(training_set(toy_data, [])) == len(toy_data.train)


def test_a_budget_larger_than_the_pool_is_a_config_error(toy_data):
    cfg = tiny_config().model_copy(update={"acquisition": AcquisitionConfig(k=100, rounds=7)})
    with pytest.raises(ConfigError, match="need 700 pool points, the pool has 600"):
        check_budget(cfg, toy_data)


def test_test_errors_per_region_average_to_the_overall_error(trained_toy, toy_data):
    result, _ = trained_toy
    errs = region_errors(result.model, toy_data)
    share = np.bincount(toy_data.test_region, minlength=3) / len(toy_data.test)
    regions = [errs["test_recon_error_rest"], errs["test_recon_error_missing"],
               errs["test_recon_error_transition"]]
    assert errs["test_recon_error"] == pytest.approx(float(share @ np.array(regions)), rel=1e-5)
    assert errs["test_recon_error_missing"] > errs["test_recon_error_rest"]  # the gap is unseen


def test_a_warm_start_keeps_what_the_model_learned(trained_toy):
    from geoal.model import reconstruction_error, train_iwae

    result, x = trained_toy
    before = {k: v.clone() for k, v in result.model.state_dict().items()}
    cfg = tiny_config(rbf_steps=40, warmup_steps=40)
    warm = train_iwae(cfg, x, seed=1, init=result.model)
    cold = train_iwae(cfg.model_copy(update={"train": cfg.train.model_copy(update={"max_retries": 0})}),
                      x, seed=1)
    assert warm.history[0]["phase"] == "rbf" and all(h["phase"] == "rbf" for h in warm.history)
    # 40 RBF steps from the trained model stay near it; 40 + 40 from scratch are far behind
    assert warm.history[-1]["neg_bound"] < cold.history[-1]["neg_bound"] - 0.5
    assert warm.recon_mse < 1.5 * result.recon_mse
    assert reconstruction_error(warm.model, x) == pytest.approx(warm.recon_mse)
    after = result.model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # the init is left untouched


def test_a_warm_start_of_both_phases_keeps_the_latent_layout(trained_toy):
    """``train.warm_phases: both``: the warm-up phase (global σ), then a new RBF head and its
    phase, from the trained model's means and without ``train.init`` — its latents stay where
    the trained model put them; trained from scratch on the same seed they do not."""
    from geoal.model import train_iwae

    result, x = trained_toy
    before = {k: v.clone() for k, v in result.model.state_dict().items()}
    cfg = tiny_config(rbf_steps=40, warmup_steps=40, warm_phases="both", init="pca", max_retries=0)
    warm = train_iwae(cfg, x, seed=1, init=result.model)
    cold = train_iwae(cfg, x, seed=1)
    assert [h["phase"] for h in warm.history] == [h["phase"] for h in cold.history if h["phase"] != "init"]
    assert {h["phase"] for h in warm.history} == {"warmup", "rbf"} and warm.model.variance == "rbf"
    z = result.model.encoder_means(x)
    spread = (z - z.mean(0)).norm(dim=1).mean()
    moved = {name: float((r.model.encoder_means(x) - z).norm(dim=1).mean() / spread)
             for name, r in (("warm", warm), ("cold", cold))}
    assert moved["warm"] < 0.3 < moved["cold"], moved  # measured: 0.09 and 1.36
    assert warm.recon_mse < 1.5 * result.recon_mse
    after = result.model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # the init is left untouched


@pytest.mark.parametrize("warm_std", [None, 0.3])
def test_a_warm_start_fixes_its_own_warm_up_std(trained_toy, warm_std):
    """``train.warm_warmup_std``: a warm-started training of both phases holds the global σ at
    that value through its warm-up (the RBF phase leaves it), and at ``warmup_std`` without it;
    a training from scratch always uses ``warmup_std``."""
    from geoal.model import train_iwae

    result, x = trained_toy
    cfg = tiny_config(rbf_steps=20, warmup_steps=20, warm_phases="both", warmup_std=0.5,
                      warm_warmup_std=warm_std, max_retries=0)
    warm = train_iwae(cfg, x, seed=1, init=result.model)
    cold = train_iwae(cfg, x, seed=1)
    expected = 0.5 if warm_std is None else warm_std
    torch.testing.assert_close(warm.model.log_std_global.exp(),
                               torch.full_like(warm.model.log_std_global, expected))
    torch.testing.assert_close(cold.model.log_std_global.exp(),
                               torch.full_like(cold.model.log_std_global, 0.5))
