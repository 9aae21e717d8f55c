"""The precision probe on this machine: one training step of each shipped config's model, in
float32 and in bf16-mixed (`geoal.model.probe.measure`, the measurement `precision: auto` makes on
a CPU with bf16 hardware), and the verdict `geoal.machine.choose` draws from it.

Run: .venv/bin/python benchmarks/bench_probe.py   (one process; the threads torch picks)
"""

from __future__ import annotations

import time

import torch

from geoal import settings
from geoal.config_loader import load_config
from geoal.machine import choose, cpu_model, native_bf16_flags
from geoal.model.probe import measure

CONFIGS = ("toy-quick", "pendulum-quick", "panda-quick")


def main() -> None:
    flags = native_bf16_flags()
    print(f"{cpu_model()}, capability {torch.backends.cpu.get_cpu_capability()}, bf16 flags "
          f"{', '.join(flags) if flags else 'none'}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads\n")
    print("| config | batch × K | float32 step (ms) | bf16-mixed step (ms) | bf16 speed-up | "
          "verdict | probe (s) |")
    print("|---|---|---|---|---|---|---|")
    for name in CONFIGS:
        cfg = load_config(settings.PROJECT_ROOT / "configs" / f"{name}.yaml")
        t0 = time.perf_counter()
        t = measure(cfg.model, cfg.train.batch_size, cfg.train.n_importance)
        print(f"| {name} | {cfg.train.batch_size} × {cfg.train.n_importance} | {t.fp32_ms:.1f} | "
              f"{t.bf16_ms:.1f} | {t.speed_up:.2f}× | {choose(t)} | {time.perf_counter() - t0:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
