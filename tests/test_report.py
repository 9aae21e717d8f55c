"""The comparison's statistics (geoal.report) against hand-computed curves: AUC, ratios paired
by seed, pooling across runs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from geoal import report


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
