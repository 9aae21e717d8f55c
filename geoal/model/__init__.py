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
from geoal.model.training import TrainResult, train_iwae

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
