"""Prefect flows: thin wiring of geoal's loops into tasks, MLflow runs and run folders.

    flows.pool     pool_active_learning    every pool experiment (toy, npz, plugins)
    flows.stream   stream_active_learning  every stream experiment (pendulum, panda, plugins)
    flows.common   run folders and MLflow runs, figures, task runners, the flows' results

`geoal run` picks the flow from the experiment's loop. Map: docs/ARCHITECTURE.md.
"""
