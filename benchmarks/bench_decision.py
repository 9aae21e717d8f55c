"""One stream decision — geodesic, MF profile along it, verdict against τ — on the trained pendulum
model (its four anchor pairs) and the Panda model (its transition), against the solver geoal
had before (issue 16, goal 3), side by side in this run.

Models: round 0 of configs/pendulum-quick.yaml and configs/panda-quick.yaml (seed 0), trained
once and cached under outputs/bench/.

Rows per pair:
  before   the earlier solver, kept here as the reference: the pair's own latent graph (its
           edges weighed for every pair), L-BFGS to the lowest energy (≤ 300 iterations, stop
           below a 1e-9 relative improvement), the start returned when the result was longer,
           MF by vmap(jacfwd);
  now      `geoal.stream.decide` with the round's latent graph built once and shared by the
           pairs (its build time is printed once per model), L-BFGS kept at its shortest dense
           checkpoint, the exact forward-mode Jacobian.

Run: .venv/bin/python benchmarks/bench_decision.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import stream_fit  # noqa: E402

from geoal.geometry import GeodesicOptions, LatentGraph, log_magnification_factor  # noqa: E402
from geoal.geometry.curve import curve_energy, resample, segment_lengths, straight_line  # noqa: E402
from geoal.stream import _graph_latents, _options, decide, pairs, round_graph  # noqa: E402


def _dense(f, points, m=1024):
    dense = resample(points.detach(), m)
    with torch.no_grad():
        return float(segment_lengths(f, dense).sum()), dense


def before(f, z0, z1, latents, opts: GeodesicOptions, n_points: int):
    """The earlier `geodesic(method="graph+discrete")`: (length, max MF, seconds)."""
    t0 = time.perf_counter()
    line = straight_line(z0, z1, n_points)
    start, start_len = line, _dense(f, line)[0]
    graph = LatentGraph.build(f, latents, opts, ends=torch.stack([z0, z1]))
    path = resample(graph.path(z0, z1), n_points, f=f)
    if (path_len := _dense(f, path)[0]) < start_len:
        start, start_len = path, path_len
    inner = start[1:-1].clone().requires_grad_(True)
    opt = torch.optim.LBFGS([inner], lr=1.0, max_iter=10, line_search_fn="strong_wolfe")

    def energy():
        return curve_energy(f, torch.cat([start[:1], inner, start[-1:]]))

    def closure():
        opt.zero_grad()
        e = energy()
        e.backward()
        return e

    best, best_e = inner.detach().clone(), float(energy())
    for _ in range(30):
        opt.step(closure)
        e = float(energy())
        if e < best_e:
            improvement = (best_e - e) / abs(best_e)
            best, best_e = inner.detach().clone(), e
            if improvement < 1e-9:
                break
        else:
            break
    curve = torch.cat([start[:1], best, start[-1:]])
    length, dense = _dense(f, curve)
    if length > start_len:
        length, dense = _dense(f, start)
    plain = lambda z: f(z)  # noqa: E731 — no .jacobian: vmap(jacfwd), as before
    with torch.no_grad():
        mf = float(log_magnification_factor(plain, dense).exp().max())
    return length, mf, time.perf_counter() - t0


def main() -> None:
    torch.set_num_threads(2)
    print(f"one stream decision; {len(os.sched_getaffinity(0))} cores, 2 threads, cpu\n")
    print("| model | pair | before: length | now: length | now / before | before: max MF / τ "
          "| now: max MF / τ | same verdict | before (s) | now (s) | speed-up |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in ("pendulum-quick", "panda-quick"):
        cfg, fit_, anchors = stream_fit(name)
        sc = cfg.stream
        f = fit_.model.embedding
        t0 = time.perf_counter()
        graph = round_graph(fit_, anchors, sc)
        build = time.perf_counter() - t0
        for pair in pairs(len(anchors), sc.cyclic):
            z0, z1 = anchors[pair.i], anchors[pair.j]
            b_len, b_mf, b_sec = before(f, z0, z1, _graph_latents(fit_, sc), _options(sc),
                                        sc.geodesic_points)
            t0 = time.perf_counter()
            g = decide(fit_, z0, z1, sc, graph)
            sec = time.perf_counter() - t0
            b_ratio, ratio = b_mf / fit_.tau, g.max_mf / fit_.tau
            print(f"| {name} | {pair.name} | {b_len:.4g} | {g.length:.4g} | {g.length / b_len:.3f} "
                  f"| {b_ratio:.3g} | {ratio:.3g} | {'yes' if (b_ratio > 1) == (ratio > 1) else 'NO'} "
                  f"| {b_sec:.2f} | {sec:.3f} | {b_sec / sec:.0f}× |", flush=True)
        print(f"| {name} | (the round's latent graph, once: {len(graph.nodes)} nodes, "
              f"{len(graph.src)} edges) | | | | | | | | {build:.2f} | |", flush=True)
    print("\ntarget: one decision (now) ≤ 0.100 s")


if __name__ == "__main__":
    main()
