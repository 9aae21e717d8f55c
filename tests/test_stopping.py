"""Stopping rules on constructed lane histories whose right stopping round is known, judged
after the fact by the report, and ending a real lane of the pool loop (which a rerun leaves
ended)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from geoal.config import AcquisitionConfig, ConfigError
from geoal.experiments.toy import Toy
from geoal.pool import Lane, check_run, fit_round, run_lane
from geoal.report import comparison, lane_summary, stopping
from geoal.stopping import first_stop, get_stop_rule
from geoal.store import ACQUIRED, ROUNDS, RunStore
from tests.conftest import tiny_config


def history(**columns) -> pd.DataFrame:
    """A lane's rounds 0..R: k = 10 labels per round, τ = 1 unless given."""
    n = len(next(iter(columns.values())))
    base = {"round": np.arange(n), "strategy": "mf", "seed": 0, "n_train": 100 + 10 * np.arange(n),
            "tau": np.ones(n), "test_recon_error": np.linspace(1, 0.5, n),
            "pool_max_mf": np.full(n, 5.0), "pool_neg_bound": np.linspace(10, 5, n)}
    return pd.DataFrame({**base, **columns})


def test_mf_stops_at_the_first_round_without_a_pool_point_above_tau():
    h = history(pool_max_mf=[3.0, 2.0, 1.5, 0.8, 0.5, 0.4], tau=[1.0] * 6)
    assert first_stop(get_stop_rule("mf"), h) == 3
    assert first_stop(get_stop_rule("mf"), history(pool_max_mf=[3.0] * 6)) is None


@pytest.mark.parametrize(("bound", "m", "expected"), [
    ([10, 8, 7, 6.99, 6.98, 6.5], 2, 4),   # r = 4: best of rounds 3–4 (6.98) not 1 % below 7
    ([10, 8, 7, 6.99, 6.98, 6.5], 3, None),  # three flat rounds never happen before R
    ([10, 9, 8, 7, 6, 5], 2, None),        # always falling
    ([10, 11, 12, 9, 9, 9], 2, 2),         # rising after round 0 is no improvement either
])
def test_plateau_stops_after_m_rounds_without_a_relative_improvement(bound, m, expected):
    rule = get_stop_rule({"name": "plateau", "rounds": m, "tolerance": 0.01})
    assert first_stop(rule, history(pool_neg_bound=bound)) == expected
    by_test = get_stop_rule({"name": "plateau", "metric": "test_recon_error", "rounds": m})
    assert first_stop(by_test, history(test_recon_error=bound)) == expected


def test_a_label_budget_stops_when_it_is_spent():
    h = history(pool_max_mf=[5.0] * 8)
    assert first_stop(get_stop_rule({"name": "budget", "labels": 30}), h) == 3
    assert first_stop(get_stop_rule({"name": "budget", "labels": 100}), h) is None


def test_bad_rules_are_named():
    with pytest.raises(ConfigError, match="unknown stopping rule 'never'"):
        get_stop_rule("never")
    with pytest.raises(ConfigError, match="acquisition.stop: plateau"):
        get_stop_rule({"name": "plateau", "rounds": 0})
    with pytest.raises(ValueError, match="needs a 'name'"):
        AcquisitionConfig(stop=({"labels": 3},))


def test_the_report_judges_full_lanes_after_the_fact():
    # mf lanes stop at round 3 (seed 0) and never (seed 1); random's never
    lanes = [history(pool_max_mf=[3, 2, 1.5, 0.8, 0.5, 0.4], test_recon_error=[1, .8, .6, .55, .5, .5]),
             history(seed=[1] * 6),
             history(strategy=["random"] * 6, pool_max_mf=[5.0] * 6),
             history(strategy=["random"] * 6, seed=[1] * 6)]
    table = stopping(pd.concat(lanes, ignore_index=True), [get_stop_rule("mf")]).set_index("strategy")
    assert table.loc["mf", "stopped early"] == 1 and table.loc["random", "stopped early"] == 0
    assert table.loc["mf", "stop round"] == pytest.approx((3 + 5) / 2)
    assert table.loc["mf", "labels"] == pytest.approx((30 + 50) / 2)
    assert table.loc["mf", "labels, all rounds"] == 50
    assert table.loc["mf", "error / error at R"] == pytest.approx(np.sqrt(0.55 / 0.5 * 1.0))


