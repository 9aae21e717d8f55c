"""The pool bookkeeping, the comparison statistics, the MLflow tracker, warm starts."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.exceptions import MlflowException

from geoal import report, tracking
from geoal.config import AcquisitionConfig, ConfigError
from geoal.pool import check_budget, region_errors, remaining, training_set
from geoal.tracking import Tracker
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


def _rounds(curves: dict[tuple[str, int], list[float]]) -> pd.DataFrame:
    rows = [{"strategy": s, "seed": seed, "round": r, "test_recon_error": e}
            for (s, seed), errs in curves.items() for r, e in enumerate(errs)]
    return pd.DataFrame(rows)


def test_auc_is_the_mean_height_of_the_curve():
    assert report.auc(np.array([4.0, 2.0, 0.0])) == pytest.approx(2.0)
    assert report.auc(np.array([1.0, 1.0, 1.0, 1.0])) == pytest.approx(1.0)
    assert report.auc(np.array([3.0, 1.0])) == pytest.approx(2.0)


def test_paired_ratios_are_per_seed():
    rounds = _rounds({("mf", 0): [1.0, 0.5], ("random", 0): [1.0, 1.0],
                      ("mf", 1): [2.0, 2.0], ("random", 1): [1.0, 1.0]})
    table = report.comparison(rounds).set_index("strategy")
    # AUC: mf 0.75 and 2.0, random 1.0 and 1.0 → ratios 0.75, 2.0 → geometric mean sqrt(1.5)
    assert table.loc["mf", "auc_ratio_random"] == pytest.approx(np.sqrt(1.5))
    assert table.loc["mf", "auc_log_ratio_std_random"] == pytest.approx(
        np.std(np.log([0.75, 2.0]), ddof=1))
    assert table.loc["mf", "wins_random"] == "1/2"
    assert table.loc["random", "auc_ratio_random"] == pytest.approx(1.0)
    assert table.loc["mf", "final_mean"] == pytest.approx(1.25)
    pw = report.pairwise(rounds)
    assert len(pw) == 2 and set(pw["wins"]) == {1}
    assert "| mf |" in report.markdown(table.reset_index())


def test_across_runs_pairs_within_a_run_and_counts_a_rerun_once():
    """Run A (config a, seed 0), its rerun A' (same config: an identical copy) and run B
    (config b, seed 0): A' is dropped, the ratios pair mf with random inside A and inside B."""
    a = _rounds({("mf", 0): [1.0, 0.5], ("random", 0): [1.0, 1.0]})
    b = _rounds({("mf", 0): [2.0, 2.0], ("random", 0): [1.0, 1.0]})
    runs = [a.assign(parent_run_id="A" * 8, config_digest="a", start_time=1),
            a.assign(parent_run_id="C" * 8, config_digest="a", start_time=3),  # the rerun
            b.assign(parent_run_id="B" * 8, config_digest="b", start_time=2)]
    table = report.across_runs(pd.concat(runs, ignore_index=True)).set_index("strategy")
    assert table.loc["mf", "runs"] == 2 and table.loc["mf", "lanes"] == 2
    assert table.loc["mf", "auc_ratio_random"] == pytest.approx(np.sqrt(0.75 * 2.0))
    assert table.loc["mf", "wins_random"] == "1/2"
    assert table.loc["mf", "final_mean"] == pytest.approx(1.25)
    assert list(table.index) == ["random", "mf"]  # by AUC: random 1.0, mf 1.375


def test_tracker_round_trips_runs_metrics_and_files(tmp_path, sqlite_store):
    uri = sqlite_store(tmp_path / "store" / "mlflow.db")
    tr = Tracker("exp", uri)
    assert Tracker("exp", uri).experiment_id == tr.experiment_id  # found, not duplicated
    parent = tr.start_parent("p", {"a": {"b": 1, "c": [1, 2]}, "name": "exp"})
    child = tr.start_child(parent, "mf-seed3", {"strategy": "mf", "seed": 3})
    for step in range(4):
        tr.log_metrics(child, {"err": 1.0 / (step + 1), "bad": float("nan")}, step=step)
    tr.end(child)
    tr.end(parent)
    assert tr.metric_history(child, "err") == [(s, 1.0 / (s + 1)) for s in range(4)]
    assert tr.metric_history(child, "bad") == []  # non-finite values are not logged
    (run,) = tr.children(parent)
    assert run.data.tags["strategy"] == "mf" and run.data.tags["seed"] == "3"
    assert run.info.status == "FINISHED"
    prun = tr.client.get_run(parent)
    assert prun.data.params["a.b"] == "1" and prun.data.params["a.c"] == "[1, 2]"
    folder = tr.artifact_dir(parent)
    assert (folder / "config.yaml").read_text().startswith("a:")
    assert str(folder).startswith(str(tmp_path / "store" / "artifacts"))


def test_writes_retry_while_the_database_is_locked(monkeypatch):
    calls = []
    monkeypatch.setattr(tracking.time, "sleep", lambda s: None)

    @tracking._retry
    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise MlflowException("(sqlite3.OperationalError) database is locked")
        return "ok"

    assert flaky() == "ok" and len(calls) == 3

    @tracking._retry
    def broken():
        raise MlflowException("RESOURCE_DOES_NOT_EXIST")

    with pytest.raises(MlflowException, match="RESOURCE"):
        broken()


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
