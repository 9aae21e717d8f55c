"""Riemannian geometry of a latent space under a differentiable map f: (B, d) → (B, D).

Imports torch only. Public API (stable names, see DESIGN.md):
    jacobian, metric_tensor, log_magnification_factor, magnification_factor
"""

from geoal.geometry.metric import (
    jacobian,
    log_magnification_factor,
    magnification_factor,
    metric_tensor,
)

__all__ = ["jacobian", "metric_tensor", "log_magnification_factor", "magnification_factor"]
