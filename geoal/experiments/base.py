"""The experiment interface and its registry.

An experiment is everything that differs between the paper's three settings: its ``data``
section of the config, its pre-run checks, its data, and — for a stream experiment — its
oracle, its extra per-round metrics and its figures. The loops (`geoal.pool`, `geoal.stream`)
and the flows are the same for every experiment.

How to add one, in one file: docs/ARCHITECTURE.md, "How to add an experiment"
(`tests/test_experiments.py` adds one and runs it through the real stream flow).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np

from geoal.config import DataSection, ExperimentConfig
from geoal.data import npz_columns
from geoal.decision import get_rule
from geoal.errors import ConfigError
from geoal.registry import EXPERIMENTS, add_experiment, get_experiment

__all__ = ["EXPERIMENTS", "Experiment", "PoolExperiment", "StreamExperiment", "anchor_points",
           "experiment", "get_experiment", "register"]

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

    from geoal.data import Dataset
    from geoal.fit import Fit
    from geoal.oracle import Oracle
    from geoal.store import RunStore
    from geoal.stream import StreamRound

class Experiment(ABC):
    """One experiment of a run, built from the run's config.

    Subclasses set ``kind`` and a nested ``Data`` section (a `DataSection` whose ``kind`` is
    ``Literal[kind]``) and derive from `PoolExperiment` or `StreamExperiment`.

    Args:
        cfg: the run's config; ``cfg.data`` is an instance of ``Data``.
    """

    kind: ClassVar[str]
    """The name in ``data.kind``."""
    Data: ClassVar[type[DataSection]]
    """The experiment's ``data`` section."""
    loop: ClassVar[Literal["pool", "stream"]]
    """Which active-learning loop (and flow) runs it."""

    def __init__(self, cfg: ExperimentConfig):
        self.cfg = cfg

    @classmethod
    def observation_dim(cls, data: DataSection) -> int | None:
        """D of the experiment's observations given its data section (the default of
        ``model.x_dim``): the class's ``x_dim``, or the columns of a `FileData`'s observations;
        None when it cannot be told without the data (then `check` fails)."""
        if isinstance(data, FileData):
            return npz_columns(data.path, data.observations)
        return getattr(cls, "x_dim", None)

    @abstractmethod
    def check(self) -> None:
        """Everything the experiment can reject before a run exists (`ConfigError`,
        `DataError`): called by ``geoal run`` and again at the flow's entry. `PoolExperiment`
        and `StreamExperiment` implement it."""

    @abstractmethod
    def run_arrays(self) -> dict[str, np.ndarray]:
        """The arrays a run keeps as its ``data.npz`` (made once per run) and logs as the MLflow
        datasets named in `DATASETS`."""

    DATASETS: ClassVar[dict[str, str]]
    """The arrays of `run_arrays` logged as MLflow datasets, each with its context."""


class FileData(DataSection):
    """A ``data`` section that names a user's .npz file."""

    observations: ClassVar[str]
    """The file's array whose columns are the observations' D."""
    path: str
    """Path to the .npz file (relative paths are taken from the working directory)."""


class PoolExperiment(Experiment):
    """A pool-based experiment: training, test and pool arrays; strategies pick from the pool."""

    loop = "pool"

    DATASETS = {"train": "training", "test": "test", "pool": "pool"}

    @abstractmethod
    def dataset(self) -> Dataset:
        """The training, test and pool data (checked against ``cfg.model``)."""

    def run_arrays(self) -> dict[str, np.ndarray]:
        """`dataset` as arrays (`geoal.data.Dataset.arrays`)."""
        return self.dataset().arrays()

    def check(self) -> None:
        """The data load and fit the model, the strategies resolve, the pool holds the budget."""
        from geoal.pool import check_run

        check_run(self.cfg, self.dataset())

    def figures(self, dataset: Dataset, rounds: pd.DataFrame, acquired: pd.DataFrame,
                round_zero: Fit) -> dict[str, Figure]:
        """The comparison's figures: error curves (overall and per region), the first seed's
        picks in observation space, the round-0 log MF map with the first picks.

        Args:
            dataset: the experiment's data (`dataset`).
            rounds: every lane's rounds.csv.
            acquired: every lane's acquired.csv.
            round_zero: the first seed's round-0 fit.
        """
        import torch

        from geoal import plots, report
        from geoal.geometry import log_mf_grid

        cfg, acq = self.cfg, self.cfg.acquisition
        panels = {}
        for col in report.error_columns(rounds):
            name = "overall" if col == report.ERROR else col.removeprefix(report.ERROR + "_")
            panels[name] = {s: np.stack([report.carried(g.sort_values("round")[col], acq.rounds)
                                         for _, g in lane.groupby("seed")])
                            for s, lane in rounds.groupby("strategy", sort=False)}
        seed = acq.seeds[0]
        picks = {s: acquired[(acquired["strategy"] == s) & (acquired["seed"] == seed)]
                 for s in acq.strategy_names}
        xcols = [f"x_{d}" for d in range(dataset.dim)]
        figs = {"error_curves.png": plots.error_curves(
            np.arange(acq.rounds + 1), panels,
            title=f"{cfg.name}: test reconstruction error, mean ± std over seeds")}
        if dataset.dim >= 2:  # drawn in the first two coordinates
            figs["acquired_points.png"] = plots.acquired_points(
                dataset.train, {s: p[xcols].to_numpy() for s, p in picks.items()},
                {s: p["round"].to_numpy() for s, p in picks.items()}, pool=dataset.pool,
                title=f"{cfg.name}: points acquired in rounds 0..{acq.rounds - 1} (seed {seed})")
        if cfg.model.z_dim == 2:
            model, z = round_zero.model, round_zero.latents  # (N, 2): the training set's latents
            first = {s: model.encoder_means(torch.as_tensor(p[p["round"] == 0][xcols].to_numpy(),
                                                            dtype=torch.float32)).numpy()
                     for s, p in picks.items()}
            figs["latent_mf.png"] = plots.latent_mf_map(
                log_mf_grid(model.embedding, z), z, marks=first,
                title=f"{cfg.name}: log MF of the round-0 model (seed {seed}), first picks")
        return figs


