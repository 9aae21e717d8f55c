"""α calibration (paper eq. upal) on a trained toy model, checked with torch.autograd."""

from __future__ import annotations

import copy

import pytest
import torch
from torch.autograd.functional import jacobian as autograd_jacobian

from geoal.config import CalibrationConfig
from geoal.model import CalibrationError, calibrate_alpha, with_alpha
from tests.conftest import tiny_config


def _max_frobenius(f, z: torch.Tensor) -> float:
    """Oracle: rows are independent, so d(Σ_b f(z)_b)/dz stacks every per-point Jacobian."""
    J = autograd_jacobian(lambda zz: f(zz).sum(0), z, vectorize=True)  # (D, B, d)
    return float(J.pow(2).sum(dim=(0, 2)).sqrt().max())


def test_alpha_calibration_meets_its_tolerance(trained_toy, calibration_config):
    """The calibrated α meets eq. upal to rtol (Jacobians by torch.autograd), and finding it
    leaves the model as it was: `with_alpha` applies it to a model the caller owns."""
    result, x = trained_toy
    model = copy.deepcopy(result.model)  # the session's model stays untouched either way
    z = model.encoder_means(x)
    alpha_before = float(model.rbf.alpha)
    cal = calibrate_alpha(model, z, calibration_config)
    assert float(model.rbf.alpha) == alpha_before  # not changed by the search
    assert cal.residual <= calibration_config.rtol
    model = with_alpha(model, cal.alpha)
    assert float(model.rbf.alpha) == cal.alpha
    jmu, jsig = _max_frobenius(model.decoder_mean, z), _max_frobenius(model.decoder_std, z)
    assert jmu == pytest.approx(cal.max_jac_mean, rel=1e-5)
    assert abs(jsig - jmu) <= 1.01 * calibration_config.rtol * jmu


def test_no_crossing_is_a_clear_error(trained_toy):
    result, x = trained_toy
    model = result.model
    alpha_before = float(model.rbf.alpha)
    narrow = CalibrationConfig(alpha_min=1e-6, alpha_max=1e-5, n_grid=5)
    with pytest.raises(CalibrationError, match="Widen calibration.alpha_min/alpha_max"):
        calibrate_alpha(model, model.encoder_means(x), narrow)
    assert float(model.rbf.alpha) == alpha_before  # left as it was


def test_alpha_scale_multiplies_the_calibrated_alpha_and_tau_follows(toy_data):
    """calibration.alpha_scale = 3: the same training and the same eq.-upal crossing, the model's
    α three times it, and τ read off the MF of the model with that α."""
    from geoal.fit import fit, tau_of

    x = torch.as_tensor(toy_data.train[:600])
    base = tiny_config(warmup_steps=30, rbf_steps=20, max_retries=0)
    scaled = base.model_copy(update={"calibration": base.calibration.model_copy(
        update={"alpha_scale": 3.0})})
    one, three = fit(base, x, seed=0), fit(scaled, x, seed=0)
    assert three.alpha == pytest.approx(3.0 * one.alpha, rel=1e-6)
    assert float(three.model.rbf.alpha) == three.alpha
    assert three.metrics["alpha_residual"] == one.metrics["alpha_residual"]  # one crossing
    weights = {k: v for k, v in three.model.state_dict().items() if k != "rbf.alpha"}
    assert all(torch.equal(v, one.model.state_dict()[k]) for k, v in weights.items())
    assert three.tau == tau_of(three.model, three.latents, scaled)[0]
    assert three.tau != pytest.approx(one.tau, rel=1e-3)
