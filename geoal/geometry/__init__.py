"""Riemannian geometry of a latent space under a differentiable map f: (B, d) → (B, D).

Imports torch only (and scipy for the graph solver). Public API (stable names, see docs/ARCHITECTURE.md):
    jacobian, value_and_jacobian, metric_tensor, log_magnification_factor,
    magnification_factor, log_mf_grid                                         (metric.py)
    curve_length, curve_energy, subdivide, resample, constant_speed           (curve.py)
    geodesic, Geodesic, GeodesicOptions, GeodesicError                        (geodesic.py)
    LatentGraph                                                               (graph.py)
"""

from geoal.geometry.curve import (
    constant_speed,
    curve_energy,
    curve_length,
    resample,
    straight_line,
    subdivide,
)
from geoal.geometry.geodesic import Geodesic, GeodesicError, GeodesicOptions, geodesic
from geoal.geometry.graph import LatentGraph
from geoal.geometry.metric import (
    half_logdet_of_jacobian,
    jacobian,
    log_magnification_factor,
    log_mf_grid,
    magnification_factor,
    metric_tensor,
    value_and_jacobian,
)

__all__ = [
    "jacobian",
    "value_and_jacobian",
    "half_logdet_of_jacobian",
    "metric_tensor",
    "log_magnification_factor",
    "magnification_factor",
    "log_mf_grid",
    "curve_length",
    "curve_energy",
    "resample",
    "subdivide",
    "constant_speed",
    "straight_line",
    "geodesic",
    "Geodesic",
    "GeodesicOptions",
    "GeodesicError",
    "LatentGraph",
]
