"""Whether two runs of one config give the same numbers: every CSV table and .npz array the two
run folders share, compared exactly on the columns and arrays both hold (timing columns left
out). For a change that must not move a result (a refactor), run the config on the code before
and after — two clones, the same config file, the same ``torch_threads`` — then:

    .venv/bin/python benchmarks/same_tables.py BEFORE/outputs/toy-quick AFTER/outputs/toy-quick

Each argument is a run folder (holding run.json) or a config's outputs folder (its newest run).
Columns, arrays or files only one side has (a feature added in between) are listed, not
compared.
Exits 0 when everything shared is bit-identical, else 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

TIMING = ("seconds", "wall", "time")  # a column whose name holds one of these is a duration


def run_folder(path: Path) -> Path:
    """``path`` if it holds run.json, else its newest sub-folder that does."""
    if (path / "run.json").is_file():
        return path
    runs = sorted(path.glob("*/run.json"), key=lambda p: p.stat().st_mtime)
    if not runs:
        sys.exit(f"{path}: no run folder (run.json) here or one level below")
    return runs[-1].parent


def shared(a: Path, b: Path, pattern: str) -> list[Path]:
    """Paths, relative to the run folders, that both hold."""
    return sorted({p.relative_to(a) for p in a.rglob(pattern)} & {p.relative_to(b) for p in b.rglob(pattern)})


def same_table(x: pd.DataFrame, y: pd.DataFrame) -> tuple[list[str], list[str], list[str]]:
    """(compared columns, columns that differ, columns only one side has); NaN equals NaN."""
    cols = [c for c in x.columns if c in y.columns and not any(t in c for t in TIMING)]
    differ = [c for c in cols if not ((x[c] == y[c]) | (x[c].isna() & y[c].isna())).all()]
    return cols, differ, sorted(set(x.columns) ^ set(y.columns))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    a, b = run_folder(args.before), run_folder(args.after)
    same = True
    for rel in shared(a, b, "*.csv"):
        x, y = pd.read_csv(a / rel), pd.read_csv(b / rel)
        if len(x) != len(y):
            print(f"{rel}: {len(x)} rows against {len(y)}")
            same = False
            continue
        cols, differ, only = same_table(x, y)
        print(f"{rel}: {len(x)} rows, {len(cols)} columns compared: "
              + ("identical" if not differ else "DIFFER in " + ", ".join(differ))
              + (f" (only one side has {', '.join(only)})" if only else ""))
        same &= not differ
    for rel in shared(a, b, "*.npz"):
        x, y = np.load(a / rel), np.load(b / rel)
        keys = sorted(set(x.files) & set(y.files))
        differ = [k for k in keys if not np.array_equal(x[k], y[k])]
        print(f"{rel}: {len(keys)} arrays compared: "
              + ("identical" if not differ else "DIFFER in " + ", ".join(differ)))
        same &= not differ
    for pattern in ("*.csv", "*.npz"):  # a file one side lacks is said, not compared
        both = set(shared(a, b, pattern))
        for side, folder in (("before", a), ("after", b)):
            for rel in sorted({p.relative_to(folder) for p in folder.rglob(pattern)} - both):
                print(f"{rel}: only {side} has it")
    print("bit-identical" if same else "not identical")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
