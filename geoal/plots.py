"""Figures, each a pure function of arrays returning a matplotlib Figure (no I/O, no model).

Uses the non-interactive Agg canvas; save with ``fig.savefig(path)``.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402


def fitted(title: str, fig: Figure, fontsize: float | None = None) -> str:
    """``title`` broken into lines that fit ``fig``'s width (a long single line is cut off at
    both sides: measured, the pendulum's latent map lost its first letters)."""
    size = fontsize or plt.rcParams["axes.titlesize"]
    size = size if isinstance(size, int | float) else 12.0  # "large" etc.: near 12 pt
    width = max(20, int(0.8 * fig.get_figwidth() * 72 / (0.55 * size)))  # chars per line
    return "\n".join(textwrap.wrap(title, width)) or title


def reconstructions(
    train: np.ndarray,
    recon: np.ndarray,
    test: np.ndarray | None = None,
    title: str = "Training data and reconstructions",
) -> Figure:
    """Observation space (first two coordinates): training data, their reconstructions
    μ(m(x)) and, optionally, the test data.

    Args:
        train: (N, D) training data.
        recon: (N, D) reconstructions of the training data.
        test: (M, D) test data, drawn behind.
    """
    fig, ax = plt.subplots(figsize=(5.5, 4.5), constrained_layout=True)
    if test is not None:
        ax.scatter(test[:, 0], test[:, 1], s=4, c="0.75", label="test", rasterized=True)
    kw = {"s": 4, "alpha": 0.5, "rasterized": True}
    ax.scatter(train[:, 0], train[:, 1], c="tab:blue", label="training", **kw)
    ax.scatter(recon[:, 0], recon[:, 1], c="tab:orange", label="reconstruction", **kw)
    ax.set(xlabel="$x_1$", ylabel="$x_2$", title=fitted(title, fig), aspect="equal")
    ax.legend(loc="upper right", markerscale=3, fontsize=8)
    return fig


def latent_mf_map(
    grid: tuple,
    latents: np.ndarray | None = None,
    curves: Sequence[np.ndarray] = (),
    curve_labels: Sequence[str] = (),
    latent_colors: np.ndarray | None = None,
    title: str = "log magnification factor",
    marks: dict[str, np.ndarray] | None = None,
    latent_cmap: str = "viridis",
    latent_label: str | None = None,
    point_labels: dict[str, np.ndarray] | None = None,
) -> Figure:
    """The paper's greyscale MF map: log MF over a latent grid (dark = high), with training
    latents and curves (e.g. geodesics) on top.

    Args:
        grid: (xs (nx,), ys (ny,), log MF (ny, nx)) as `geoal.geometry.log_mf_grid` returns
            them (tensors or arrays).
        latents: (N, 2) training latents (encoder means), drawn as points.
        curves: each (T, 2), drawn as lines with their end points marked.
        curve_labels: legend labels of the curves.
        latent_colors: (N,) values to colour the latents by (e.g. a true angle).
        marks: label → (M, 2) latents drawn as markers (e.g. acquired points).
        latent_cmap: colour map of ``latent_colors`` (e.g. ``hsv`` for an angle).
        latent_label: colour bar label of ``latent_colors`` (None: no colour bar).
        point_labels: text → (2,) latent, drawn as a labelled black marker (e.g. A1…A4).
    """
    xs, ys, log_mf = (np.asarray(a) for a in grid)
    latents = None if latents is None else np.asarray(latents)
    fig, ax = plt.subplots(figsize=(5.5, 4.5), constrained_layout=True)
    mesh = ax.pcolormesh(xs, ys, log_mf, cmap="Greys", shading="auto", rasterized=True)
    fig.colorbar(mesh, ax=ax, label="log MF")
    if latents is not None:
        kw = {"c": latent_colors, "cmap": latent_cmap} if latent_colors is not None else {"c": "tab:blue"}
        dots = ax.scatter(latents[:, 0], latents[:, 1], s=2, alpha=0.4, rasterized=True, **kw)
        if latent_colors is not None and latent_label:
            fig.colorbar(dots, ax=ax, label=latent_label)
    labels = list(curve_labels) + [None] * (len(curves) - len(curve_labels))
    palette = ["tab:red", "tab:orange", "tab:green", "tab:purple", "tab:cyan", "tab:pink"]
    for i, (curve, label) in enumerate(zip(curves, labels, strict=True)):
        color = palette[i % len(palette)]  # never the latents' blue
        ax.plot(curve[:, 0], curve[:, 1], lw=2, color=color, label=label)
        ax.plot(curve[[0, -1], 0], curve[[0, -1], 1], "o", color=color, ms=5)
    for j, (label, pts) in enumerate((marks or {}).items()):
        ax.scatter(pts[:, 0], pts[:, 1], s=22, marker="xP^sv"[j % 5],
                   color=palette[(len(curves) + j) % len(palette)], label=label, zorder=3)
    for text, p in (point_labels or {}).items():
        ax.plot(p[0], p[1], "k*", ms=11, mec="w", zorder=4)
        ax.annotate(text, (p[0], p[1]), xytext=(5, -12), textcoords="offset points",
                    fontsize=10, weight="bold", color="k", zorder=4)
    if any(labels) or marks:
        ax.legend(loc="upper right", fontsize=8)
    ax.set(xlabel="$z_1$", ylabel="$z_2$", xlim=(xs[0], xs[-1]), ylim=(ys[0], ys[-1]))
    ax.set_title(fitted(title, fig, 10), fontsize=10)
    return fig