def test_a_stopped_lane_keeps_its_last_error_in_the_auc():
    full = history(test_recon_error=[1.0, 0.8, 0.6, 0.6])
    short = history(strategy=["random"] * 3, test_recon_error=[1.0, 0.8, 0.6],
                    stopped_by=["", "", "budget"])
    rounds = pd.concat([full, short], ignore_index=True)
    lanes = lane_summary(rounds).set_index("strategy")
    assert lanes.loc["mf", "auc"] == pytest.approx(lanes.loc["random", "auc"])
    assert (lanes.loc["mf", "labels"], lanes.loc["random", "labels"]) == (30, 20)
    assert comparison(rounds).set_index("strategy").loc["random", "rounds_mean"] == 2


def test_a_lane_ends_where_its_budget_is_spent_and_a_rerun_leaves_it_ended(tmp_path):
    cfg = tiny_config(warmup_steps=40, rbf_steps=40, max_retries=0).model_copy(update={
        "data": Toy.Data(n_train=400, n_test=200, n_pool=200),
        "acquisition": AcquisitionConfig(strategies=("mf",), k=4, rounds=4,
                                         stop=({"name": "budget", "labels": 8}, "mf"))})
    dataset = Toy(cfg).dataset()
    check_run(cfg, dataset)
    zero = fit_round(cfg, dataset, [], 0)
    lane, store = Lane("mf", 0), RunStore(tmp_path / "lane")
    from geoal.acquisition import get_strategy

    rounds = run_lane(cfg, dataset, get_strategy("mf"), lane, zero, store)
    stops = rounds["stopped_by"].fillna("").tolist()
    end = len(rounds) - 1
    assert end <= 2 and stops[:end] == [""] * end and stops[end] in ("budget", "mf")
    if stops[end] == "budget":
        assert end == 2
    else:  # the MF rule fired first: no pool point above τ
        assert rounds["pool_max_mf"].iloc[end] < rounds["tau"].iloc[end]
    acquired = store.table(ACQUIRED)
    assert len(acquired) == 4 * end and acquired["pool_index"].is_unique
    again = run_lane(cfg, dataset, get_strategy("mf"), lane, zero, store)
    pd.testing.assert_frame_equal(again, rounds)  # nothing trained or acquired again
    assert len(store.table(ROUNDS)) == end + 1
    assert torch.isfinite(torch.tensor(rounds["pool_neg_bound"].to_numpy())).all()


def test_a_budget_that_is_not_a_multiple_of_k_is_refused(toy_data):
    cfg = tiny_config().model_copy(update={"acquisition": AcquisitionConfig(
        k=10, rounds=3, stop=({"name": "budget", "labels": 25},))})
    with pytest.raises(ConfigError, match="labels 25 is not a multiple of acquisition.k = 10"):
        check_run(cfg, toy_data)


def test_the_pool_flow_ends_lanes_at_their_budget_and_says_so_in_mlflow(prefect_api, tmp_path,
                                                                         sqlite_store):
    from flows.pool import pool_active_learning
    from geoal.tracking import DESCRIPTION, Tracker

    cfg = tiny_config(warmup_steps=40, rbf_steps=40, max_retries=0).model_copy(update={
        "name": "stopping",
        "data": Toy.Data(n_train=400, n_test=200, n_pool=200),
        "acquisition": AcquisitionConfig(strategies=("mf_loss", "mf_kcentre"), k=4, rounds=3,
                                         stop=({"name": "budget", "labels": 4},))})
    uri = sqlite_store(tmp_path / "mlflow.db")
    result = pool_active_learning(cfg, uri=uri, outputs=str(tmp_path / "out"))
    tracker = Tracker(cfg.name, uri)
    children = tracker.children(result.parent_run_id)
    assert sorted(r.data.tags["strategy"] for r in children) == ["mf_kcentre", "mf_loss"]
    for run in children:
        assert run.info.status == "FINISHED"
        assert [s for s, _ in tracker.metric_history(run.info.run_id, "n_train")] == [0, 1]
        assert [v for _, v in tracker.metric_history(run.info.run_id, "n_train")] == [400, 404]
    rounds = pd.read_csv(Path(result.out) / "rounds.csv")
    assert rounds.groupby("strategy")["stopped_by"].last().tolist() == ["budget", "budget"]
    description = tracker.client.get_run(result.parent_run_id).data.tags[DESCRIPTION]
    assert "rounds_mean" in description and "labels_mean" in description
