"""The precision probe's measurement: training steps of an IWAE in float32 and under bf16
autocast (`geoal.machine` runs it as ``python -m geoal.model.probe`` in a child process and
decides ``precision: auto`` from its `geoal.machine.Timings`)."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict

import torch

from geoal.config import ModelConfig
from geoal.machine import Timings
from geoal.model.iwae import IWAE

CLEARLY_SLOWER = 2.0
"""The bf16 timing stops once its best step is this many times float32's: the verdict is then
float32 however the remaining steps would go (emulated bf16 is 3–15× slower, measured)."""


def measure(model_cfg: ModelConfig, batch: int, k: int, steps: int = 5, warmup: int = 1
            ) -> Timings:
    """Time training steps — forward and backward of the negative IWAE bound (paper eq. K) — of
    an IWAE of ``model_cfg`` on a (batch, D) batch with K = ``k`` importance samples, RBF
    variance on (the paper's phase), in float32 and under bf16 autocast.
    Best of ``steps`` after ``warmup`` untimed ones; bf16 stops early when it is
    `CLEARLY_SLOWER`. Runs torch kernels: call it in a process of its own (`probe`)."""
    g = torch.Generator().manual_seed(0)
    model = IWAE(model_cfg)
    # K-means places the RBF centres on at least as many points as there are centres
    x = torch.randn(max(batch, 4 * model_cfg.n_centres), model_cfg.x_dim, generator=g)
    with torch.no_grad():
        model.switch_to_rbf(x, seed=0)
    x = x[:batch]  # (batch, D)

    def best(autocast: bool, give_up: float = float("inf")) -> float:
        times = [float("inf")]
        for i in range(warmup + steps):
            t0 = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
                loss = -model.bound(x, k, g).mean()
            loss.backward()
            model.zero_grad(set_to_none=True)
            if i >= warmup:
                times.append(time.perf_counter() - t0)
                if min(times) >= give_up:
                    break
        return 1e3 * min(times)

    fp32 = best(False)
    return Timings(fp32_ms=fp32, bf16_ms=best(True, give_up=CLEARLY_SLOWER * fp32 / 1e3))


if __name__ == "__main__":  # the probe's child process (`geoal.machine.probe`)
    spec = json.loads(sys.argv[1])
    print(json.dumps(asdict(measure(ModelConfig(**spec["model"]), spec["batch"], spec["k"]))))