class StreamExperiment(Experiment):
    """A stream-based experiment: initial data, an oracle that demonstrates movements between
    anchors and judges decoded trajectories."""

    loop = "stream"
    x_dim: ClassVar[int]
    """The observation dimension the model must have (``model.x_dim``)."""

    DATASETS = {"initial": "training", "anchors": "anchors"}

    @abstractmethod
    def initial_data(self) -> np.ndarray:
        """(N, D) float32: the data round 0 trains on."""

    def run_arrays(self) -> dict[str, np.ndarray]:
        """``initial`` (`initial_data`) and ``anchors`` (the oracle's anchor observations)."""
        return {"initial": self.initial_data(), "anchors": self.oracle.anchor_observations()}

    @abstractmethod
    def make_oracle(self) -> Oracle:
        """The experiment's oracle (built once per experiment object, see `oracle`)."""

    @cached_property
    def oracle(self) -> Oracle:
        """The oracle of this run."""
        return self.make_oracle()

    def check(self) -> None:
        """The model fits the observations, the latent space is 2-D (the loop's figures are
        latent maps) and the runner is sequential (one loop: nothing to spread)."""
        cfg = self.cfg
        if cfg.runner.kind != "sequential":
            raise ConfigError(f"runner.kind: the {self.kind} flow is one loop whose rounds "
                              "each need the previous round's demonstrations, so Dask has nothing "
                              "to run in parallel; drop --runner dask (it spreads the pool flow's lanes)")
        if cfg.model.x_dim != self.x_dim:
            raise ConfigError(f"model.x_dim: {self.x_reason()}, got {cfg.model.x_dim}")
        if cfg.model.z_dim != 2:
            raise ConfigError(f"model.z_dim: the {self.kind} flow draws a 2-D latent map, got "
                              f"{cfg.model.z_dim}")
        get_rule(cfg.stream.decision)  # an unknown rule or a bad parameter, before the run

    def x_reason(self) -> str:
        """Why the observations have ``x_dim`` dimensions (for the error message)."""
        return f"the {self.kind} observations have D = {self.x_dim}"

    def round_metrics(self, record: StreamRound) -> dict[str, float]:
        """The experiment's own metrics of a round, beyond the loop's (none by default)."""
        return {}

    def round_figures(self, record: StreamRound) -> dict[str, Figure]:
        """Figures of a round: the log MF map with the geodesics and their anchors."""
        from geoal import plots
        from geoal.geometry import log_mf_grid

        model, z = record.fit.model, record.fit.latents
        trajs = record.trajectories
        return {"latent_mf.png": plots.latent_mf_map(
            log_mf_grid(model.embedding, z), z, curves=[t.geodesic.points.numpy() for t in trajs],
            curve_labels=[curve_label(t) for t in trajs],
            point_labels=anchor_points(record),
            title=f"{self.cfg.name}: log MF, round {record.round} (τ = {record.fit.tau:.3g})")}

    def final_figures(self, store: RunStore, last_round: int) -> dict[str, Figure]:
        """Figures of the whole run, drawn from the run's files once the loop has ended (none
        by default)."""
        return {}


def curve_label(t) -> str:
    """A trajectory's legend entry: its pair and its deciding rule's ratio (a `Trajectory`)."""
    return f"{t.name} ({t.max_mf_over_tau:.2g}τ)" if t.rule == "mf" else f"{t.name} ({t.rule} {t.ratio:.2g})"


def anchor_points(record: StreamRound) -> dict[str, np.ndarray]:
    """A1, A2, … → (2,) latent: the start and end of the round's geodesics."""
    ends = {}
    for t in record.trajectories:
        ends[f"A{t.pair.i + 1}"] = t.geodesic.points[0].numpy()
        ends[f"A{t.pair.j + 1}"] = t.geodesic.points[-1].numpy()
    return dict(sorted(ends.items(), key=lambda kv: int(kv[0][1:])))


def register(cls: type[Experiment]) -> type[Experiment]:
    """Class decorator: add an experiment to the registry (`geoal.registry.EXPERIMENTS`) under
    its ``kind``.

    Raises:
        TypeError: no ``kind``, or no nested ``Data`` section whose ``kind`` defaults to it.
        ValueError: another class is registered under that kind.
    """
    return add_experiment(cls)


def experiment(cfg: ExperimentConfig) -> Experiment:
    """The experiment a config names, built from it."""
    return get_experiment(cfg.data.kind)(cfg)
