"""Experiments as plugins: one file per experiment, registered by name (``data.kind``).

    toy        the paper's illustrative 2-D data (pool-based)            geoal/experiments/toy.py
    npz        a user's own arrays in an .npz (pool-based)               geoal/experiments/npz.py
    pendulum   the image pendulum (stream-based)                         geoal/experiments/pendulum.py
    panda      the Franka Panda in MuJoCo (stream-based)                 geoal/experiments/panda.py

An experiment is a subclass of `PoolExperiment` or `StreamExperiment` with a ``Data`` section
(its config), decorated with `register`; nothing else changes — the config, the command line and
the flows find it by name. Built-in experiments are imported when first asked for (the Panda
imports MuJoCo), a user's when their module is imported. How to write one: docs/ARCHITECTURE.md.
"""

from geoal.experiments.base import (
    EXPERIMENTS,
    Experiment,
    PoolExperiment,
    StreamExperiment,
    experiment,
    get_experiment,
    register,
)

__all__ = ["EXPERIMENTS", "Experiment", "PoolExperiment", "StreamExperiment", "experiment",
           "get_experiment", "register"]
