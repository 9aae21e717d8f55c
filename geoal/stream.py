"""Stream-based active learning (paper Sections pendulum_experiment, robot_experiment).

Round r (`stream_round`):
    train on the data set ∪ the demonstrations requested so far (from scratch, the paper's
    "retrained with the new data") → calibrate α → τ → the decision rules' thresholds
    (`geoal.decision.calibrate`)
    → for each pair of anchors (A1→A2, …): geodesic between the encoder means of the anchors'
      clean observations, every rule's statistic along it (the paper's: max MF, eq. acqfct on
      the curve), decoded frames
    → every pair whose statistic exceeds its threshold under ``stream.decision`` (the paper's:
      max MF > τ) requests a demonstration of that movement from the oracle; its frames join the
      training data of round r + 1.
The loop stops when no trajectory exceeds, or after ``stream.rounds`` retrainings. The decision
uses only points along the geodesics (stream-based: no pool is scored).

Files (`geoal.store.RunStore`), written in this order in every round:
    round-<r>/model.pt, metrics.json   the round's fit
    demos.npz          every demonstration recorded: observations (M, D), states (M, S),
                       round (M,), pair (M,) index into the pairs, demo (M,) index in its request
    round-<r>/trajectories.npz         points, t, mf, frame_t, frames, frame_mf per pair
    trajectories.csv   one row per (round, pair): max_mf, max_mf_over_tau, ratio_<rule> of the
                       other rules, rule, ratio (the deciding rule's), exceeds, length, the
                       oracle's figures
    rounds.csv         one row per round: `geoal.fit.Fit.metrics`, n_demonstrations,
                       n_exceeding, per-pair figures, the experiment's extra metrics, requested
Resume (`StreamState.read`): rounds in rounds.csv are done; the round in progress reuses its
saved fit and its recorded demonstrations — a demonstration is never asked for twice.

No MLflow or Prefect here: the caller passes ``on_round`` to record each round where it wants.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
import torch

from geoal import stop
from geoal.config import ExperimentConfig, StreamConfig
from geoal.decision import Decisions, Observed, along, calibrate
from geoal.errors import CheckpointError, ConfigError
from geoal.fit import Fit, fit
from geoal.geometry import (
    Geodesic,
    GeodesicOptions,
    LatentGraph,
    constant_speed,
    geodesic,
    resample,
)
from geoal.model import load_model
from geoal.oracle import Demonstration, Oracle
from geoal.seeding import derive_seed, restart_seed
from geoal.selection import CheckPairs, check_pairs, errors
from geoal.store import DATA, DEMOS, ROUNDS, TRAJECTORIES, RunStore, write_npz

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Pair:
    """A trajectory's anchors, 0-based: from anchor ``i`` to anchor ``j``. Its ``name`` (A1A2
    for (0, 1)) is the suffix of the pair's metrics."""

    i: int
    j: int

    @property
    def name(self) -> str:
        return f"A{self.i + 1}A{self.j + 1}"


def pairs(n_anchors: int, cyclic: bool) -> list[Pair]:
    """Consecutive anchor pairs, and the last back to the first when ``cyclic``."""
    out = [Pair(i, i + 1) for i in range(n_anchors - 1)]
    if cyclic and n_anchors > 2:
        out.append(Pair(n_anchors - 1, 0))
    return out


@dataclass(frozen=True)
class Recorded:
    """A demonstration with its provenance."""

    round: int
    """The round after which it was requested (it trains rounds > round)."""
    pair: int
    """Index of its pair in `pairs`."""
    index: int
    """Its index among the pair's demonstrations of that round."""
    demo: Demonstration


