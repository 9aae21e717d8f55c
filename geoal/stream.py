"""Stream-based active learning (paper Sections pendulum_experiment, robot_experiment).

Round r:
    train on the data set ∪ the demonstrations requested so far (from scratch, the paper's
    "retrained with the new data") → calibrate α → τ
    → for each pair of anchors (A1→A2, …): geodesic between the encoder means of the anchors'
      clean observations, MF along it (paper eq. acqfct on the curve), decoded frames
    → every pair whose max MF exceeds τ requests a demonstration of that movement from the
      oracle; its frames join the training data of round r + 1.
The loop stops when no trajectory exceeds τ, or after ``stream.rounds`` retrainings. The decision
uses only points along the geodesics (stream-based: no pool is scored).

Files of the folder (rewritten atomically after every round; a crash loses at most the round in
progress and never a demonstration; `run_stream` continues from them):
    demos.npz          every requested demonstration: observations (M, D), states (M, S),
                       round (M,), pair (M,) index into the pairs, demo (M,) index in its request
    trajectories.csv   one row per (round, pair): max_mf, max_mf_over_tau, exceeds, length, the
                       oracle's smoothness figures
    rounds.csv         one row per round: `geoal.fit.Fit.metrics`, n_demonstrations, exceeding
    round-<r>/model.pt and round-<r>/trajectories.npz (points, t, mf, frame_t, frames per pair)

No MLflow or Prefect here: the flow passes ``on_round`` to record each round where it wants.
"""

from __future__ import annotations

import logging
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from geoal.config import ExperimentConfig, StreamConfig
from geoal.fit import Fit, fit
from geoal.geometry import Geodesic, GeodesicOptions, geodesic, resample
from geoal.model import CheckpointError, save_model
from geoal.oracle import Demonstration, Oracle
from geoal.seeding import derive_seed

log = logging.getLogger(__name__)


def pairs(n_anchors: int, cyclic: bool) -> list[tuple[int, int]]:
    """(i, j) anchor pairs: consecutive, and the last back to the first when ``cyclic``."""
    out = [(i, i + 1) for i in range(n_anchors - 1)]
    if cyclic and n_anchors > 2:
        out.append((n_anchors - 1, 0))
    return out


def pair_name(i: int, j: int) -> str:
    """A1A2 for (0, 1): the metric suffix of a pair."""
    return f"A{i + 1}A{j + 1}"


@dataclass
class Trajectory:
    """A geodesic between two anchors and what was measured along it."""

    name: str
    """Pair name, e.g. A2A3."""
    geodesic: Geodesic
    """The curve, its length and its MF at latent-equispaced samples."""
    tau: float
    """The round's threshold."""
    frame_t: np.ndarray
    """(F,) fractions of latent arc length of the decoded frames."""
    frames: np.ndarray
    """(F, D) decoder means at the frames."""
    frame_mf: np.ndarray
    """(F,) MF at the frames (interpolated from the dense samples)."""
    metrics: dict[str, float] = field(default_factory=dict)
    """The oracle's smoothness figures."""

    @property
    def max_mf_over_tau(self) -> float:
        """Largest MF along the curve divided by τ: > 1 requests a demonstration."""
        return self.geodesic.max_mf / self.tau

    @property
    def exceeds(self) -> bool:
        """Whether the MF along the curve exceeds τ anywhere."""
        return self.max_mf_over_tau > 1.0

    def row(self) -> dict[str, float | str | bool]:
        """A flat record (trajectories.csv)."""
        g = self.geodesic
        return {"pair": self.name, "max_mf": g.max_mf, "max_mf_over_tau": self.max_mf_over_tau,
                "exceeds": self.exceeds, "length": g.length, "mf_spacing": g.mf_spacing,
                "geodesic_seconds": g.seconds, **self.metrics}