def mf_profile(
    t: np.ndarray,
    mf: np.ndarray,
    tau: float | None = None,
    labels: Sequence[str] | None = None,
    title: str = "MF along the trajectory",
) -> Figure:
    """MF along one or more curves against their parameter, with the threshold τ as a line
    (the paper's "MF during the trajectory execution").

    Args:
        t: (T,) curve parameter in [0, 1], or (C, T) one row per curve.
        mf: (T,) or (C, T) MF values.
        tau: threshold drawn as a dashed line.
        labels: one per curve.
    """
    t2, mf2 = np.atleast_2d(t), np.atleast_2d(mf)
    fig, ax = plt.subplots(figsize=(5.5, 3.2), constrained_layout=True)
    for i in range(mf2.shape[0]):
        ax.plot(t2[min(i, len(t2) - 1)], mf2[i], lw=1.5, label=labels[i] if labels else None)
    if tau is not None:
        ax.axhline(tau, color="tab:red", ls="--", lw=1, label=f"τ = {tau:.3g}")
    ax.set(xlabel="t (fraction of the curve)", ylabel="MF", title=fitted(title, fig), yscale="log")
    ax.legend(fontsize=8)
    return fig


def image_strips(
    strips: dict[str, np.ndarray],
    marked: dict[str, np.ndarray] | None = None,
    side: int = 16,
    title: str = "Decoded trajectories",
) -> Figure:
    """One row of images per trajectory (the paper's Fig. pendulum_recon), frames whose MF
    exceeds τ outlined in red.

    Args:
        strips: row label → (F, side²) images in [0, 1].
        marked: row label → (F,) bool, frames to outline.
        side: image side in pixels.
    """
    n_rows = len(strips)
    n_cols = max(len(v) for v in strips.values())
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(0.42 * n_cols + 0.8, 0.5 * n_rows + 0.5),
                             squeeze=False, gridspec_kw={"wspace": 0.05, "hspace": 0.1})
    for row, (label, frames) in zip(axes, strips.items(), strict=True):
        flags = (marked or {}).get(label, np.zeros(len(frames), bool))
        for c, ax in enumerate(row):
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(frames):
                ax.axis("off")
                continue
            ax.imshow(frames[c].reshape(side, side), cmap="gray", vmin=0, vmax=1)
            for spine in ax.spines.values():
                spine.set_color("tab:red" if flags[c] else "0.6")
                spine.set_linewidth(2.0 if flags[c] else 0.5)
        row[0].set_ylabel(label, rotation=0, ha="right", va="center", fontsize=9)
    fig.suptitle(fitted(title, fig, 10), fontsize=10)
    return fig


def ee_paths(
    demos: Sequence[np.ndarray],
    paths: dict[str, np.ndarray],
    colors: dict[str, str] | None = None,
    boxes: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    targets: np.ndarray | None = None,
    title: str = "End-effector paths",
    requested: Sequence[np.ndarray] = (),
) -> Figure:
    """End-effector paths (the paper's Fig. franka_traj) in 3-D and seen from the front (y–z,
    looking along −x): demonstrations in grey (``requested`` ones dotted), then each labelled
    path; obstacle boxes and the targets.

    Args:
        demos: each (T, 3) a demonstrated path.
        paths: label → (T, 3) path (e.g. before / after active learning, a baseline).
        colors: label → colour (default: the cycle).
        boxes: (centre (3,), half-sizes (3,)) of each obstacle, drawn as a wireframe / rectangle.
        targets: (K, 3) target positions.
    """
    fig = plt.figure(figsize=(10.0, 4.6), constrained_layout=True)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    front = fig.add_subplot(1, 2, 2)
    for i, d in enumerate(demos):
        label = "demonstrations" if i == 0 else None
        ax.plot(d[:, 0], d[:, 1], d[:, 2], color="0.6", lw=0.8, label=label)
        front.plot(d[:, 1], d[:, 2], color="0.6", lw=0.8)
    for i, d in enumerate(requested):
        label = "requested demonstrations" if i == 0 else None
        ax.plot(d[:, 0], d[:, 1], d[:, 2], color="0.45", lw=0.8, ls=":", label=label)
        front.plot(d[:, 1], d[:, 2], color="0.45", lw=0.8, ls=":")
    for i, (label, p) in enumerate(paths.items()):
        c = (colors or {}).get(label, f"C{i}")
        ls = "--" if "naive" in label else "-"
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=2, ls=ls, label=label)
        front.plot(p[:, 1], p[:, 2], color=c, lw=2, ls=ls)
    for centre, half in boxes:
        c, h = np.asarray(centre), np.asarray(half)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
        for a in range(8):
            for b in range(a + 1, 8):
                if np.sum(corners[a] != corners[b]) == 1:  # an edge
                    ax.plot(*corners[[a, b]].T, color="tab:red", lw=1)
        front.add_patch(plt.Rectangle((c[1] - h[1], c[2] - h[2]), 2 * h[1], 2 * h[2],
                                      color="tab:red", alpha=0.5))
    if targets is not None:
        ax.scatter(targets[:, 0], targets[:, 1], targets[:, 2], color="tab:green", s=40, label="targets")
        front.scatter(targets[:, 1], targets[:, 2], color="tab:green", s=40)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    front.set(xlabel="y (m), seen from the front (along −x)", ylabel="z (m)", aspect="equal")
    front.invert_xaxis()  # seen from in front of the robot: +y on the right
    ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(fitted(title, fig))
    return fig


