"""Rendering the pendulum data set (the goal: 15 000 images in under 2 s on one core).

Run: .venv/bin/python benchmarks/bench_pendulum_render.py
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the goal states

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import best_of  # noqa: E402

from geoal.data.pendulum import make_pendulum, recover_angle, render  # noqa: E402

if __name__ == "__main__":
    angles = np.random.default_rng(0).uniform(0, 360, 15_000)
    rows = [
        ("render 15 000 clean images", best_of(lambda: render(angles), 5)),
        ("make_pendulum (T = 15 000, with noise)", best_of(make_pendulum, 5)),
        ("recover_angle of 15 000 images (0.25° templates)", best_of(lambda: recover_angle(render(angles)), 5)),
    ]
    print("| what | seconds (best of 5, 1 thread) |\n|---|---|")
    for name, sec in rows:
        print(f"| {name} | {sec:.3f} |")
