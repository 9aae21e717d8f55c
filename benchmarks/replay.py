"""Saved pendulum stream runs replayed under other decision settings (``stream.decision``,
``stream.reference.*``): per setting, whether the before- and after-patterns hold, where the
replay is exact.

    .venv/bin/python benchmarks/replay.py RUN_FOLDER [RUN_FOLDER ...] \
        [--variant "stream.reference.false_alarm=0.02" ...]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum stream run; each variant is
one or more space-separated ``KEY=VALUE`` config overrides (the run's own settings are always
replayed first, and must give the loop's ratios). Training does not read these settings, so each
saved round's model is the model a run under the variant trains in that round as long as the
earlier rounds requested the same demonstrations; the round's rules are calibrated again under
the variant and each saved geodesic judged by them. The replay walks the rounds: a round where
the variant flags no pair is where that run would have stopped (its after-pattern is that
round's); a round that flags the same pairs as the loop did requests the same demonstrations,
so the next saved round is the one that run would have trained; a round that flags other pairs
diverges from the saved run, and the rest needs a run of its own.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from pendulum_seeds import GAPS, SMOOTH_DEG  # noqa: E402
from stream_rules import _config  # noqa: E402

from geoal.decision import along  # noqa: E402
from geoal.geometry import resample  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import round_data, round_decisions, round_fit  # noqa: E402


def saved_rounds(folder: Path, sets: list[str]) -> list[dict]:
    """Per saved round, under the run's config with ``sets``: each pair's ratio under the
    deciding rule, the loop's own flags and ratio, and the oracle's largest step."""
    store = RunStore(folder)
    cfg = _config(store, sets)
    x0 = store.arrays(DATA)["initial"]
    table = store.table("trajectories")
    out = []
    for r in store.fitted_rounds():
        saved = store.arrays(f"round-{r}/trajectories")
        rows = table[table["round"] == r]
        if saved is None or rows.empty:
            continue
        x = round_data(x0, store, r)
        fit_ = round_fit(x0, store, r, x)
        decisions = round_decisions(fit_, cfg.stream, cfg.seed, r, len(x0), x)
        pairs = {}
        for _, row in rows.iterrows():
            name = row["pair"]
            a = along(fit_.model.embedding, resample(torch.as_tensor(saved[f"{name}_points"]),
                                                     len(saved[f"{name}_t"])))
            pairs[name] = {"ratio": decisions.ratios(a)[decisions.rule],
                           "flagged": bool(row["exceeds"]),
                           "loop_ratio": float(row["ratio"]), "jump": float(row["max_angle_jump"])}
        out.append({"round": r, "pairs": pairs})
    return out


def ratios(rnd: dict) -> dict[str, float]:
    """Each pair's ratio under the deciding rule."""
    return {p: v["ratio"] for p, v in rnd["pairs"].items()}


def replay(rounds: list[dict], limit: int) -> dict:
    """One run under one variant: before ok, and where it ends (stopped, round limit,
    diverged from the saved run)."""
    first = ratios(rounds[0])
    jumps0 = {p: v["jump"] for p, v in rounds[0]["pairs"].items()}
    before = all((first[p] > 1) == (p in GAPS) for p in first) and all(
        jumps0[p] <= SMOOTH_DEG for p in first if p not in GAPS)
    for rnd in rounds:
        got = ratios(rnd)
        flags = {p: got[p] > 1 for p in got}
        cells = " ".join(f"{p} {got[p]:.2f}{'*' if flags[p] else ''} ({v['jump']:.0f}°)"
                         for p, v in rnd["pairs"].items())
        if not any(flags.values()):
            after = all(v["jump"] <= SMOOTH_DEG for v in rnd["pairs"].values())
            return {"before": before, "end": f"stops at round {rnd['round']}", "after": after,
                    "last": cells}
        if rnd["round"] == limit:
            return {"before": before, "end": "round limit", "after": False, "last": cells}
        if any(flags[p] != v["flagged"] for p, v in rnd["pairs"].items()):
            return {"before": before, "end": f"diverges at round {rnd['round']}", "after": None,
                    "last": cells}
    return {"before": before, "end": "saved rounds end", "after": None, "last": cells}


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--variant", action="append", default=[],
                        help="space-separated KEY=VALUE overrides; repeat for more variants")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    variants = ["", *args.variant]
    tally: dict[str, list] = {v: [] for v in variants}
    for folder in args.folders:
        limit, seed = (lambda c: (c.stream.rounds, c.seed))(_config(RunStore(folder)))
        for variant in variants:
            rounds = saved_rounds(folder, variant.split())
            got = replay(rounds, limit)
            check = ""
            if not variant:  # the run's own settings must give the loop's ratios
                dev = max(abs(v["ratio"] - v["loop_ratio"]) for rnd in rounds
                          for v in rnd["pairs"].values())
                check = f" (max |ratio - loop's| = {dev:.1e})"
            print(f"{folder.name[:8]} seed {seed} [{variant or 'as run'}]{check}: before "
                  f"{got['before']}, {got['end']}, after {got['after']} | {got['last']}",
                  flush=True)
            tally[variant].append(got)
    for variant, got in tally.items():
        known = [g for g in got if g["after"] is not None]
        print(f"[{variant or 'as run'}]: before {sum(g['before'] for g in got)}/{len(got)}, "
              f"after {sum(g['after'] for g in known)}/{len(known)} exact "
              f"({len(got) - len(known)} diverge from the saved runs)")


if __name__ == "__main__":
    main(sys.argv[1:])
