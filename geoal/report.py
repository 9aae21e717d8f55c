"""Comparing strategies from the per-round table: final error, area under the error curve,
ratios to random paired by seed.

The input is the concatenation of the lanes' rounds.csv (`geoal.pool`): one row per
(strategy, seed, round) with at least ``test_recon_error`` and, for the toy data,
``test_recon_error_<region>``.

AUC is the trapezoidal area under the error-vs-round curve divided by R (the curve's mean
height), so it is on the error's scale. A paired ratio is computed per seed (strategy A and B of
the same seed share round 0 and every round's training seed) and summarised by the geometric
mean and the standard deviation of its log over seeds, with the number of seeds A wins.

A lane a stopping rule ended early (``stopped_by``, `geoal.stopping`) keeps its last model: its
curve is carried at its last error to the table's last round, so its AUC compares with full
lanes'. `stopping` judges full lanes after the fact: where each rule would have stopped, the
labels it would have used and the error it would have reached.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from geoal.stopping import STOP_RULES, first_stop, get_stop_rule, named

ERROR = "test_recon_error"


def auc(errors: np.ndarray) -> float:
    """Mean height of the error curve over rounds 0..R (trapezoid / R); (R+1,) → float."""
    errors = np.asarray(errors, dtype=np.float64)
    if len(errors) < 2:
        return float(errors[0])
    return float(((errors[1:] + errors[:-1]) / 2).sum() / (len(errors) - 1))


def carried(errors: np.ndarray, last: int) -> np.ndarray:
    """A lane's errors over rounds 0..r, carried at their last value to round ``last`` (a lane a
    stopping rule ended keeps its last model): (r+1,) → (last+1,)."""
    errors = np.asarray(errors)
    return np.pad(errors, (0, last + 1 - len(errors)), mode="edge")


def error_columns(rounds: pd.DataFrame) -> list[str]:
    """``test_recon_error`` and the per-region columns present, in a fixed order."""
    return [ERROR] + sorted(c for c in rounds.columns if c.startswith(ERROR + "_"))


def lane_summary(rounds: pd.DataFrame) -> pd.DataFrame:
    """Per (strategy, seed): the rounds run, final error and AUC of every error column (a lane
    that stopped early carried to the table's last round), and with ``n_train`` the labels
    acquired."""
    rows = []
    last = int(rounds["round"].max())
    ordered = rounds.sort_values("round", kind="stable")  # lanes keep their order of appearance
    for (strategy, seed), lane in ordered.groupby(["strategy", "seed"], sort=False):
        row = {"strategy": strategy, "seed": seed, "rounds": int(lane["round"].max())}
        for col in error_columns(rounds):
            suffix = col.removeprefix(ERROR)
            errors = lane[col].to_numpy()
            row[f"final{suffix}"] = float(errors[-1])
            row[f"auc{suffix}"] = auc(carried(errors, last))
        if "n_train" in lane:
            row["labels"] = int(lane["n_train"].iloc[-1] - lane["n_train"].iloc[0])
        rows.append(row)
    return pd.DataFrame(rows)


def stopping(rounds: pd.DataFrame, rules: list | None = None) -> pd.DataFrame:
    """Each stopping rule judged on the lanes after the fact (`geoal.stopping.first_stop`): per
    strategy and rule, the lanes it stops early, the mean round it stops at (R where it does
    not), the labels used against all R rounds', and the error reached against round R's
    (geometric mean over lanes of error at the stop / error at R).

    Args:
        rounds: rounds.csv of full lanes, with the columns the rules read.
        rules: `geoal.stopping.StopRule` instances; None: every built-in rule, default
            parameters.
    """
    rules = rules if rules is not None else [get_stop_rule(name) for name in STOP_RULES]
    rows = []
    ordered = rounds.sort_values("round", kind="stable")
    for rule in rules:
        per: dict[str, list] = {}
        for (strategy, _), lane in ordered.groupby(["strategy", "seed"], sort=False):
            lane = lane.reset_index(drop=True)
            r = first_stop(rule, lane)
            at = len(lane) - 1 if r is None else r
            labels = lane["n_train"] - lane["n_train"].iloc[0]
            per.setdefault(strategy, []).append(
                (r is not None, at, labels.iloc[at], labels.iloc[-1],
                 lane[ERROR].iloc[at] / lane[ERROR].iloc[-1]))
        for strategy, items in per.items():
            a = np.array(items, dtype=float)
            rows.append({"rule": rule.name, "strategy": strategy, "lanes": len(a),
                         "stopped early": int(a[:, 0].sum()), "stop round": a[:, 1].mean(),
                         "labels": a[:, 2].mean(), "labels, all rounds": a[:, 3].mean(),
                         "error / error at R": float(np.exp(np.log(a[:, 4]).mean()))})
    return pd.DataFrame(rows)


def paired(lanes: pd.DataFrame, a: str, b: str, column: str = "auc") -> dict[str, float]:
    """Strategy a against b on the seeds both ran: ratio a/b per seed of ``column``.

    Returns:
        n (seeds), geo_mean_ratio, log_ratio_std (over seeds, ddof=1; nan for one seed),
        wins (seeds where a < b).
    """
    wide = lanes.pivot(index="seed", columns="strategy", values=column)
    both = wide[[a, b]].dropna() if a in wide and b in wide else wide.iloc[:0]
    if both.empty:
        return {"n": 0, "geo_mean_ratio": float("nan"), "log_ratio_std": float("nan"), "wins": 0}
    logr = np.log(both[a].to_numpy() / both[b].to_numpy())
    return {
        "n": len(logr),
        "geo_mean_ratio": float(np.exp(logr.mean())),
        "log_ratio_std": float(logr.std(ddof=1)) if len(logr) > 1 else float("nan"),
        "wins": int((logr < 0).sum()),
    }


def comparison(rounds: pd.DataFrame, baseline: str = "random") -> pd.DataFrame:
    """Per strategy: seeds, final error and AUC (mean, std over seeds), per-region means of both,
    the rounds run and labels used when a stopping rule ended lanes early, and the paired AUC
    and final-error ratios to ``baseline`` (geometric mean over seeds)."""
    lanes = lane_summary(rounds)
    regions = [c for c in lanes.columns if c.startswith(("auc_", "final_"))]
    rows = []
    for strategy, group in lanes.groupby("strategy", sort=False):
        row = {
            "strategy": strategy,
            "seeds": len(group),
            "final_mean": group["final"].mean(),
            "final_std": group["final"].std(ddof=1) if len(group) > 1 else float("nan"),
            "auc_mean": group["auc"].mean(),
            "auc_std": group["auc"].std(ddof=1) if len(group) > 1 else float("nan"),
        }
        for col in regions:
            row[f"{col}_mean"] = group[col].mean()
        if "stopped_by" in rounds and named(rounds["stopped_by"]).any():
            row["rounds_mean"] = group["rounds"].mean()  # a stopping rule ended some lanes early
            row["labels_mean"] = group["labels"].mean()
        if baseline in set(lanes["strategy"]):
            pa = paired(lanes, strategy, baseline, "auc")
            pf = paired(lanes, strategy, baseline, "final")
            row.update({f"auc_ratio_{baseline}": pa["geo_mean_ratio"],
                        f"auc_log_ratio_std_{baseline}": pa["log_ratio_std"],
                        f"final_ratio_{baseline}": pf["geo_mean_ratio"],
                        f"wins_{baseline}": f"{pa['wins']}/{pa['n']}"})
        rows.append(row)
    return pd.DataFrame(rows)


def across_runs(rounds: pd.DataFrame, baseline: str = "random") -> pd.DataFrame:
    """`comparison` over several flow runs: a lane is (run, seed), so ratios pair the strategies
    of one seed within one run. A rerun of the same config repeats its lanes bit for bit (a lane
    depends on its own seed only), so each (compare digest — the config without its seed list —,
    strategy, seed) lane counts once (the newest run's).
    Adds ``runs`` (runs contributing lanes of the strategy) and names the lane count ``lanes``.

    Args:
        rounds: `lane_rounds` of the lanes' MLflow histories (the rounds table with ``parent_run_id``,
            ``config_digest`` and ``start_time`` columns).
    """
    digest = "compare_digest" if "compare_digest" in rounds else "config_digest"
    lanes = rounds[["parent_run_id", digest, "start_time", "strategy", "seed"]]
    keep = (lanes.drop_duplicates().sort_values("start_time", ascending=False)
            .drop_duplicates([digest, "strategy", "seed"]))
    rounds = rounds.merge(keep[["parent_run_id", "strategy", "seed"]])
    keyed = rounds.assign(seed=rounds["parent_run_id"].str[:8] + "/" + rounds["seed"].astype(str))
    table = comparison(keyed, baseline).rename(columns={"seeds": "lanes"})
    n_runs = rounds.groupby("strategy")["parent_run_id"].nunique()
    table.insert(1, "runs", table["strategy"].map(n_runs).astype(int))
    return table.sort_values("auc_mean", kind="stable").reset_index(drop=True)


def headline(table: pd.DataFrame, baseline: str = "random") -> str:
    """The comparison in one line: the strategy with the lowest AUC, its paired ratio to
    ``baseline`` and on how many seeds it beat it."""
    best = table.sort_values("auc_mean", kind="stable").iloc[0]
    seeds = int(table["seeds"].max()) if "seeds" in table else int(table["lanes"].max())
    text = f"{best['strategy']} has the lowest error AUC ({best['auc_mean']:.4g})"
    if f"auc_ratio_{baseline}" in table and best["strategy"] != baseline:
        text += (f", {best[f'auc_ratio_{baseline}']:.3g}× {baseline}'s (lower on "
                 f"{best[f'wins_{baseline}']} seeds)")
    return f"{text}; {len(table)} strategies × {seeds} seeds"


def stream_headline(rounds: pd.DataFrame, limit: int) -> str:
    """A stream run in one line: how it ended and the demonstrations it used.

    Args:
        rounds: the run's rounds.csv (``round``, ``requested``, ``n_demonstrations``,
            ``n_exceeding``).
        limit: ``stream.rounds`` (the most retrainings).
    """
    last = rounds.sort_values("round").iloc[-1]
    n = int(last["n_demonstrations"])
    if int(last["n_exceeding"]) == 0:
        return f"no trajectory exceeds after round {int(last['round'])} ({n} demonstrations)"
    return (f"round limit {limit} reached with {int(last['n_exceeding'])} trajectories above "
            f"their threshold ({n} demonstrations)")


IGNORED_SETTINGS = ("acquisition.seeds", "runner.", "train.progress_bar")
"""Params that do not make configs differ for `config_groups` (seeds pool; execution only)."""


def config_groups(rounds: pd.DataFrame, params: dict[str, dict[str, str]]
                  ) -> list[tuple[str, pd.DataFrame, list[str]]]:
    """The lanes of ``rounds`` split by config (``compare_digest``), newest config first: for
    each, its digest, its rows and the settings in which it differs from the newest config
    (``key=value``, from the parents' ``params``)."""
    digest = "compare_digest" if "compare_digest" in rounds else "config_digest"
    newest = (rounds.sort_values("start_time", ascending=False)
              .drop_duplicates(digest)[[digest, "parent_run_id"]])
    ref = params.get(newest["parent_run_id"].iloc[0], {})
    out = []
    for d, parent in newest.itertuples(index=False):
        own = params.get(parent, {})
        differ = [f"{k}={own.get(k, '—')}" for k in sorted(set(ref) | set(own))
                  if own.get(k) != ref.get(k) and not k.startswith(IGNORED_SETTINGS)]
        out.append((d, rounds[rounds[digest] == d], differ))
    return out


def stream_table(rounds: pd.DataFrame, trajectories: pd.DataFrame) -> pd.DataFrame:
    """A stream run per round: τ, each pair's max MF / τ and, under another deciding rule, its
    ratio, the demonstrations so far and what the round requested (rounds.csv and
    trajectories.csv of `geoal.stream`)."""
    wide = trajectories.pivot(index="round", columns="pair", values="max_mf_over_tau")
    wide.columns = [f"{p} MF/τ" for p in wide.columns]
    rules = set(trajectories["rule"]) if "rule" in trajectories else {"mf"}
    if rules != {"mf"}:
        ratio = trajectories.pivot(index="round", columns="pair", values="ratio")
        ratio.columns = [f"{p} {'/'.join(sorted(rules))}" for p in ratio.columns]
        wide = wide.join(ratio)
    cols = ["round", "tau", "n_demonstrations", "requested"]
    return rounds[[c for c in cols if c in rounds]].merge(wide.reset_index(), on="round")


def comparison_metrics(table: pd.DataFrame) -> dict[str, float]:
    """The comparison as scalar metrics of the parent run: ``final_error_<s>``, ``auc_<s>`` and,
    with a random baseline, ``auc_ratio_random_<s>`` and ``final_ratio_random_<s>``."""
    out = {}
    for _, row in table.iterrows():
        s = row["strategy"]
        out |= {f"final_error_{s}": row["final_mean"], f"auc_{s}": row["auc_mean"]}
        if "auc_ratio_random" in row:
            out |= {f"auc_ratio_random_{s}": row["auc_ratio_random"],
                    f"final_ratio_random_{s}": row["final_ratio_random"]}
    return out


def lane_rounds(histories: pd.DataFrame) -> pd.DataFrame:
    """`geoal.tracking.Tracker.child_histories` of the lanes (tags strategy, seed) as the rounds
    table `across_runs` reads: ``step`` → ``round``, seeds as integers."""
    if histories.empty:
        return histories
    return histories.rename(columns={"step": "round"}).astype({"seed": int})


def pairwise(rounds: pd.DataFrame, column: str = "auc") -> pd.DataFrame:
    """Every ordered pair of strategies: the paired ratio of ``column`` (see `paired`)."""
    lanes = lane_summary(rounds)
    names = list(dict.fromkeys(lanes["strategy"]))
    rows = [{"a": a, "b": b, **paired(lanes, a, b, column)} for a in names for b in names if a != b]
    return pd.DataFrame(rows)


def markdown(frame: pd.DataFrame, digits: int = 4) -> str:
    """A frame as a GitHub markdown table (floats to ``digits`` significant digits)."""

    def cell(v) -> str:
        if isinstance(v, float | np.floating):
            return "—" if v != v else f"{v:.{digits}g}"
        return str(v)

    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *body])


