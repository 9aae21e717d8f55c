"""Prefect flows: thin wiring of geoal functions into tasks.

The pool-based active-learning flow on the toy data arrives with issue 4; until then the
demo (`geoal demo`, `geoal/demo.py`) runs the model and geometry end to end without Prefect.
"""