@dataclass
class Trajectory:
    """A geodesic between two anchors and what was measured along it."""

    pair: Pair
    geodesic: Geodesic
    """The curve, its length and its MF at latent-equispaced samples."""
    tau: float
    """The round's threshold."""
    frame_t: np.ndarray
    """(F,) fractions of latent arc length of the decoded frames (`frame_points`)."""
    frames: np.ndarray
    """(F, D) decoder means at the frames."""
    frame_mf: np.ndarray
    """(F,) MF at the frames (interpolated from the dense samples)."""
    rule: str
    """The rule that decides (``stream.decision``)."""
    ratios: dict[str, float]
    """Every rule's statistic / threshold (`geoal.decision.Decisions.ratios`)."""
    metrics: dict[str, float] = field(default_factory=dict)
    """The oracle's figures (`Oracle.measure`)."""

    @property
    def name(self) -> str:
        return self.pair.name

    @property
    def max_mf_over_tau(self) -> float:
        """Largest MF along the curve divided by τ: the paper's rule asks above 1."""
        return self.geodesic.max_mf / self.tau

    @property
    def ratio(self) -> float:
        """The deciding rule's statistic / threshold: > 1 requests a demonstration."""
        return self.ratios[self.rule]

    @property
    def exceeds(self) -> bool:
        """Whether the deciding rule flags the curve."""
        return self.ratio > 1.0

    def row(self) -> dict[str, float | str | bool]:
        """A flat record (trajectories.csv)."""
        g = self.geodesic
        others = {f"ratio_{n}": v for n, v in self.ratios.items() if n != "mf"}
        return {"pair": self.name, "max_mf": g.max_mf, "max_mf_over_tau": self.max_mf_over_tau,
                **others, "rule": self.rule, "ratio": self.ratio, "exceeds": self.exceeds,
                "length": g.length, "mf_spacing": g.mf_spacing, "geodesic_seconds": g.seconds,
                **self.metrics}

    def arrays(self) -> dict[str, np.ndarray]:
        """The curve and frames as round-<r>/trajectories.npz holds them (keys ``<pair>_…``)."""
        g = self.geodesic
        return {f"{self.name}_points": g.points.numpy(), f"{self.name}_t": g.t.numpy(),
                f"{self.name}_mf": g.mf.numpy(), f"{self.name}_frames": self.frames,
                f"{self.name}_frame_t": self.frame_t, f"{self.name}_frame_mf": self.frame_mf}


