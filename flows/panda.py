"""The stream-based Panda flow (paper Section robot_experiment), simulated in MuJoCo.

    reaching demonstrations to two targets → round 0: train → α → τ → geodesic between the
    latents of the two reaching end poses → decode to a joint path → play it back (collisions,
    jerk, end-effector path) → if MF along it exceeds τ, the demonstrator shows the transition →
    retrain → … (`geoal.stream`, with `geoal.data.panda.PandaOracle`)

Metrics on the parent run at step = round: max_mf_over_tau, contacts, penetration, jerk,
path_length, dist_to_demos of the decoded geodesic, the same with prefix ``naive_`` for the
joint-space straight line between the two end poses, n_demonstrations, τ, α. Figures per round
under ``round-<r>/``: latent_mf.png; at the end: ee_paths.png (before = round 0 in orange, after =
last round in blue, the naive line dashed, demonstrations grey) and frames.png (rendered frames
of the executed motion before and after; skipped with a warning where no OpenGL is available).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ThreadPoolTaskRunner

from flows.common import finish_stream, setup, stream_parent_run
from geoal import plots
from geoal.config import ExperimentConfig
from geoal.data.panda import (
    WALL_CENTRE,
    WALL_HALF,
    PandaOracle,
    PandaScene,
    check_panda,
    reaching_demos,
    render_frames,
)
from geoal.demo import latent_grid
from geoal.geometry import log_magnification_factor
from geoal.stream import StreamRound, pair_name, run_stream
from geoal.tracking import Tracker


def latent_figure(cfg: ExperimentConfig, record: StreamRound):
    model, z = record.fit.model, record.fit.latents
    xs, ys, grid = latent_grid(z)
    with torch.no_grad():
        lmf = log_magnification_factor(model.embedding, grid).view(len(ys), len(xs))
    t = record.trajectories[0]
    return plots.latent_mf_map(
        xs.numpy(), ys.numpy(), lmf.numpy(), z.numpy(), curves=[t.geodesic.points.numpy()],
        curve_labels=[f"geodesic a→b ({t.max_mf_over_tau:.2g}τ)"],
        point_labels={"a": t.geodesic.points[0].numpy(), "b": t.geodesic.points[-1].numpy()},
        title=f"{cfg.name}: log MF, round {record.round} (τ = {record.fit.tau:.3g})")


@task(cache_policy=NO_CACHE, task_run_name="stream-seed{seed}")
def stream(config: dict, seed: int, folder: str, uri: str, run_id: str) -> str:
    """Demonstrations → the stream loop, each round logged as it finishes → the figures."""
    cfg = setup(config)
    scene = PandaScene()
    demos = reaching_demos(scene, cfg.data.demos_per_target, cfg.data.rate_hz, seed=cfg.data.seed)
    oracle = PandaOracle(scene, demos)
    x0 = np.concatenate([oracle.scaling.to_x(d.q) for d in demos])
    out = Path(folder)
    tracker = Tracker(cfg.name, uri)
    logged = tracker.steps(run_id, "n_demonstrations")

    def on_round(record: StreamRound) -> None:
        t = record.trajectories[0]
        naive = oracle.measure(np.linspace(*oracle.anchor_observations(), cfg.stream.frames))
        tracker.log_metrics(run_id, record.metrics() | {"max_mf_over_tau": t.max_mf_over_tau}
                            | t.metrics | {f"naive_{k}": v for k, v in naive.items()},
                            step=record.round)
        logged.add(record.round)
        fig = latent_figure(cfg, record)
        fig.savefig(out / f"round-{record.round}" / "latent_mf.png", dpi=120)
        tracker.log_file(run_id, out / f"round-{record.round}" / "latent_mf.png", f"round-{record.round}")
        plots.plt.close(fig)

    run_stream(cfg, x0, oracle, out, seed=seed, on_round=on_round)
    rounds = finish_stream(tracker, run_id, out, logged)
    key = f"{pair_name(0, 1)}_frames"  # the one pair a → b; read back, as earlier rounds may
    paths = {r: oracle.scaling.to_q(np.load(out / f"round-{r}" / "trajectories.npz")[key])
             for r in (0, int(rounds["round"].max()))}  # have run in an interrupted flow run
    before, after = paths[0], paths[max(paths)]
    naive_q = oracle.scaling.to_q(np.linspace(*oracle.anchor_observations(), cfg.stream.frames))
    figs = {"ee_paths.png": plots.ee_paths(
        [scene.ee_path(d.q[::20]) for d in demos],
        {"before (round 0)": scene.ee_path(before), f"after (round {max(paths)})": scene.ee_path(after),
         "naive joint interpolation": scene.ee_path(naive_q)},
        colors={"before (round 0)": "tab:orange", f"after (round {max(paths)})": "tab:blue",
                "naive joint interpolation": "tab:red"},
        box=(np.array(WALL_CENTRE), np.array(WALL_HALF)),
        targets=np.stack([scene.target("a"), scene.target("b")]),
        title=f"{cfg.name}: end-effector paths")}
    frames = {label: render_frames(scene, q) for label, q in
              (("before (round 0)", before), (f"after (round {max(paths)})", after))}
    if all(v is not None for v in frames.values()):
        figs["frames.png"] = plots.image_grid(frames, title=f"{cfg.name}: executed motion a → b")
    for name, fig in figs.items():
        fig.savefig(out / name, dpi=120)
        tracker.log_file(run_id, out / name)
        plots.plt.close(fig)
    return folder


@flow(name="panda-stream", task_runner=ThreadPoolTaskRunner(max_workers=1))
def panda_stream(config: dict, uri: str | None = None, outputs: str | None = None,
                 fresh: bool = False) -> dict:
    """Stream-based active learning on the simulated Panda.

    Args:
        config: the resolved experiment config (``ExperimentConfig.model_dump(mode="json")``).
        uri: MLflow tracking URI; None uses the project's store (or ``MLFLOW_TRACKING_URI``).
        outputs: root of the output folders; None uses the project's ``outputs/``.
        fresh: start a new run even if an unfinished run of this config exists (otherwise it
            is continued).

    Returns:
        parent_run_id, experiment_id, out, resumed, and the rounds' and trajectories' records.
    """
    return stream_parent_run(setup(config), config, "panda", stream, uri, outputs, check_panda,
                             fresh)
