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
from pendulum_seeds import after_ok, before_ok  # noqa: E402
from stream_rules import _config, round_models  # noqa: E402

from geoal.decision import along  # noqa: E402
from geoal.geometry import resample  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import round_decisions  # noqa: E402


def saved_rounds(folder: Path, variants: list[str]) -> list[dict]:
    """Per saved round: the loop's own flag, ratio and largest decoded step per pair, and each
    pair's ratio under the deciding rule of each variant (the round's model loaded once)."""
    store = RunStore(folder)
    cfgs = {v: _config(store, v.split()) for v in variants}
    x0 = store.arrays(DATA)["initial"]
    table = store.table("trajectories")
    out = []
    for r, saved, x, fit_ in round_models(store):
        rows = table[table["round"] == r]
        if rows.empty:
            continue
        decisions = {v: round_decisions(fit_, cfg.stream, cfg.seed, r, len(x0), x)
                     for v, cfg in cfgs.items()}
        data = next(iter(decisions.values())).data  # the round's data, the same for every variant
        curves = {name: along(fit_.model.embedding,
                              resample(torch.as_tensor(saved[f"{name}_points"]),
                                       len(saved[f"{name}_t"])), data=data)
                  for name in rows["pair"]}
        ratios = {v: {name: d.ratios(a)[d.rule] for name, a in curves.items()}
                  for v, d in decisions.items()}
        out.append({"round": r, "ratios": ratios,
                    "flagged": dict(zip(rows["pair"], rows["exceeds"].astype(bool), strict=True)),
                    "loop_ratio": dict(zip(rows["pair"], rows["ratio"], strict=True)),
                    "jump": dict(zip(rows["pair"], rows["max_angle_jump"], strict=True))})
    return out


def _row(rnd: dict, variant: str) -> dict:
    """A round under one variant as `pendulum_seeds.before_ok` / `after_ok` read a rounds row."""
    return {**{f"ratio_{p}": v for p, v in rnd["ratios"][variant].items()},
            **{f"max_angle_jump_{p}": v for p, v in rnd["jump"].items()}}


def replay(rounds: list[dict], variant: str, limit: int) -> dict:
    """One run under one variant: before ok, and where it ends (stopped, round limit,
    diverged from the saved run)."""
    before = before_ok(_row(rounds[0], variant))
    for rnd in rounds:
        got = rnd["ratios"][variant]
        flags = {p: v > 1 for p, v in got.items()}
        cells = " ".join(f"{p} {got[p]:.2f}{'*' if flags[p] else ''} ({rnd['jump'][p]:.0f}°)"
                         for p in got)
        end = {"before": before, "last": cells}
        if not any(flags.values()):
            return {**end, "end": f"stops at round {rnd['round']}",
                    "after": after_ok(_row(rnd, variant))}
        if rnd["round"] == limit:
            return {**end, "end": "round limit", "after": False}
        if flags != rnd["flagged"]:
            return {**end, "end": f"diverges at round {rnd['round']}", "after": None}
    return {**end, "end": "saved rounds end", "after": None}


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
        cfg = _config(RunStore(folder))
        rounds = saved_rounds(folder, variants)
        # the run's own settings must give the loop's ratios
        dev = max(abs(rnd["ratios"][""][p] - rnd["loop_ratio"][p]) for rnd in rounds
                  for p in rnd["loop_ratio"])
        for variant in variants:
            got = replay(rounds, variant, cfg.stream.rounds)
            check = "" if variant else f" (max |ratio - loop's| = {dev:.1e})"
            print(f"{folder.name[:8]} seed {cfg.seed} [{variant or 'as run'}]{check}: before "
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
