"""The IWAE with an RBF-network decoder variance (paper Sections methods-iwae, methods-geodesic).

Public API:
    iwae_bound                  the bound, (K, B) terms → (B,)
    IWAE                        encoder / decoder / embedding
    train_iwae, TrainResult     two-phase Lightning training with failure retries
    calibrate_alpha, with_alpha α calibration (paper eq. upal): find α, then apply it
    save_model, load_model      weights + architecture, loaded with weights_only=True
"""

from geoal.errors import CalibrationError, CheckpointError
from geoal.model.bound import iwae_bound, log_normal_diag, log_standard_normal
from geoal.model.calibration import AlphaCalibration, calibrate_alpha, with_alpha
from geoal.model.iwae import IWAE, load_model, reconstruction_error, save_model


def __getattr__(name: str):
    """`train_iwae` and `TrainResult` load Lightning: imported on first use, so that the model,
    its checkpoints and the geometry load without it."""
    if name in ("train_iwae", "TrainResult"):
        from geoal.model import training

        return getattr(training, name)
    raise AttributeError(f"module 'geoal.model' has no attribute {name!r}")

__all__ = [
    "iwae_bound",
    "log_normal_diag",
    "log_standard_normal",
    "IWAE",
    "reconstruction_error",
    "save_model",
    "load_model",
    "CheckpointError",
    "calibrate_alpha",
    "with_alpha",
    "AlphaCalibration",
    "CalibrationError",
    "train_iwae",
    "TrainResult",
]
