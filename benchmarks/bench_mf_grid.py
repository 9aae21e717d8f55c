"""MF over a 200 × 200 latent grid of the trained toy model: geoal's forward-mode Jacobian vs
vmap(jacfwd) (what geoal used before) and a per-point autograd loop, and vs the machine's limit
(FLOPs of the passes needed / matmul throughput measured in the same run, per precision).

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
    plain = lambda z: f(z)  # noqa: E731 — no .jacobian attribute: vmap(jacfwd), the old path
    lo, hi = z_train.min(0).values, z_train.max(0).values
    gy, gx = torch.meshgrid(torch.linspace(lo[1], hi[1], 200), torch.linspace(lo[0], hi[0], 200),
                            indexing="ij")
    grid = torch.stack([gx.flatten(), gy.flatten()], 1)  # (40000, 2), the figures' grid size
    n, d = grid.shape

    with torch.no_grad():
        t_ours = best_of(lambda: log_magnification_factor(f, grid, chunk_size=1024))
        t_jac32 = best_of(lambda: jacobian(f, grid, chunk_size=1024))
        t_jac64 = best_of(lambda: jacobian(f, grid.double(), chunk_size=1024))
        t_jacfwd = best_of(lambda: jacobian(plain, grid, chunk_size=1024))
    # the per-point loop, on a 2000-point subset, scaled to the grid
    sub = grid[:2000]
    t_loop = best_of(lambda: [autograd_jacobian(lambda v: f(v[None])[0], zi) for zi in sub], 1) * n / len(sub)

    # machine limit: forward mode needs the primal and d tangent rows through each Linear, plus
    # the RBF head (≈ 6 FLOPs per centre and latent dimension); the matmul throughput is measured
    # at the decoder's width with as many rows as a chunk has, in each precision
    per_point = linear_flops(model.decoder_mean) + model.rbf.centres.shape[0] * 2 * 6
    flops = n * (1 + d) * per_point
    width = model.cfg.decoder_hidden
    limits = {}
    for dtype in (torch.float32, torch.float64):
        a = torch.randn(1024 * (1 + d), width, dtype=dtype)
        w = torch.randn(width, width, dtype=dtype)
        t_mm = best_of(lambda: [a @ w for _ in range(10)]) / 10  # noqa: B023
        limits[dtype] = (2 * a.shape[0] * width * width / t_mm, flops * t_mm / (2 * a.shape[0] * width * width))

    # agreement with the loop on the subset
    with torch.no_grad():
        ours = log_magnification_factor(f, sub)
    ref_J = torch.stack([autograd_jacobian(lambda v: f(v[None])[0], zi) for zi in sub]).double()
    ref = half_logdet_of_jacobian(ref_J)
    err = float((ours - ref).abs().max())

    (tp32, lim32), (tp64, lim64) = limits[torch.float32], limits[torch.float64]
    print(f"MF over a 200 × 200 grid ({n} points), toy decoder {width} wide, 2 threads, cpu")
    print("| what | seconds | vs its limit | speed-up vs loop |")
    print("|---|---|---|---|")
    print(f"| limit, float32 ({flops / 1e9:.1f} GFLOP at {tp32 / 1e9:.0f} GFLOP/s) | {lim32:.3f} | 1.00× | |")
    print(f"| limit, float64 (at {tp64 / 1e9:.0f} GFLOP/s) | {lim64:.3f} | 1.00× | |")
    print(f"| Jacobian, float32, vmap(jacfwd) (before) | {t_jacfwd:.3f} | {t_jacfwd / lim32:.2f}× | {t_loop / t_jacfwd:.0f}× |")
    print(f"| Jacobian, float32, forward mode (`Embedding.jacobian`) | {t_jac32:.3f} | {t_jac32 / lim32:.2f}× | {t_loop / t_jac32:.0f}× |")
    print(f"| Jacobian, float64, forward mode | {t_jac64:.3f} | {t_jac64 / lim64:.2f}× | {t_loop / t_jac64:.0f}× |")
    print(f"| log MF (the default: float64 forward mode + Cholesky) | {t_ours:.3f} | {t_ours / lim64:.2f}× | {t_loop / t_ours:.0f}× |")
    print(f"| per-point autograd loop (2000 pts, scaled) | {t_loop:.2f} | {t_loop / lim32:.1f}× | 1× |")
    print(f"max |log MF − loop| on 2000 points: {err:.2e}; target: within 1.5× of the limit")


if __name__ == "__main__":
    main()