def pick_regions(acquired: pd.DataFrame) -> pd.DataFrame:
    """Where each strategy's picks landed: per strategy, the share of its acquired points in
    each region, over all rounds and seeds and in round 0 alone (needs a ``region`` column)."""
    if "region" not in acquired or acquired.empty:
        return pd.DataFrame()
    share = pd.crosstab(acquired["strategy"], acquired["region"], normalize="index")
    first = acquired[acquired["round"] == 0]
    share0 = pd.crosstab(first["strategy"], first["region"], normalize="index").add_suffix(" (round 0)")
    order = list(dict.fromkeys(acquired["strategy"]))
    return share.join(share0).reindex(order).reset_index()


SUMMARY = ("strategy", "seeds", "final_mean", "final_std", "auc_mean", "auc_std",
           "auc_ratio_random", "wins_random", "rounds_mean", "labels_mean")
"""The comparison's columns a run prints, its parent run's description and Prefect artifact."""
COLUMNS = ("strategy", "seeds", "final_mean", "final_std", "auc_mean", "auc_std",
           "auc_ratio_random", "auc_log_ratio_std_random", "final_ratio_random", "wins_random",
           "rounds_mean", "labels_mean")
"""The comparison's columns in the full report (`render_report`)."""
ACROSS_RUNS = ("strategy", "runs", "lanes", "final_mean", "final_std", "auc_mean", "auc_std",
               "auc_ratio_random", "final_ratio_random", "wins_random")
