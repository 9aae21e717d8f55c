"""One stream decision — geodesic, MF profile along it, verdict against τ — on the trained pendulum
model (its four anchor pairs) and the Panda model (its transition): geoal's solver against the
L-BFGS solver it replaced, side by side in this run, on the same round graph.

Models: round 0 of configs/pendulum-quick.yaml and configs/panda-quick.yaml (seed 0), trained
once and cached under outputs/bench/ (delete it to measure the current configs).

Rows per pair:
  L-BFGS  the reference (`lbfgs` below): the 64-point energy by L-BFGS, the checkpoint of
          shortest dense length kept, MF from float64 Jacobians;
  LM      `geoal.stream.decide`: Levenberg–Marquardt on the energy subdivided into 4 chords per
          segment, stopped by the energy or the length (`GeodesicOptions.length_tol`), length
          and MF from one float32 forward-mode pass (G in float64); the column "float32 J /
          float64 J" compares its max MF with float64 Jacobians' on the same points;
  LM (E)  the same solver stopped by the energy alone (``length_tol = 0``), for the length and
          the time the length stop trades.
Both use the round's latent graph, built once (its time is printed once per model).

Run: .venv/bin/python benchmarks/bench_decision.py
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import stream_fit  # noqa: E402

from geoal.geometry import geodesic, log_magnification_factor  # noqa: E402
from geoal.geometry.curve import curve_energy, resample, segment_lengths, straight_line  # noqa: E402
from geoal.machine import cpu_model  # noqa: E402
from geoal.stream import decide, geodesic_options, pairs, round_graph  # noqa: E402


def _dense(f, points, m=1024):
    dense = resample(points.detach(), m)
    with torch.no_grad():
        return float(segment_lengths(f, dense).sum()), dense


def lbfgs(f, z0, z1, graph, n_points: int):
    """The L-BFGS solver that `geodesic(method="graph+discrete")` had before Levenberg–Marquardt,
    as the reference: the graph path as start, L-BFGS (strong Wolfe, 10 iterations per
    checkpoint, ≤ 300) on the energy of the T points, the checkpoint of shortest dense length
    kept (stop after 5 that do not shorten it by 1e-4), the start returned when it is shorter,
    MF from the float64 Jacobian. Returns (length, max MF, seconds)."""
    t0 = time.perf_counter()
    line = straight_line(z0, z1, n_points)
    start, start_len = line, _dense(f, line)[0]
    path = resample(graph.path(z0, z1), n_points, f=f)
    if (path_len := _dense(f, path)[0]) < start_len:
        start, start_len = path, path_len
    inner = start[1:-1].clone().requires_grad_(True)
    opt = torch.optim.LBFGS([inner], lr=1.0, max_iter=10, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        e = curve_energy(f, torch.cat([start[:1], inner, start[-1:]]))
        e.backward()
        return e

    best, best_len, waited = inner.detach().clone(), start_len, 0
    for _ in range(30):
        opt.step(closure)
        length = _dense(f, torch.cat([start[:1], inner.detach(), start[-1:]]))[0]
        if length < best_len * (1 - 1e-4):
            best, best_len, waited = inner.detach().clone(), length, 0
        else:
            waited += 1
            if waited >= 5:
                break
    length, dense = _dense(f, torch.cat([start[:1], best, start[-1:]]))
    if length > start_len:
        length, dense = _dense(f, start)
    mf = float(log_magnification_factor(f, dense).exp().max())  # float64 Jacobian
    return length, mf, time.perf_counter() - t0


def _best(fn, repeats: int = 3):
    """(result, fastest wall time of ``repeats`` calls of ``fn``)."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, min(times)


def main() -> None:
    torch.set_num_threads(2)
    print(f"one stream decision; {cpu_model()}, {len(os.sched_getaffinity(0))} cores, 2 threads, "
          "float32 model, cpu; best of 3\n")
    print("| model | pair | L-BFGS: length | LM: length | LM / L-BFGS | L-BFGS: max MF / τ "
          "| LM: max MF / τ | same verdict | max MF: float32 J / float64 J − 1 | L-BFGS (s) "
          "| LM (s) | speed-up | LM (E): length | LM / LM (E) | LM (E) (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in ("pendulum-quick", "panda-quick"):
        cfg, fit_, anchors = stream_fit(name)
        sc = cfg.stream
        f = fit_.model.embedding
        t0 = time.perf_counter()
        graph = round_graph(fit_, anchors, sc)
        build = time.perf_counter() - t0
        for pair in pairs(len(anchors), sc.cyclic):
            z0, z1 = anchors[pair.i], anchors[pair.j]
            (b_len, b_mf, _), b_sec = _best(partial(lbfgs, f, z0, z1, graph, sc.geodesic_points))
            g, sec = _best(partial(decide, fit_, z0, z1, sc, graph))
            g_e, sec_e = _best(partial(geodesic, f, z0, z1, method=sc.geodesic_method,
                                       n_points=sc.geodesic_points, graph=graph,
                                       options=replace(geodesic_options(sc), length_tol=0.0)))
            dense = resample(g.points, len(g.mf))
            mf64 = float(log_magnification_factor(f, dense).exp().max())
            b_ratio, ratio = b_mf / fit_.tau, g.max_mf / fit_.tau
            print(f"| {name} | {pair.name} | {b_len:.4g} | {g.length:.4g} | {g.length / b_len:.3f} "
                  f"| {b_ratio:.3g} | {ratio:.3g} | {'yes' if (b_ratio > 1) == (ratio > 1) else 'NO'} "
                  f"| {g.max_mf / mf64 - 1:.1e} | {b_sec:.3f} | {sec:.3f} | {b_sec / sec:.1f}× "
                  f"| {g_e.length:.4g} | {g.length / g_e.length:.4f} | {sec_e:.3f} |",
                  flush=True)
        print(f"| {name} | (the round's latent graph, once: {len(graph.nodes)} nodes, "
              f"{len(graph.src)} edges) | | | | | | | | | {build:.2f} | | | | |", flush=True)
    print("\ntarget: one decision (LM) ≤ 0.100 s")


if __name__ == "__main__":
    main()