def _graph_latents(fit_: Fit, cfg: StreamConfig) -> torch.Tensor:
    step = -(-len(fit_.latents) // cfg.geodesic_graph_latents)  # ceil: at most that many
    return fit_.latents[::step]


def geodesic_options(cfg: StreamConfig) -> GeodesicOptions:
    """The geodesic solver's settings a stream run uses (the rest at their defaults)."""
    return GeodesicOptions(graph=cfg.geodesic_graph, edge_subdivisions=cfg.geodesic_subdivisions)


def round_graph(fit_: Fit, ends: torch.Tensor, cfg: StreamConfig) -> LatentGraph | None:
    """The latent graph a round's decisions share (its edges weighed once; None for a method
    without a graph). ``ends`` (A, d): the latents its box must cover (the anchors)."""
    if not cfg.geodesic_method.startswith("graph"):
        return None
    return LatentGraph.build(fit_.model.embedding, _graph_latents(fit_, cfg), geodesic_options(cfg), ends)


def decide(fit_: Fit, z0: torch.Tensor, z1: torch.Tensor, cfg: StreamConfig,
           graph: LatentGraph | None = None) -> Geodesic:
    """One stream decision: the geodesic from z0 to z1 (d,) under ``fit_``'s model and the MF
    along it (paper eq. acqfct on the curve); it asks for a demonstration when its max MF
    exceeds ``fit_.tau``. ``graph``: the round's `round_graph` (None builds one for the pair)."""
    return geodesic(fit_.model.embedding, z0, z1, method=cfg.geodesic_method,
                    n_points=cfg.geodesic_points, latents=_graph_latents(fit_, cfg),
                    options=geodesic_options(cfg), graph=graph)


def frame_points(g: Geodesic, f, cfg: StreamConfig) -> tuple[torch.Tensor, np.ndarray]:
    """Where a trajectory's ``cfg.frames`` frames are decoded (``cfg.frame_spacing``): (F, d)
    latents and (F,) their fractions of the geodesic's latent arc length."""
    if cfg.frame_spacing == "latent":  # equal latent length, for comparison (StreamConfig)
        return resample(g.points, cfg.frames), np.linspace(0.0, 1.0, cfg.frames)
    # constant speed under G: the geodesic as the paper follows it (StreamConfig.frame_spacing)
    dense = resample(g.points, geodesic_options(cfg).mf_points)  # (M, d): chords short against MF changes
    points, t = constant_speed(dense, cfg.frames, f)
    return points, t.numpy()


def round_decisions(fit_: Fit, cfg: StreamConfig, seed: int, r: int, n_initial: int,
                    x: torch.Tensor | None = None, graph: LatentGraph | None = None) -> Decisions:
    """Round r's decision rules, calibrated under ``fit_``'s model (reference curves drawn from
    the run's ``seed`` and the round, through the first ``n_initial`` training latents — the
    initial data — or all of them, as ``cfg.reference.data`` says). ``x`` (N, D): the training
    data in the order of ``fit_.latents``, which ``cfg.reference.max_observation_edge`` and the
    rules that read the data (`geoal.decision.NearestData`) need. ``graph``: the round's
    `round_graph`, which geodesic references (``cfg.reference.curve``) start from as the
    decisions do (None builds one over the training latents)."""
    n = n_initial if cfg.reference.data == "initial" else len(fit_.latents)
    f = fit_.model.embedding
    data = None if x is None else Observed.of(f, fit_.latents, x)
    solve = None
    if cfg.reference.curve == "geodesic":
        if graph is None:
            graph = round_graph(fit_, fit_.latents[:0], cfg)

        def solve(z0: torch.Tensor, z1: torch.Tensor) -> torch.Tensor:  # (T, d), as `decide`
            return decide(fit_, z0, z1, cfg, graph).points
    return calibrate(cfg.decision, f, fit_.latents[:n], fit_.tau, cfg.reference,
                     derive_seed(seed, "reference", r), None if x is None else x[:n], data, solve)


def judge(decisions: Decisions, fit_: Fit, points: torch.Tensor, n: int) -> dict[str, float]:
    """Every rule's ratio for the curve through ``points`` (T, d), read at ``n`` points equally
    spaced in latent arc length (a geodesic's dense MF samples: n = len(g.t))."""
    return decisions.ratios(along(fit_.model.embedding, resample(points, n), data=decisions.data))


def anchor_latents(fit_: Fit, oracle: Oracle) -> torch.Tensor:
    """The oracle's anchors encoded under ``fit_``'s model: (A, d)."""
    return fit_.model.encoder_means(torch.as_tensor(oracle.anchor_observations()))


def trajectories(fit_: Fit, oracle: Oracle, cfg: StreamConfig, decisions: Decisions,
                 shown: Sequence[Demonstration] = (), graph: LatentGraph | None = None
                 ) -> list[Trajectory]:
    """Geodesics between the anchors' latents under ``fit_``'s model, every rule's statistic
    along them, their decoded frames and the oracle's figures of them. ``graph``: the round's
    `round_graph` over the anchors (None builds it)."""
    anchors = anchor_latents(fit_, oracle)  # (A, d)
    if graph is None:  # one graph for the round's pairs
        graph = round_graph(fit_, anchors, cfg)
    out = []
    for pair in pairs(len(anchors), cfg.cyclic):
        stop.check()  # a geodesic takes up to seconds
        out.append(trajectory(fit_, oracle, cfg, decisions, pair, anchors[pair.i],
                              anchors[pair.j], graph, shown))
    return out


def trajectory(fit_: Fit, oracle: Oracle, cfg: StreamConfig, decisions: Decisions, pair: Pair,
               z0: torch.Tensor, z1: torch.Tensor, graph: LatentGraph | None,
               shown: Sequence[Demonstration] = ()) -> Trajectory:
    """The geodesic from z0 to z1 (d,) under ``fit_``'s model (on the round's ``graph``), every
    rule's statistic along it, its decoded frames and the oracle's figures of them; ``pair``
    labels it."""
    g = decide(fit_, z0, z1, cfg, graph)
    points, frame_t = frame_points(g, fit_.model.embedding, cfg)  # (F, d), (F,)
    with torch.no_grad():
        frames = fit_.model.decoder_mean(points).numpy()  # (F, D)
    frame_mf = np.interp(frame_t, g.t.numpy(), g.mf.numpy())
    return Trajectory(pair, g, fit_.tau, frame_t, frames, frame_mf, decisions.rule,
                      judge(decisions, fit_, g.points, len(g.t)), oracle.measure(frames, shown))


def check_errors(fit_: Fit, cfg: StreamConfig, seed: int, x: torch.Tensor,
                 checks: CheckPairs) -> int:
    """How many of the check pairs (rows of the training data x (N, D)) round 0's decision
    under ``fit_`` gets wrong (`geoal.selection.errors`): each pair's geodesic judged as a
    trajectory is, by the rule and references the round then decides with."""
    z = fit_.latents  # (N, d)
    graph = round_graph(fit_, torch.cat([z[checks.first], z[checks.second]]), cfg)
    decisions = round_decisions(fit_, cfg, seed, 0, len(x), x, graph)
    flagged = []
    for i, j in zip(checks.first, checks.second, strict=True):
        stop.check()
        g = decide(fit_, z[i], z[j], cfg, graph)
        flagged.append(judge(decisions, fit_, g.points, len(g.t))[decisions.rule] > 1)
    return errors(np.array(flagged), checks)


def initial_check_pairs(x: torch.Tensor, cfg: StreamConfig, seed: int) -> CheckPairs:
    """The check pairs (`geoal.selection.check_pairs`, ``cfg.check_pairs`` of each kind) that
    judge round 0's restarts on the initial data x (N, D), drawn from the run's ``seed``.

    Raises:
        ConfigError: the data have no part to pair, with the fix.
    """
    try:
        return check_pairs(x, cfg.check_pairs,
                           torch.Generator().manual_seed(derive_seed(seed, "check")))
    except ValueError as e:
        raise ConfigError(f"stream.initial_restarts: {cfg.initial_restarts} restarts are judged "
                          f"on check pairs of the initial data, which has none ({e}); train "
                          "once with --set stream.initial_restarts=1") from e


def initial_fit(cfg: ExperimentConfig, x: torch.Tensor, seed: int) -> Fit:
    """Round 0's fit on the initial data x (N, D): one training, or with
    ``stream.initial_restarts`` > 1 that many from derived seeds, the one with the fewest
    `check_errors` kept (a deviation, named in `geoal.config.StreamConfig.initial_restarts`).
    The kept fit's metrics add ``initial_restart`` (its index), ``check_errors`` and the
    trainings' total ``train_seconds``."""
    scfg = cfg.stream
    if scfg.initial_restarts == 1:
        return fit(cfg, x, seed, n_initial=len(x))
    checks = initial_check_pairs(x, scfg, seed)  # before any training: nothing half-written
    fits, errs = [], []
    for k in range(scfg.initial_restarts):
        fits.append(fit(cfg, x, restart_seed(seed, k), n_initial=len(x)))
        errs.append(check_errors(fits[-1], scfg, seed, x, checks))
    kept = int(np.argmin(errs))  # the first of the fewest
    log.info("round 0: %d restarts err on %s of %d check pairs; kept restart %d",
             len(fits), ", ".join(map(str, errs)), len(checks.across), kept)
    seconds = sum(f.metrics["train_seconds"] for f in fits)
    return replace(fits[kept], metrics={**fits[kept].metrics, "train_seconds": seconds,
                                        "initial_restart": float(kept),
                                        "check_errors": float(errs[kept])})


@dataclass
class StreamRound:
    """One round: the fit, its trajectories, and what it requested."""

    round: int
    fit: Fit
    decisions: Decisions
    """The round's rules and thresholds."""
    trajectories: list[Trajectory]
    requested: list[Pair]
    """Pairs whose demonstrations were requested after this round (empty: none, or last round)."""
    trained_on: tuple[Recorded, ...]
    """The demonstrations this round trained on (rounds < this one)."""
    recorded: tuple[Recorded, ...]
    """The demonstrations recorded after this round."""
    extra: dict[str, float] = field(default_factory=dict)
    """The experiment's own metrics of the round (`geoal.experiments.StreamExperiment.round_metrics`)."""

    @property
    def n_demonstrations(self) -> int:
        """Demonstrations recorded up to and including this round."""
        return len(self.trained_on) + len(self.recorded)

    def metrics(self) -> dict[str, float]:
        """The round's scalars: fit metrics, counts, per-pair max MF / τ and figures, extras."""
        out = self.fit.record() | self.decisions.metrics() | {
            "n_demonstrations": float(self.n_demonstrations),
            "n_exceeding": float(sum(t.exceeds for t in self.trajectories))}
        for t in self.trajectories:
            out[f"max_mf_over_tau_{t.name}"] = t.max_mf_over_tau
            out[f"ratio_{t.name}"] = t.ratio
            out |= {f"ratio_{n}_{t.name}": v for n, v in t.ratios.items() if n != "mf"}
            out |= {f"{k}_{t.name}": v for k, v in t.metrics.items()}
        return out | self.extra


@dataclass(frozen=True)
class StreamState:
    """Where the stream loop stands between rounds."""

    round: int
    """The next round to run."""
    demos: tuple[Recorded, ...] = ()
    """Every demonstration recorded, by (round, pair, index); those of round ``round`` were
    recorded before an interruption and are reused."""
    stopped: bool = False
    """The loop has ended (nothing exceeded τ, or the round limit)."""

    def shown(self) -> tuple[Recorded, ...]:
        """The demonstrations round ``round`` trains on."""
        return tuple(d for d in self.demos if d.round < self.round)

    @classmethod
    def read(cls, store: RunStore, cfg: StreamConfig) -> StreamState:
        """The state the files describe (nothing yet: round 0); drops trajectory rows of a
        round that did not finish.

        Raises:
            CheckpointError: a file is unreadable.
        """
        done, rows, stored = store.table(ROUNDS), store.table(TRAJECTORIES), store.arrays(DEMOS)
        start = len(done)
        if len(rows) and (rows["round"] >= start).any():
            store.write(TRAJECTORIES, rows[rows["round"] < start])
        stopped = start > cfg.rounds or (start > 0 and not requested_pairs(done)[-1])
        return cls(start, recorded(stored), stopped)


def requested_pairs(rounds: pd.DataFrame) -> list[list[str]]:
    """Per row of a rounds table, the pairs whose demonstrations that round requested: its
    ``requested`` column, pair names separated by spaces, read back as NaN where empty."""
    if "requested" not in rounds:
        return [[] for _ in range(len(rounds))]
    return [v.split() if isinstance(v, str) else [] for v in rounds["requested"]]


def recorded(stored: dict[str, np.ndarray] | None) -> tuple[Recorded, ...]:
    """The demonstrations in the arrays of a run's demos.npz (None: none yet)."""
    if stored is None:
        return ()
    keys = sorted({tuple(k) for k in np.stack([stored["round"], stored["pair"],
                                               stored["demo"]], 1).tolist()})
    return tuple(_recorded(stored, *key) for key in keys)


def round_fit(x0: np.ndarray, store: RunStore, r: int, x: torch.Tensor | None = None) -> Fit:
    """Round r's fit of a stream run, read back (nothing written): its model and τ, its latents
    from the data it trained on — ``x0`` (N, D) and the demonstrations recorded before r, or
    ``x``, that data as `round_data` read it already.

    Raises:
        CheckpointError: round r has no complete fit, or a file is unreadable.
    """
    if not store.has_fit(r):
        raise CheckpointError(f"{store.folder}: round {r} has no trained model (round-{r}/model.pt "
                              "and metrics.json)")
    return store.load_fit(r, round_data(x0, store, r) if x is None else x)


def shown_before(store: RunStore, r: int) -> list[Demonstration]:
    """The demonstrations a stream run recorded before round r, in the order round r trained
    on them (`round_data`)."""
    return [d.demo for d in recorded(store.arrays(DEMOS)) if d.round < r]


def round_data(x0: np.ndarray, store: RunStore, r: int) -> torch.Tensor:
    """(N, D) the data round r of a stream run trained on: ``x0`` and the demonstrations
    recorded before r (`shown_before`), in the order of its latents."""
    shown = [d.observations for d in shown_before(store, r)]
    return torch.as_tensor(np.concatenate([x0, *shown]), dtype=torch.float32)


@dataclass(frozen=True)
class RunDecision:
    """One decision made on a stream run's saved round (`decide_in_run`)."""

    name: str
    """The pair (``A2A3``) or the label of the two observations decided between."""
    round: int
    """The round whose model decided."""
    geodesic: Geodesic
    """The curve and the MF along it."""
    tau: float
    """That round's τ."""
    rule: str
    """The rule that decides (``stream.decision``)."""
    ratios: dict[str, float]
    """Every rule's statistic / threshold (`geoal.decision.Decisions.ratios`)."""
    graph_seconds: float
    """Wall time of the round's latent graph (built once per model)."""
    seconds: float
    """Wall time of the decision itself (`decide`)."""

    @property
    def exceeds(self) -> bool:
        """Whether the deciding rule asks for a demonstration."""
        return self.ratios[self.rule] > 1.0


def decide_in_run(store: RunStore, cfg: StreamConfig, seed: int, r: int | None = None,
                  pair: str | None = None, observations: np.ndarray | None = None,
                  label: str = "observations") -> RunDecision:
    """The stream decision that round r (None: the last trained) of a saved run makes between
    two of its anchors (``pair``, e.g. ``A2A3``) or between two observations (2, D): the
    round's model, its τ, its rules' thresholds (from the run's ``seed``) and its latent graph,
    as the loop built them (`trajectories`).

    Raises:
        ConfigError: no such pair or round, the run has no data.npz, or ``observations`` is
            not (2, D).
    """
    data = store.arrays(DATA)
    if data is None:
        raise ConfigError(f"{store.folder}: the run has no data.npz (its initial data and "
                          "anchors); decide on a run made by this version of geoal")
    rounds = store.fitted_rounds()
    r = rounds[-1] if r is None and rounds else r
    if r is None or r not in rounds:
        raise ConfigError(f"decide: the run in {store.folder} has no trained round {r} (it has: "
                          f"{', '.join(map(str, rounds)) or 'none'}); pass --round")
    x = round_data(data["initial"], store, r)  # (N, D) read once: the fit and its references
    fit_ = round_fit(data["initial"], store, r, x)
    encode = fit_.model.encoder_means
    anchors = encode(torch.as_tensor(data["anchors"], dtype=torch.float32))  # (A, d)
    if pair is not None:
        named = {p.name: p for p in pairs(len(anchors), cfg.cyclic)}
        if pair not in named:
            raise ConfigError(f"decide: --pair {pair}: the run's pairs are {', '.join(named)}")
        name, z0, z1 = pair, anchors[named[pair].i], anchors[named[pair].j]
    else:
        D = data["initial"].shape[1]
        if observations is None or observations.ndim != 2 or observations.shape != (2, D):
            got = None if observations is None else observations.shape
            raise ConfigError(f"decide: {label}: 'observations' must be (2, {D}): a start and an "
                              f"end; got {got}")
        z = encode(torch.as_tensor(np.asarray(observations, dtype=np.float32)))  # (2, d)
        name, z0, z1 = label, z[0], z[1]
        anchors = torch.cat([anchors, z])  # the graph's box covers them too
    t0 = time.perf_counter()
    graph = round_graph(fit_, anchors, cfg)
    t1 = time.perf_counter()
    g = decide(fit_, z0, z1, cfg, graph)
    seconds = time.perf_counter() - t1
    decisions = round_decisions(fit_, cfg, seed, r, len(data["initial"]), x, graph)
    return RunDecision(name, r, g, fit_.tau, decisions.rule,
                       judge(decisions, fit_, g.points, len(g.t)), t1 - t0, seconds)


def _recorded(stored: dict[str, np.ndarray], r: int, pair: int, index: int) -> Recorded:
    sel = (stored["round"] == r) & (stored["pair"] == pair) & (stored["demo"] == index)
    return Recorded(r, pair, index, Demonstration(stored["observations"][sel], stored["states"][sel]))


def _save_demos(store: RunStore, demos: Sequence[Recorded]) -> None:
    if not demos:
        return
    n = [len(d.demo.observations) for d in demos]
    states = [d.demo.states.reshape(k, -1) for d, k in zip(demos, n, strict=True)]
    width = max(s.shape[1] for s in states)  # a person's file may give no states: NaN columns
    states = [np.pad(s.astype(np.float64), ((0, 0), (0, width - s.shape[1])), constant_values=np.nan)
              for s in states]
    store.save_arrays(DEMOS, {
        "observations": np.concatenate([d.demo.observations.astype(np.float32) for d in demos]),
        "states": np.concatenate(states),
        "round": np.repeat([d.round for d in demos], n), "pair": np.repeat([d.pair for d in demos], n),
        "demo": np.repeat([d.index for d in demos], n)})


def stream_round(cfg: ExperimentConfig, x0: np.ndarray, oracle: Oracle, store: RunStore,
                 state: StreamState, seed: int,
                 round_metrics: Callable[[StreamRound], dict[str, float]] | None = None,
                 ) -> tuple[StreamRound, StreamState]:
    """Run round ``state.round`` (module docstring); its record and the next state."""
    scfg, r = cfg.stream, state.round
    shown = state.shown()
    x = torch.as_tensor(np.concatenate([x0, *(d.demo.observations for d in shown)]), dtype=torch.float32)
    # every round trains from the same seed: rounds differ only by their data (and, warm
    # started — not in the paper, `StreamConfig.warm_start` — by the model they start from)
    fitted, _ = store.fit_or_load(r, x, lambda: initial_fit(cfg, x, seed) if r == 0 else fit(
        cfg, x, seed, n_initial=len(x0),
        init=load_model(store.round_dir(r - 1) / "model.pt")[0] if scfg.warm_start else None))
    graph = round_graph(fitted, anchor_latents(fitted, oracle), scfg)  # the decisions' and the references'
    decisions = round_decisions(fitted, scfg, seed, r, len(x0), x, graph)
    trajs = trajectories(fitted, oracle, scfg, decisions, [d.demo for d in shown], graph)
    exceeding = [k for k, t in enumerate(trajs) if t.exceeds]
    requested = exceeding if r < scfg.rounds else []
    earlier = {(d.pair, d.index): d for d in state.demos if d.round == r}
    new = []
    for k in requested:
        pair = trajs[k].pair
        for d in range(scfg.demos_per_request):
            if (kept := earlier.pop((k, d), None)) is not None:
                new.append(kept)
                continue
            new.append(Recorded(r, k, d, oracle.demonstrate(pair.i, pair.j, scfg.demo_frames,
                                                            derive_seed(seed, "demo", r, k, d))))
            # recorded at once: a demonstration (a person's above all) survives a crash
            _save_demos(store, [*shown, *new, *earlier.values()])
    for key in earlier:  # recorded before an interruption but not requested again: kept
        log.warning("round %d: a demonstration recorded before the crash (pair %d, demo %d) was "
                    "not requested again; kept", r, *key)
    new = sorted([*new, *earlier.values()], key=lambda d: (d.pair, d.index))
    _save_demos(store, [*shown, *new])
    record = StreamRound(r, fitted, decisions, trajs, [trajs[k].pair for k in requested], shown,
                         tuple(new))
    if round_metrics is not None:
        record.extra = round_metrics(record)
    write_npz(store.round_dir(r) / f"{TRAJECTORIES}.npz",
              {k: v for t in trajs for k, v in t.arrays().items()})
    store.append(TRAJECTORIES, [{"round": r, **t.row()} for t in trajs])
    store.append(ROUNDS, [{"round": r, **record.metrics(),
                             "requested": " ".join(p.name for p in record.requested)}])
    log.info("round %d (%s): %s; τ %.3g; %s", r, decisions.rule,
             ", ".join(f"{t.name} {t.ratio:.2f}" for t in trajs), fitted.tau,
             f"requesting {', '.join(p.name for p in record.requested)}" if requested
             else ("no trajectory exceeds" if not exceeding else "round limit reached"))
    return record, StreamState(r + 1, (*shown, *new), stopped=not requested)


def run_stream(cfg: ExperimentConfig, x0: np.ndarray, oracle: Oracle, store: RunStore,
               seed: int | None = None,
               on_round: Callable[[StreamRound], None] | None = None,
               round_metrics: Callable[[StreamRound], dict[str, float]] | None = None,
               ) -> list[StreamRound]:
    """The stream loop (module docstring), continuing what an interrupted call left in ``store``.

    Args:
        cfg: experiment config (model, train, calibration, stream).
        x0: (N, D) the initial training data.
        oracle: anchors, demonstrations and figures of decoded trajectories.
        store: where the round files go.
        seed: run seed; None uses ``cfg.seed``.
        on_round: called after each round with its record (e.g. to log it).
        round_metrics: the experiment's own metrics of a round (kept in rounds.csv).

    Returns:
        The rounds this call ran, in order.
    """
    seed = cfg.seed if seed is None else seed
    state = StreamState.read(store, cfg.stream)
    if state.round:
        log.info("rounds 0..%d done in an earlier run%s", state.round - 1,
                 "" if state.stopped else ", continuing")
    rounds = []
    while not state.stopped:
        stop.check()
        record, state = stream_round(cfg, x0, oracle, store, state, seed, round_metrics)
        rounds.append(record)
        if on_round is not None:
            on_round(record)
    return rounds