def image_grid(rows: dict[str, Sequence[np.ndarray]], title: str = "Frames") -> Figure:
    """Rendered frames, one row per label: label → list of (H, W, 3) uint8 images."""
    n_rows, n_cols = len(rows), max(len(v) for v in rows.values())
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.2 * n_cols, 1.8 * n_rows + 0.4),
                             squeeze=False, constrained_layout=True)
    for row, (label, images) in zip(axes, rows.items(), strict=True):
        for c, ax in enumerate(row):
            ax.axis("off")
            if c < len(images):
                ax.imshow(images[c])
        row[0].set_title(label, fontsize=9, loc="left")
    fig.suptitle(fitted(title, fig, 10), fontsize=10)
    return fig


def error_curves(
    rounds: np.ndarray,
    panels: dict[str, dict[str, np.ndarray]],
    title: str = "Test reconstruction error",
) -> Figure:
    """Error against round, mean ± std over seeds per strategy (the paper's Fig. toy_data_d),
    one panel per error (e.g. overall and per region).

    Args:
        rounds: (R+1,) round numbers.
        panels: panel title → strategy → (S, R+1) errors, one row per seed.
    """
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.4), constrained_layout=True, squeeze=False)
    for ax, (name, curves) in zip(axes[0], panels.items(), strict=True):
        for i, (strategy, err) in enumerate(curves.items()):
            err = np.atleast_2d(err)
            mean, std = err.mean(0), err.std(0)
            color = f"C{i}"
            ax.plot(rounds, mean, "-o", ms=3, color=color, label=f"{strategy} (n={len(err)})")
            ax.fill_between(rounds, mean - std, mean + std, color=color, alpha=0.2, lw=0)
        ax.set(xlabel="round", ylabel="MSE", title=name, yscale="log")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # rounds are whole numbers
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(fitted(title, fig))
    return fig


def acquired_points(
    train: np.ndarray,
    picks: dict[str, np.ndarray],
    pick_rounds: dict[str, np.ndarray],
    pool: np.ndarray | None = None,
    title: str = "Acquired points",
) -> Figure:
    """Observation space (first two coordinates): training data, and per strategy the points it
    acquired coloured by round (the paper's Fig. toy_data_c).

    Args:
        train: (N, D) initial training data.
        picks: strategy → (M, D) acquired points.
        pick_rounds: strategy → (M,) round of each pick.
        pool: (P, D) the pool, drawn faintly behind.
    """
    n = len(picks)
    fig, axes = plt.subplots(1, n, figsize=(3.8 * n, 3.6), constrained_layout=True, squeeze=False)
    top = max((int(r.max()) for r in pick_rounds.values() if len(r)), default=0)
    cmap = plt.get_cmap("autumn", top + 1)  # one colour per round: rounds are integers
    norm = BoundaryNorm(np.arange(-0.5, top + 1.5), cmap.N)
    mappable = None
    for ax, (strategy, pts) in zip(axes[0], picks.items(), strict=True):
        if pool is not None:
            ax.scatter(pool[:, 0], pool[:, 1], s=2, c="0.85", rasterized=True)
        ax.scatter(train[:, 0], train[:, 1], s=2, c="tab:blue", alpha=0.3, rasterized=True)
        mappable = ax.scatter(pts[:, 0], pts[:, 1], s=14, c=pick_rounds[strategy], cmap=cmap,
                              norm=norm, edgecolors="k", linewidths=0.3)
        ax.set(title=f"{strategy} ({len(pts)} points)", xlabel="$x_1$", ylabel="$x_2$", aspect="equal")
    if mappable is not None:
        fig.colorbar(mappable, ax=axes[0].tolist(), label="round acquired", shrink=0.8,
                     ticks=np.arange(top + 1))
    fig.suptitle(fitted(title, fig))
    return fig
