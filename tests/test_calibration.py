"""α calibration (paper eq. upal) on a trained toy model, checked with torch.autograd."""

from __future__ import annotations

import pytest
import torch
from torch.autograd.functional import jacobian as autograd_jacobian

from geoal.config import CalibrationConfig
from geoal.model import CalibrationError, calibrate_alpha


def _max_frobenius(f, z: torch.Tensor) -> float:
    """Oracle: rows are independent, so d(Σ_b f(z)_b)/dz stacks every per-point Jacobian."""
    J = autograd_jacobian(lambda zz: f(zz).sum(0), z, vectorize=True)  # (D, B, d)
    return float(J.pow(2).sum(dim=(0, 2)).sqrt().max())


def test_alpha_calibration_meets_its_tolerance(trained_toy, calibration_config):
    result, x = trained_toy
    model = result.model
    z = model.encoder_means(x)
    alpha_before = float(model.rbf.alpha)
    try:
        cal = calibrate_alpha(model, z, calibration_config)
        assert cal.residual <= calibration_config.rtol
        assert float(model.rbf.alpha) == pytest.approx(cal.alpha)
        jmu, jsig = _max_frobenius(model.decoder_mean, z), _max_frobenius(model.decoder_std, z)
        assert jmu == pytest.approx(cal.max_jac_mean, rel=1e-5)
        assert abs(jsig - jmu) <= 1.01 * calibration_config.rtol * jmu
    finally:
        model.rbf.alpha.fill_(alpha_before)  # the model is shared by other tests


def test_no_crossing_is_a_clear_error(trained_toy):
    result, x = trained_toy
    model = result.model
    alpha_before = float(model.rbf.alpha)
    narrow = CalibrationConfig(alpha_min=1e-6, alpha_max=1e-5, n_grid=5)
    with pytest.raises(CalibrationError, match="Widen calibration.alpha_min/alpha_max"):
        calibrate_alpha(model, model.encoder_means(x), narrow)
    assert float(model.rbf.alpha) == alpha_before  # left as it was