def trajectories(fit_: Fit, oracle: Oracle, cfg: StreamConfig) -> list[Trajectory]:
    """Geodesics between the anchors' latents under ``fit_``'s model, MF along them (paper eq.
    acqfct on the curve) and their decoded frames."""
    model = fit_.model
    anchors = model.encoder_means(torch.as_tensor(oracle.anchor_observations()))  # (A, d)
    opts = GeodesicOptions(graph=cfg.geodesic_graph, edge_subdivisions=cfg.geodesic_subdivisions)
    step = -(-len(fit_.latents) // cfg.geodesic_graph_latents)  # ceil: at most that many
    graph_latents = fit_.latents[::step]
    out = []
    for i, j in pairs(len(anchors), cfg.cyclic):
        g = geodesic(model.embedding, anchors[i], anchors[j], method=cfg.geodesic_method,
                     n_points=cfg.geodesic_points, latents=graph_latents, options=opts)
        points = resample(g.points, cfg.frames)  # (F, d), equal latent arc length
        with torch.no_grad():
            frames = model.decoder_mean(points).numpy()  # (F, D)
        frame_t = np.linspace(0.0, 1.0, cfg.frames)
        frame_mf = np.interp(frame_t, g.t.numpy(), g.mf.numpy())
        out.append(Trajectory(pair_name(i, j), g, fit_.tau, frame_t, frames, frame_mf,
                              oracle.measure(frames)))
    return out


@dataclass
class StreamRound:
    """One round: the fit, its trajectories, and what it requested."""

    round: int
    fit: Fit
    trajectories: list[Trajectory]
    requested: list[str]
    """Pairs whose demonstrations were requested after this round (empty: none, or last round)."""
    n_demonstrations: int
    """Demonstrations requested up to and including this round."""

    def metrics(self) -> dict[str, float]:
        """The round's scalars: fit metrics, per-pair max MF / τ and smoothness, counts."""
        out = self.fit.metrics() | {"n_demonstrations": float(self.n_demonstrations),
                                    "n_exceeding": float(sum(t.exceeds for t in self.trajectories))}
        for t in self.trajectories:
            out[f"max_mf_over_tau_{t.name}"] = t.max_mf_over_tau
            out |= {f"{k}_{t.name}": v for k, v in t.metrics.items()}
        return out


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    os.replace(tmp, path)


def _save_csv(frame: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    frame.to_csv(tmp, index=False)
    os.replace(tmp, path)


def read_demos(folder: Path) -> dict[str, np.ndarray] | None:
    """The demonstrations recorded in ``folder`` (demos.npz), or None."""
    path = Path(folder) / "demos.npz"
    if not path.exists():
        return None
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def run_stream(
    cfg: ExperimentConfig,
    x0: np.ndarray,
    oracle: Oracle,
    folder: Path,
    seed: int | None = None,
    on_round: Callable[[StreamRound], None] | None = None,
) -> list[StreamRound]:
    """The stream loop (module docstring).

    Continues what an interrupted call left in ``folder``: rounds listed in rounds.csv are not
    recomputed, and demonstrations recorded in demos.npz are reused, never asked for again (the
    round in progress is retrained; training is deterministic under the seed).

    Args:
        cfg: experiment config (model, train, calibration, stream).
        x0: (N, D) the initial training data.
        oracle: anchors, demonstrations and smoothness figures.
        folder: where the round files go (created).
        seed: run seed; None uses ``cfg.seed``.
        on_round: called after each round with its record (e.g. to log it).

    Returns:
        The rounds this call ran, in order.
    """
    scfg = cfg.stream
    seed = cfg.seed if seed is None else seed
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    pair_list = pairs(len(oracle.anchor_observations()), scfg.cyclic)
    names = [pair_name(i, j) for i, j in pair_list]
    rows, round_rows, stored = _read_state(folder)
    start = len(round_rows)
    obs: list[np.ndarray] = []
    states: list[np.ndarray] = []
    tags: list[np.ndarray] = []  # (F, 3): round, pair, demo
    earlier: dict[tuple[int, int, int], Demonstration] = {}  # recorded, round not finished

    def add(key: tuple[int, int, int], demo: Demonstration) -> None:  # (round, pair, demo)
        obs.append(demo.observations.astype(np.float32))
        states.append(demo.states.reshape(len(demo.observations), -1))
        tags.append(np.tile(key, (len(demo.observations), 1)))

    if stored is not None:
        for key in sorted({tuple(t) for t in np.stack([stored["round"], stored["pair"],
                                                       stored["demo"]], 1).tolist()}):
            sel = (stored["round"] == key[0]) & (stored["pair"] == key[1]) & (stored["demo"] == key[2])
            demo = Demonstration(stored["observations"][sel], stored["states"][sel])
            oracle.replay(demo)
            if key[0] < start:
                add(key, demo)
            else:
                earlier[key] = demo
    if start:
        log.info("rounds 0..%d done in an earlier run, continuing", start - 1)
        last = round_rows[-1].get("requested")
        if start > scfg.rounds or not isinstance(last, str) or not last.strip():
            return []  # the earlier run had stopped: the round limit, or nothing requested
    rounds: list[StreamRound] = []
    for r in range(start, scfg.rounds + 1):
        x = np.concatenate([x0, *obs]) if obs else x0
        # every round trains from the same seed: rounds differ only by their data
        fitted = fit(cfg, torch.as_tensor(x, dtype=torch.float32), seed)
        trajs = trajectories(fitted, oracle, scfg)
        exceeding = [k for k, t in enumerate(trajs) if t.exceeds]
        requested = exceeding if r < scfg.rounds else []
        for k in requested:
            i, j = pair_list[k]
            for d in range(scfg.demos_per_request):
                demo = earlier.pop((r, k, d), None)  # recorded before the crash: not asked again
                if demo is None:
                    demo = oracle.demonstrate(i, j, scfg.demo_frames,
                                              derive_seed(seed, "demo", r, k, d))
                add((r, k, d), demo)
        for key in [key for key in earlier if key[0] == r]:  # not requested again: kept anyway
            log.warning("round %d: a demonstration recorded before the crash (pair %d, demo %d) "
                        "was not requested again; kept", *key)
            add(key, earlier.pop(key))
        n_demos = len(tags)  # one entry per demonstration
        record = StreamRound(r, fitted, trajs, [names[k] for k in requested], n_demos)
        _persist(folder, record, obs, states, tags, rows, round_rows)
        rounds.append(record)
        log.info("round %d: %s; τ %.3g; %s", r,
                 ", ".join(f"{t.name} {t.max_mf_over_tau:.2f}τ" for t in trajs), fitted.tau,
                 f"requesting {', '.join(record.requested)}" if requested
                 else ("no trajectory exceeds τ" if not exceeding else "round limit reached"))
        if on_round is not None:
            on_round(record)
        if not requested:
            break
    return rounds


def _read_state(folder: Path) -> tuple[list[dict], list[dict], dict[str, np.ndarray] | None]:
    """trajectories.csv and rounds.csv records and demos.npz of an earlier call (empty if none).
    Raises `CheckpointError` when a file is unreadable."""
    tables = []
    for name in ("trajectories.csv", "rounds.csv"):
        path = folder / name
        try:
            tables.append(pd.read_csv(path).to_dict(orient="records") if path.is_file() else [])
        except (OSError, ValueError, pd.errors.ParserError):
            raise CheckpointError(f"{path}: unreadable; move {folder} away to start afresh") from None
    try:
        demos = read_demos(folder)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        raise CheckpointError(f"{folder / 'demos.npz'}: unreadable; the recorded demonstrations "
                              f"cannot be reused — move {folder} away to start afresh") from None
    finished = {row["round"] for row in tables[1]}
    return [row for row in tables[0] if row["round"] in finished], tables[1], demos


def _persist(folder: Path, record: StreamRound, obs, states, tags, rows, round_rows) -> None:
    """Write the round's files; demonstrations first (they are the costly, acquired data)."""
    if obs:
        t = np.concatenate(tags)
        _save_npz(folder / "demos.npz", observations=np.concatenate(obs),
                  states=np.concatenate(states), round=t[:, 0], pair=t[:, 1], demo=t[:, 2])
    sub = folder / f"round-{record.round}"
    sub.mkdir(exist_ok=True)
    save_model(record.fit.model, sub / "model.pt",
               meta={"tau": record.fit.tau, "alpha": record.fit.calibration.alpha})
    arrays = {}
    for t in record.trajectories:
        arrays |= {f"{t.name}_points": t.geodesic.points.numpy(), f"{t.name}_t": t.geodesic.t.numpy(),
                   f"{t.name}_mf": t.geodesic.mf.numpy(), f"{t.name}_frames": t.frames,
                   f"{t.name}_frame_t": t.frame_t, f"{t.name}_frame_mf": t.frame_mf}
    _save_npz(sub / "trajectories.npz", **arrays)
    rows.extend({"round": record.round, **t.row()} for t in record.trajectories)
    _save_csv(pd.DataFrame(rows), folder / "trajectories.csv")
    round_rows.append({"round": record.round, **record.metrics(),
                       "requested": " ".join(record.requested)})
    _save_csv(pd.DataFrame(round_rows), folder / "rounds.csv")
