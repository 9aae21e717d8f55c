"""MF over a 200 × 200 latent grid of the trained toy model: geoal vs a per-point autograd loop,
and vs the machine's limit (FLOPs of the passes needed / measured matmul throughput).

Run: .venv/bin/python benchmarks/bench_mf_grid.py      (2 threads, as on the CI machine)
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from torch.autograd.functional import jacobian as autograd_jacobian

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import best_of, toy_model  # noqa: E402

from geoal.geometry import half_logdet_of_jacobian, jacobian, log_magnification_factor  # noqa: E402


def linear_flops(module: torch.nn.Module) -> int:
    """Multiply-add FLOPs (2·in·out) of every Linear in a module, per point and pass."""
    return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, torch.nn.Linear))


def main() -> None:
    torch.set_num_threads(2)
    model, z_train = toy_model()
    f = model.embedding
    lo, hi = z_train.min(0).values, z_train.max(0).values
    gy, gx = torch.meshgrid(torch.linspace(lo[1], hi[1], 200), torch.linspace(lo[0], hi[0], 200),
                            indexing="ij")
    grid = torch.stack([gx.flatten(), gy.flatten()], 1)  # (40000, 2), the figures' grid size
    n, d = grid.shape

    with torch.no_grad():
        t_ours = best_of(lambda: log_magnification_factor(f, grid, chunk_size=1024))
        t_jac = best_of(lambda: jacobian(f, grid, chunk_size=1024))
    # the per-point loop, on a 2000-point subset, scaled to the grid
    sub = grid[:2000]
    t_loop = best_of(lambda: [autograd_jacobian(lambda v: f(v[None])[0], zi) for zi in sub], 1) * n / len(sub)

    # machine limit: forward-mode needs the primal pass and d tangent passes through each Linear
    per_point = linear_flops(model.decoder_mean) + model.rbf.centres.shape[0] * 2 * 6
    flops = n * (1 + d) * per_point
    width = model.cfg.decoder_hidden
    a = torch.randn(4096 * (1 + d), width)
    w = torch.randn(width, width)
    t_mm = best_of(lambda: [a @ w for _ in range(10)]) / 10
    throughput = 2 * a.shape[0] * width * width / t_mm
    t_limit = flops / throughput

    # agreement with the loop on the subset
    with torch.no_grad():
        ours = log_magnification_factor(f, sub)
    ref_J = torch.stack([autograd_jacobian(lambda v: f(v[None])[0], zi) for zi in sub]).double()
    ref = half_logdet_of_jacobian(ref_J)
    err = float((ours - ref).abs().max())

    print(f"MF over a 200 × 200 grid ({n} points), toy decoder {width} wide, 2 threads")
    print("| what | seconds | vs limit | speed-up vs loop |")
    print("|---|---|---|---|")
    print(f"| machine limit ({flops / 1e9:.1f} GFLOP at {throughput / 1e9:.1f} GFLOP/s) | {t_limit:.3f} | 1.00× | |")
    print(f"| geoal jacobian only (jacfwd + vmap) | {t_jac:.3f} | {t_jac / t_limit:.2f}× | {t_loop / t_jac:.0f}× |")
    print(f"| geoal log MF (float64 Cholesky) | {t_ours:.3f} | {t_ours / t_limit:.2f}× | {t_loop / t_ours:.0f}× |")
    print(f"| per-point autograd loop (2000 pts, scaled) | {t_loop:.2f} | {t_loop / t_limit:.1f}× | 1× |")
    print(f"max |log MF − loop| on 2000 points: {err:.2e}")


if __name__ == "__main__":
    main()
