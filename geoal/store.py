"""The files of a run, each written atomically (`geoal.atomic`: a temporary sibling, then
``os.replace``), so a crash leaves every file either as it was or complete.

A loop's folder (`RunStore`) holds:
    <table>.csv          round tables, appended one round at a time (rounds.csv, acquired.csv,
                         trajectories.csv)
    <name>.npz           arrays (demos.npz: every demonstration recorded)
    round-<r>/           a round's fit: model.pt, then metrics.json (a folder with both is
                         complete) and the round's own arrays and figures
Which rounds are done, and what the round in progress saved, is read back from these files —
the resume state of `geoal.pool` and `geoal.stream` (docs/ARCHITECTURE.md, "Resume").

No MLflow or Prefect here.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from geoal.atomic import atomic_write, write_csv, write_npz, write_text
from geoal.errors import CheckpointError, RunError
from geoal.fit import Fit
from geoal.model import load_model, save_model

__all__ = ["DATA", "RunStore", "atomic_write", "contained", "save_figures", "write_csv", "write_npz",
           "write_text"]  # the atomic writers re-exported: callers write through the store


DATA = "data"
"""The run's data: ``<run folder>/data.npz`` (`geoal.experiments.Experiment.run_arrays`),
written once by the flow's data task, read by every other task and by `geoal decide`."""
ROUNDS = "rounds"
"""rounds.csv: one row per finished round (a pool lane's, a stream run's)."""
ACQUIRED = "acquired"
"""acquired.csv: a pool lane's picks with their provenance."""
TRAJECTORIES = "trajectories"
"""trajectories.csv (one row per round and pair), and round-<r>/trajectories.npz (the curves)."""
DEMOS = "demos"
"""demos.npz: every demonstration a stream run recorded."""


def round_name(r: int) -> str:
    """``round-<r>``: round r's folder in a run, and its MLflow artifact path and model name."""
    return f"round-{r}"


def contained(root: str | Path, *parts: str) -> Path:
    """``root/parts…`` resolved, refused unless it lies inside ``root`` (resolved): no config
    value may place a file outside the outputs root (names are checked by
    `geoal.config.NAME_RULE` first; this also catches links).

    Raises:
        RunError: the path escapes ``root``.
    """
    base = Path(root).resolve()
    path = base.joinpath(*parts).resolve()
    if not path.is_relative_to(base):
        raise RunError(f"{'/'.join(parts)}: resolves to {path}, outside the outputs root {base}; "
                       "use names without separators or '..' (and no links out of the root)")
    return path


def save_figures(folder: Path, figures: Mapping[str, object], dpi: int = 120) -> list[Path]:
    """Save matplotlib figures as ``folder/<name>`` (PNG) and close them, and encoded media
    (``bytes``, e.g. an MP4) as they are; the paths, in order."""
    import matplotlib.pyplot as plt

    paths = []
    for name, fig in figures.items():
        path = Path(folder) / name
        if isinstance(fig, bytes):
            paths.append(atomic_write(path, lambda fh, b=fig: fh.write(b)))
            continue
        paths.append(atomic_write(path, lambda fh, f=fig: f.savefig(fh, dpi=dpi, format="png")))
        plt.close(fig)
    return paths


class RunStore:
    """The files of one loop (a pool lane, a seed's round 0, a stream run) under ``folder``.

    Args:
        folder: created if missing.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def __repr__(self) -> str:
        return f"RunStore({str(self.folder)!r})"

    # ------------------------------------------------------------------ tables

    def table(self, name: str) -> pd.DataFrame:
        """``<name>.csv`` (an empty frame if it does not exist yet).

        Raises:
            CheckpointError: the file exists but cannot be read.
        """
        path = self.folder / f"{name}.csv"
        if not path.is_file():
            return pd.DataFrame()
        try:
            return pd.read_csv(path)
        except (OSError, ValueError, pd.errors.ParserError):
            raise CheckpointError(f"{path}: unreadable; move {self.folder} away to start afresh") from None

    def write(self, name: str, frame: pd.DataFrame) -> None:
        """Replace ``<name>.csv`` by ``frame``, atomically."""
        write_csv(self.folder / f"{name}.csv", frame)

    def append(self, name: str, rows: pd.DataFrame | list[dict]) -> None:
        """Append rows to ``<name>.csv`` (rewritten atomically)."""
        rows = pd.DataFrame(rows) if isinstance(rows, list) else rows
        old = self.table(name)
        self.write(name, rows if old.empty else pd.concat([old, rows], ignore_index=True))

    # ------------------------------------------------------------------ arrays

    def save_arrays(self, name: str, arrays: Mapping[str, np.ndarray]) -> None:
        """``<name>.npz``, replaced atomically."""
        write_npz(self.folder / f"{name}.npz", arrays)

    def arrays(self, name: str) -> dict[str, np.ndarray] | None:
        """The arrays of ``<name>.npz``, or None if it does not exist.

        Raises:
            CheckpointError: the file exists but cannot be read.
        """
        path = self.folder / f"{name}.npz"
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            raise CheckpointError(f"{path}: unreadable; what it holds cannot be reused — move "
                                  f"{self.folder} away to start afresh") from None

    # ------------------------------------------------------------------ fits

    def round_dir(self, r: int) -> Path:
        """``round-<r>/`` (created)."""
        path = self.folder / round_name(r)
        path.mkdir(exist_ok=True)
        return path

    def has_fit(self, r: int) -> bool:
        """Whether round r's fit was saved completely (delete its model.pt to retrain it)."""
        path = self.folder / round_name(r)
        return (path / "metrics.json").is_file() and (path / "model.pt").is_file()

    def fitted_rounds(self) -> list[int]:
        """The rounds whose fit was saved completely (`has_fit`), in order."""
        names = (p.parent.name.removeprefix("round-") for p in self.folder.glob("round-*/metrics.json"))
        return sorted(int(r) for r in names if r.isdigit() and self.has_fit(int(r)))

    def save_fit(self, r: int, fit: Fit) -> None:
        """Round r's model, then its metrics (metrics.json last: its presence means complete)."""
        folder = self.round_dir(r)
        save_model(fit.model, folder / "model.pt", meta={"alpha": fit.alpha, "tau": fit.tau})
        write_text(folder / "metrics.json", json.dumps(fit.record(), indent=2))

    def fit_or_load(self, r: int, x: torch.Tensor, train: Callable[[], Fit]) -> tuple[Fit, bool]:
        """Round r's fit: read back (`load_fit`) where it was saved completely — a rerun after
        an interruption — else ``train()``, saved (`save_fit`) before it is returned.

        Args:
            r: the round.
            x: (N, D) the data round r trains on (the latents of a read-back fit).
            train: makes the fit.

        Returns:
            The fit, and whether it was read back.
        """
        if self.has_fit(r):
            return self.load_fit(r, x), True
        fitted = train()
        self.save_fit(r, fitted)
        return fitted, False

    def load_fit(self, r: int, x: torch.Tensor) -> Fit:
        """Round r's fit as `save_fit` wrote it, its latents recomputed from its training data.

        Args:
            x: (N, D) the data round r trained on.

        Raises:
            CheckpointError: a missing or corrupt model or metrics file.
        """
        folder = self.folder / round_name(r)
        model, _ = load_model(folder / "model.pt")
        try:
            metrics = json.loads((folder / "metrics.json").read_text())
        except (OSError, ValueError):
            raise CheckpointError(f"{folder / 'metrics.json'}: unreadable round metrics; "
                                  f"delete {folder} to retrain that round") from None
        return Fit.from_record(model, model.encoder_means(x), metrics)
