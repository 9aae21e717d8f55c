"""Every decision rule on every saved decision of stream runs: false alarms on in-distribution
pairs and hits on round-0 gap pairs, per rule, with the oracle's verdict beside them.

    .venv/bin/python benchmarks/stream_rules.py RUN_FOLDER [RUN_FOLDER ...] [--rejudge] [--set=KEY=VALUE]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum or Panda stream run.
Ratios are the loop's own (trajectories.csv); they are recomputed from each round's saved
model and geodesic with the current rules for a run made before a rule existed, with
``--rejudge``, or under the run's config changed by ``--set=KEY=VALUE``.

A pair is *in distribution* in round r when its anchors lie inside one range of the data (the
pendulum's A1A2, A3A4) or when a demonstration of it was recorded before round r; a *gap* pair
in round 0 crosses where there are no data (pendulum A2A3, A4A1; Panda A1A2). The oracle's
verdict: the pendulum's decoded movement jumps by more than 10° per frame; the Panda's executed
geodesic touches something.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
from pendulum_seeds import SMOOTH_DEG  # noqa: E402

from geoal.config import ExperimentConfig  # noqa: E402
from geoal.decision import BUILTIN  # noqa: E402
from geoal.fit import Fit  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import judge, pairs, recorded, round_data, round_decisions, round_fit  # noqa: E402

IN_RANGE = {"pendulum": {"A1A2", "A3A4"}, "panda": set()}
"""Pairs whose anchors lie in one range of the initial data."""
ORACLE_FIGURE = {"pendulum": "max_angle_jump", "panda": "contacts"}
"""The oracle's figure of a decoded movement per experiment: the largest angle jump per frame
(degrees), the 1 kHz steps in contact of the executed motion."""


def oracle_bad(kind: str, metrics) -> bool:
    """The oracle's verdict on a decoded movement's ``metrics``: the pendulum jumps by more than
    `SMOOTH_DEG` per frame, the Panda touches something."""
    figure = metrics[ORACLE_FIGURE[kind]]
    return figure > SMOOTH_DEG if kind == "pendulum" else figure > 0


def _config(store: RunStore, sets: list[str] = ()) -> ExperimentConfig:
    """The run's config, with ``KEY=VALUE`` overrides (``--set=stream.reference.data=all``)."""
    from geoal import settings, tracking
    from geoal.config_loader import apply_overrides, config_from_dict

    run_id = store.folder.name
    tree = tracking.run_config(settings.mlflow_tracking_uri(), run_id)
    if tree is None:
        raise SystemExit(f"stream_rules: run {run_id} is not in {settings.mlflow_tracking_uri()}")
    tree = ExperimentConfig.model_validate(tree).model_dump(mode="json")
    return config_from_dict(apply_overrides(tree, sets), "stream_rules")


def round_models(store: RunStore) -> Iterator[tuple[int, dict[str, np.ndarray], torch.Tensor, Fit]]:
    """Each trained round of a saved stream run with saved geodesics, its model rebuilt: the
    round r, its saved trajectories, its training data x (N, D) in the order of the fit's
    latents, and the fit."""
    x0 = store.arrays(DATA)["initial"]
    for r in store.fitted_rounds():
        saved = store.arrays(f"round-{r}/trajectories")
        if saved is None:
            continue
        x = round_data(x0, store, r)
        yield r, saved, x, round_fit(x0, store, r, x)


def _rejudged(store: RunStore, cfg: ExperimentConfig) -> pd.DataFrame:
    data = store.arrays(DATA)
    names = [p.name for p in pairs(len(data["anchors"]), cfg.stream.cyclic)]
    rows = []
    for r, saved, x, fit_ in round_models(store):
        decisions = round_decisions(fit_, cfg.stream, cfg.seed, r, len(data["initial"]), x)
        for name in names:
            ratios = judge(decisions, fit_, torch.as_tensor(saved[f"{name}_points"]),
                           len(saved[f"{name}_t"]))
            rows.append({"round": r, "pair": name, "max_mf_over_tau": ratios["mf"],
                         **{f"ratio_{n}": v for n, v in ratios.items() if n != "mf"}})
    return pd.DataFrame(rows)


def decisions_of(folder: Path, rejudge: bool, sets: list[str] = ()) -> pd.DataFrame:
    """One row per (round, pair) of a run: every rule's ratio, in-distribution / gap, the
    oracle's verdict."""
    store = RunStore(folder)
    cfg = _config(store, sets)
    kind = cfg.data.kind
    saved = store.table("trajectories")
    recorded_all = all(f"ratio_{n}" in saved for n in BUILTIN if n != "mf")
    table = _rejudged(store, cfg) if rejudge or sets or not recorded_all else saved
    oracle = saved.set_index(["round", "pair"])
    demos = recorded(store.arrays("demos"))
    names = sorted(set(table["pair"]), key=lambda p: int(p[1:].split("A")[0]))
    rows = []
    for _, row in table.iterrows():
        r, pair = int(row["round"]), row["pair"]
        k = names.index(pair) if pair in names else -1
        shown = any(d.pair == k and d.round < r for d in demos)
        bad = oracle_bad(kind, oracle.loc[(r, pair)])
        rows.append({"config": cfg.name, "seed": cfg.seed, "round": r, "pair": pair,
                     "in_distribution": pair in IN_RANGE.get(kind, set()) or shown,
                     "gap": r == 0 and pair not in IN_RANGE.get(kind, set()),
                     "oracle_bad": bool(bad),
                     **{n: float(row["max_mf_over_tau" if n == "mf" else f"ratio_{n}"])
                        for n in BUILTIN if n == "mf" or f"ratio_{n}" in row}})
    return pd.DataFrame(rows)


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per config and rule: in-distribution pairs flagged, all of them and those the oracle
    calls smooth (false alarms by the ground truth), round-0 gap pairs flagged, oracle-bad
    pairs not flagged (misses), agreement with the oracle."""
    out = []
    for (name,), t in table.groupby(["config"]):
        inside, gap = t[t["in_distribution"]], t[t["gap"]]
        for rule in (n for n in BUILTIN if n in t):
            flag = t[rule] > 1
            smooth = inside[~inside["oracle_bad"]]  # in distribution, and the oracle agrees
            bad = t[t["oracle_bad"]]
            out.append({"config": name, "rule": rule,
                        "in-distribution flagged": f"{int(flag[inside.index].sum())}/{len(inside)}",
                        "of them smooth by the oracle": f"{int(flag[smooth.index].sum())}/{len(smooth)}",
                        "round-0 gaps flagged": f"{int(flag[gap.index].sum())}/{len(gap)}",
                        "oracle-bad missed": f"{int((~flag[bad.index]).sum())}/{len(bad)}",
                        "agrees with the oracle": f"{int((flag == t['oracle_bad']).sum())}/{len(t)}"})
    return pd.DataFrame(out)


def main(argv: list[str]) -> None:
    from geoal.report import markdown

    rejudge = "--rejudge" in argv
    sets = [a.removeprefix("--set=") for a in argv if a.startswith("--set=")]
    folders = [Path(a) for a in argv if not a.startswith("--")]
    table = pd.concat([decisions_of(f, rejudge, sets) for f in folders], ignore_index=True)
    with pd.option_context("display.width", 200):
        print(table.round(3).to_string(index=False))
    print()
    print(markdown(summary(table), digits=3))
    np.set_printoptions(precision=3)


if __name__ == "__main__":
    main(sys.argv[1:])
