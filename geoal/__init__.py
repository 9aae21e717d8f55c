"""geoal — active learning from data uncertainty and model sensitivity.

An implementation of Chen et al., "Active Learning based on Data Uncertainty and Model
Sensitivity" (IROS 2018): an IWAE whose decoder variance is an RBF network, the latent space
treated as a Riemannian manifold with the pull-back metric G = J_μᵀJ_μ + J_σᵀJ_σ, and the
magnification factor sqrt(det G) as an acquisition function.

Sub-packages:
    geoal.geometry     Jacobians, metric tensor, magnification factor, geodesics (torch only).
    geoal.model        IWAE bound, encoder, decoder, RBF precision, α calibration, training.
    geoal.acquisition  acquisition threshold τ and the pool strategies.
    geoal.experiments  the experiments as plugins (toy, npz, pendulum, panda).
    geoal.pool, geoal.stream   the two active-learning loops; geoal.store their files.
    geoal.data         data sets and simulators.
    geoal.errors       GeoalError and its subclasses.
The map of the code: docs/ARCHITECTURE.md.
"""

from geoal.settings import apply_defaults as _apply_defaults

_apply_defaults()

__version__ = "0.1.0"
