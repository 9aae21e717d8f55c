"""Paired comparisons of a pool run's strategies, for the toy report: per pair of strategies the
AUC and final-error ratios paired by seed (geometric mean), the seeds won, the t-test of the
per-seed log ratio against 0 and a bootstrap 95 % interval of the ratio (seeds resampled);
then the per-region means and paired AUC ratios, where the picks landed and every stopping
rule judged after the fact (`geoal.report.stopping`); ``--figure`` also draws the error curves.

    .venv/bin/python benchmarks/toy_paired.py outputs/<name>/<parent run id> [--pairs A/B ...] \
        [--figure OUT.png]

Without ``--pairs``: each strategy against every baseline (random, max_entropy, max_loss, mf),
and mf_kcentre and mf_diverse against mf.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from geoal.report import comparison, lane_summary, markdown, pick_regions, stopping

BASELINES = ("random", "max_entropy", "max_loss", "mf")


def paired_test(lanes: pd.DataFrame, a: str, b: str, column: str, draws: int = 10_000,
                seed: int = 0) -> dict:
    """a / b of ``column`` paired by seed: geometric-mean ratio, seeds a wins, t-test p of the
    log ratio, bootstrap 95 % interval of the geometric mean (seeds resampled)."""
    wide = lanes.pivot(index="seed", columns="strategy", values=column)[[a, b]].dropna()
    logr = np.log(wide[a].to_numpy() / wide[b].to_numpy())
    rng = np.random.default_rng(seed)
    boot = np.exp(logr[rng.integers(0, len(logr), (draws, len(logr)))].mean(1))
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return {"ratio": float(np.exp(logr.mean())), "wins": f"{int((logr < 0).sum())}/{len(logr)}",
            "p": float(stats.ttest_1samp(logr, 0.0).pvalue) if len(logr) > 1 else float("nan"),
            "95% CI": f"{lo:.3f}–{hi:.3f}"}


def labels_to_match(rounds: pd.DataFrame, target: str = "random") -> pd.DataFrame:
    """Per strategy: the labels each lane needed to first reach ``target``'s final error of
    the same seed (mean over the lanes that reach it), and on how many lanes it does."""
    ordered = rounds.sort_values("round", kind="stable")
    goal = ordered.groupby(["strategy", "seed"]).tail(1).set_index(["strategy", "seed"])
    rows = []
    for strategy, group in ordered.groupby("strategy", sort=False):
        need = []
        for seed, lane in group.groupby("seed"):
            hit = lane[lane["test_recon_error"] <= goal.loc[(target, seed), "test_recon_error"]]
            if len(hit):
                need.append(hit["n_train"].iloc[0] - lane["n_train"].iloc[0])
        rows.append({"strategy": strategy, f"labels to {target}'s final error":
                     float(np.mean(need)) if need else float("nan"),
                     "lanes that reach it": f"{len(need)}/{group['seed'].nunique()}"})
    return pd.DataFrame(rows)


REGIONS = ("missing", "transition", "rest")


def region_pairs(lanes: pd.DataFrame, pairs: list[tuple[str, str]]) -> pd.DataFrame:
    """Per pair of strategies, the AUC ratio of each test region's error paired by seed, with
    the t-test p of its log ratio (`paired_test`), for the pairs that name mf or max_loss."""
    rows = []
    for a, b in pairs:
        if not {"mf", "max_loss"} & {a, b}:
            continue
        row = {"a / b": f"{a} / {b}"}
        for region in REGIONS:
            t = paired_test(lanes, a, b, f"auc_{region}")
            row |= {f"AUC {region}": t["ratio"], f"{region} p": t["p"]}
        rows.append(row)
    return pd.DataFrame(rows)


def draw(rounds: pd.DataFrame, names: list[str], out: Path) -> None:
    """The error curves (overall and per region) of every strategy, mean ± std over seeds."""
    from geoal.plots import error_curves

    r = np.sort(rounds["round"].unique())
    panels = {}
    for title, column in [("overall", "test_recon_error")] + [
            (region, f"test_recon_error_{region}") for region in REGIONS]:
        panels[title] = {s: rounds[rounds["strategy"] == s].pivot(
            index="seed", columns="round", values=column)[r].to_numpy() for s in names}
    fig = error_curves(r, panels, title=f"Test reconstruction error, mean ± std over "
                                        f"{rounds['seed'].nunique()} seeds")
    fig.savefig(out, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders outputs/<name>/<parent run id>")
    parser.add_argument("--pairs", nargs="*", help="A/B pairs (default: see the module docstring)")
    parser.add_argument("--figure", type=Path, help="also draw the error curves of every seed here")
    args = parser.parse_args()
    lanes_dirs = [d for run in args.runs for d in sorted(Path(run).glob("*-seed*"))]
    rounds = pd.concat([pd.read_csv(d / "rounds.csv") for d in lanes_dirs], ignore_index=True)
    acquired = pd.concat([pd.read_csv(d / "acquired.csv") for d in lanes_dirs], ignore_index=True)
    # only seeds whose every lane ran to the same last round (a run read while it is running)
    last = rounds.groupby(["seed", "strategy"])["round"].max()
    n_strategies = rounds["strategy"].nunique()
    whole = [seed for seed, g in last.groupby(level="seed")
             if len(g) == n_strategies and g.nunique() == 1 and g.iloc[0] == last.max()]
    if len(whole) < rounds["seed"].nunique():
        print(f"seeds with every lane finished: {whole} (the others left out)\n")
    rounds = rounds[rounds["seed"].isin(whole)]
    acquired = acquired[acquired["seed"].isin(whole)]
    lanes = lane_summary(rounds)
    names = list(dict.fromkeys(lanes["strategy"]))
    if args.figure:
        draw(rounds, names, args.figure)
    if args.pairs:
        pairs = [tuple(p.split("/")) for p in args.pairs]
    else:
        pairs = [(a, b) for a in names for b in BASELINES if a != b and b in names]
        pairs += [(a, "mf") for a in ("mf_kcentre", "mf_diverse") if a in names and "mf" in names]
        pairs = list(dict.fromkeys(pairs))
    rows = []
    for a, b in pairs:
        auc, final = paired_test(lanes, a, b, "auc"), paired_test(lanes, a, b, "final")
        rows.append({"a / b": f"{a} / {b}", "AUC ratio": auc["ratio"], "AUC wins": auc["wins"],
                     "AUC p": auc["p"], "AUC 95% CI": auc["95% CI"], "final ratio": final["ratio"],
                     "final wins": final["wins"], "final p": final["p"],
                     "final 95% CI": final["95% CI"]})
    table = comparison(rounds)
    main_cols = ["strategy", "seeds", "final_mean", "final_std", "auc_mean", "auc_std",
                 "auc_ratio_random", "wins_random"]
    region = ["strategy"] + [c for c in table.columns if c.startswith(("auc_", "final_"))
                             and c.endswith("_mean") and c not in ("auc_mean", "final_mean")]
    print(markdown(table[main_cols], digits=3))
    print()
    print(markdown(pd.DataFrame(rows), digits=3))
    print()
    print(markdown(table[region], digits=3))
    print()
    print(markdown(region_pairs(lanes, pairs), digits=3))
    print()
    print(markdown(pick_regions(acquired), digits=2))
    if "random" in names:
        print()
        print(markdown(labels_to_match(rounds), digits=3))
    if {"pool_max_mf", "pool_neg_bound"} <= set(rounds):
        print()
        print(markdown(stopping(rounds), digits=3))


if __name__ == "__main__":
    main()
