"""The stream-based pendulum flow (paper Section pendulum_experiment).

    images (R1 ∪ R2) → round 0: train → α → τ → geodesics A1→A2, A2→A3, A3→A4, A4→A1, MF along
    them → a demonstration of every pair whose MF exceeds τ → retrain → … (`geoal.stream`)

One MLflow parent run per flow run; its metrics are logged at step = round: max_mf_over_tau_<pair>,
max_angle_jump_<pair>, max_frame_distance_<pair>, n_demonstrations (cumulative), n_exceeding, τ,
α and the training figures. Figures per round under ``round-<r>/``: latent_mf.png (log MF, latents
coloured by true angle, the geodesics, A1…A4), strips.png (decoded frames along each geodesic, the
exceeding stretch outlined), mf_profiles.png (MF along each geodesic with τ).

Files: ``outputs/<name>/<parent run id>/`` (see `geoal.stream` for the round files).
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
from geoal.data.pendulum import PendulumImages, PendulumOracle, check_pendulum, make_pendulum
from geoal.demo import latent_grid
from geoal.geometry import log_magnification_factor
from geoal.stream import StreamRound, read_demos, run_stream
from geoal.tracking import Tracker


def _images(cfg: ExperimentConfig) -> PendulumImages:
    d = cfg.data
    return make_pendulum(d.n_images, d.ranges_deg, d.pixel_noise, d.seed)


def round_figures(cfg: ExperimentConfig, record: StreamRound, angles: np.ndarray) -> dict:
    """The paper's three pendulum figures for one round.

    Args:
        record: the round.
        angles: (N,) true angles of the round's training data (data set, then demonstrations).
    """
    model, z = record.fit.model, record.fit.latents
    xs, ys, grid = latent_grid(z)
    with torch.no_grad():
        lmf = log_magnification_factor(model.embedding, grid).view(len(ys), len(xs))
    trajs = record.trajectories
    ends = {f"A{k + 1}": None for k in range(len(cfg.stream.anchors))}
    for t in trajs:  # each anchor is the start of a trajectory (or the end of the last)
        a, b = t.name[1:].split("A")
        ends[f"A{a}"] = t.geodesic.points[0].numpy()
        ends[f"A{b}"] = t.geodesic.points[-1].numpy()
    tag = f"round {record.round}, τ = {record.fit.tau:.3g}"
    return {
        "latent_mf.png": plots.latent_mf_map(
            xs.numpy(), ys.numpy(), lmf.numpy(), z.numpy(), curves=[t.geodesic.points.numpy() for t in trajs],
            curve_labels=[f"{t.name} ({t.max_mf_over_tau:.2g}τ)" for t in trajs],
            latent_colors=angles, latent_cmap="hsv", latent_label="true angle (°)",
            point_labels={k: v for k, v in ends.items() if v is not None},
            title=f"log MF and geodesics, round {record.round}"),
        "strips.png": plots.image_strips(
            {t.name: t.frames for t in trajs}, {t.name: t.frame_mf > t.tau for t in trajs},
            title=f"{cfg.name}: decoded geodesics, frames with MF > τ outlined ({tag})"),
        "mf_profiles.png": plots.mf_profile(
            np.stack([t.geodesic.t.numpy() for t in trajs]), np.stack([t.geodesic.mf.numpy() for t in trajs]),
            record.fit.tau, labels=[t.name for t in trajs],
            title=f"{cfg.name}: MF along the geodesics, round {record.round}"),
    }


@task(cache_policy=NO_CACHE, task_run_name="stream-seed{seed}")
def stream(config: dict, seed: int, folder: str, uri: str, run_id: str) -> str:
    """The stream loop, each round logged to the parent run as it finishes."""
    cfg = setup(config)
    data = _images(cfg)
    out = Path(folder)
    tracker = Tracker(cfg.name, uri)
    logged = tracker.steps(run_id, "n_demonstrations")

    def on_round(record: StreamRound) -> None:
        tracker.log_metrics(run_id, record.metrics(), step=record.round)
        logged.add(record.round)
        demos = read_demos(out)
        angles = data.angles
        if demos is not None:  # the demonstrations this round trained on
            angles = np.concatenate([angles, demos["states"][demos["round"] < record.round, 0]])
        for name, fig in round_figures(cfg, record, angles).items():
            path = out / f"round-{record.round}" / name
            fig.savefig(path, dpi=120)
            tracker.log_file(run_id, path, f"round-{record.round}")
            plots.plt.close(fig)

    oracle = PendulumOracle(cfg.stream.anchors, cfg.data.pixel_noise)
    run_stream(cfg, data.images, oracle, out, seed=seed, on_round=on_round)
    finish_stream(tracker, run_id, out, logged)
    return folder


@flow(name="pendulum-stream", task_runner=ThreadPoolTaskRunner(max_workers=1))
def pendulum_stream(config: dict, uri: str | None = None, outputs: str | None = None,
                    fresh: bool = False) -> dict:
    """Stream-based active learning on the image pendulum.

    Args:
        config: the resolved experiment config (``ExperimentConfig.model_dump(mode="json")``).
        uri: MLflow tracking URI; None uses the project's store (or ``MLFLOW_TRACKING_URI``).
        outputs: root of the output folders; None uses the project's ``outputs/``.
        fresh: start a new run even if an unfinished run of this config exists (otherwise it
            is continued).

    Returns:
        parent_run_id, experiment_id, out (the output folder), resumed, and the per-round
        table's records.
    """
    return stream_parent_run(setup(config), config, "pendulum", stream, uri, outputs,
                             check_pendulum, fresh)