"""The columns of `geoal compare`: lanes pooled over runs."""


def render_report(rounds: pd.DataFrame, acquired: pd.DataFrame | None = None) -> str:
    """Markdown: the comparison, per-region finals and AUCs, where the picks landed, the
    pairwise AUC ratios and, where the rounds carry the pool's metrics, `stopping`."""
    table = comparison(rounds)
    main = list(COLUMNS)
    region = ["strategy"] + [c for c in table.columns if c.endswith("_mean")
                             and c.startswith(("auc_", "final_")) and c not in main]
    picks = pick_regions(acquired) if acquired is not None else pd.DataFrame()
    stops = stopping(rounds) if {"pool_max_mf", "pool_neg_bound"} <= set(rounds) else pd.DataFrame()
    parts = [markdown(table[[c for c in main if c in table]]),
             markdown(table[region]) if len(region) > 1 else "",
             markdown(picks, digits=2) if not picks.empty else "",
             markdown(pairwise(rounds)),
             markdown(stops, digits=3) if not stops.empty else ""]
    return "\n\n".join(p for p in parts if p) + "\n"


if __name__ == "__main__":  # python -m geoal.report outputs/<name>/<parent run id> [...]
    import sys
    from pathlib import Path

    lanes = [d for arg in sys.argv[1:] for d in sorted(Path(arg).glob("*-seed*"))]
    rounds = pd.concat([pd.read_csv(d / "rounds.csv") for d in lanes], ignore_index=True)
    acquired = pd.concat([pd.read_csv(d / "acquired.csv") for d in lanes], ignore_index=True)
    print(render_report(rounds, acquired))
