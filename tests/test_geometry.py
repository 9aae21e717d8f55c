"""Geometry against oracles: torch.autograd Jacobians, linear maps, and the unit sphere."""

from __future__ import annotations

import math

import pytest
import torch
from torch.autograd.functional import jacobian as autograd_jacobian

from geoal.acquisition import quantile_threshold, threshold
from geoal.geometry import (
    GeodesicError,
    GeodesicOptions,
    LatentGraph,
    curve_length,
    geodesic,
    jacobian,
    log_magnification_factor,
    magnification_factor,
    metric_tensor,
    resample,
    straight_line,
)
from geoal.geometry.curve import curve_energy, subdivide

METHODS = ["graph+discrete", "discrete", "nn", "graph"]


def _mlp(d: int, D: int, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Linear(d, 16), torch.nn.Tanh(), torch.nn.Linear(16, 16), torch.nn.Softplus(),
        torch.nn.Linear(16, D),
    ).double()


@pytest.mark.parametrize(("d", "D", "seed"), [(2, 5, 0), (2, 40, 1), (3, 2, 2)])
def test_jacobian_matches_autograd(d, D, seed):
    f = _mlp(d, D, seed)
    z = torch.randn(17, d, dtype=torch.float64)
    ours = jacobian(f, z)
    ref = torch.stack([autograd_jacobian(lambda v: f(v[None])[0], zi) for zi in z])  # (B, D, d)
    torch.testing.assert_close(ours, ref, atol=1e-10, rtol=0)
    torch.testing.assert_close(jacobian(f, z, chunk_size=5), ours, atol=1e-14, rtol=0)


A = torch.tensor([[2.0, 0.5], [-1.0, 1.5], [0.3, -0.7]], dtype=torch.float64)


def linear(z: torch.Tensor) -> torch.Tensor:
    return z @ A.T


def test_linear_map_metric_and_mf():
    z = torch.randn(50, 2, dtype=torch.float64) * 10
    G = metric_tensor(linear, z)
    torch.testing.assert_close(G, (A.T @ A).expand(50, 2, 2), atol=1e-12, rtol=0)
    mf = magnification_factor(linear, z, eps=0.0)
    torch.testing.assert_close(mf, torch.sqrt(torch.det(A.T @ A)).expand(50), atol=1e-12, rtol=0)


@pytest.mark.parametrize("method", METHODS)
def test_linear_map_geodesic_is_the_straight_line(method):
    z0 = torch.tensor([-1.0, 0.5], dtype=torch.float64)
    z1 = torch.tensor([1.5, -0.8], dtype=torch.float64)
    geo = geodesic(linear, z0, z1, method=method, n_points=16)
    expect = float((A @ (z1 - z0)).norm())
    assert geo.length == pytest.approx(expect, rel=1e-6)
    # every point on the segment z0 → z1
    u = (z1 - z0) / (z1 - z0).norm()
    rel = geo.points - z0
    off = (rel - (rel @ u)[:, None] * u).norm(dim=1)
    assert float(off.max()) < 1e-4
    assert torch.equal(geo.points[0], z0) and torch.equal(geo.points[-1], z1)


def sphere(z: torch.Tensor) -> torch.Tensor:
    """f(θ, φ) = (sin θ cos φ, sin θ sin φ, cos θ), the unit sphere.

    ∂f/∂θ = (cos θ cos φ, cos θ sin φ, −sin θ), ∂f/∂φ = (−sin θ sin φ, sin θ cos φ, 0): the two
    columns are orthogonal with norms 1 and sin θ, so G = diag(1, sin²θ) and MF = sin θ.
    Geodesics are great circles: d = arccos(cos θ0 cos θ1 + sin θ0 sin θ1 cos(φ1 − φ0)).
    """
    th, ph = z[:, 0], z[:, 1]
    return torch.stack([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()], 1)


def _great_circle(z0, z1) -> float:
    c = math.cos(z0[0]) * math.cos(z1[0]) + math.sin(z0[0]) * math.sin(z1[0]) * math.cos(z1[1] - z0[1])
    return math.acos(c)


def test_sphere_metric_and_mf_match_closed_form():
    z = torch.stack([torch.rand(100) * 2.8 + 0.15, torch.rand(100) * 6 - 3], 1).double()
    G = metric_tensor(sphere, z)
    expect = torch.zeros(100, 2, 2, dtype=torch.float64)
    expect[:, 0, 0], expect[:, 1, 1] = 1.0, z[:, 0].sin() ** 2
    torch.testing.assert_close(G, expect, atol=1e-12, rtol=0)
    torch.testing.assert_close(magnification_factor(sphere, z, eps=0.0), z[:, 0].sin(), atol=1e-12, rtol=0)


@pytest.mark.parametrize("method", METHODS)
def test_sphere_geodesic_length_is_the_great_circle(method):
    """From (θ, φ) = (1, −1) to (1, 1): the latent straight line follows a parallel, 7 % longer
    than the great circle (1.683 vs 1.574)."""
    z0 = torch.tensor([1.0, -1.0], dtype=torch.float64)
    z1 = torch.tensor([1.0, 1.0], dtype=torch.float64)
    geo = geodesic(sphere, z0, z1, method=method, n_points=32)
    exact = _great_circle(z0.tolist(), z1.tolist())
    assert curve_length(sphere, resample(straight_line(z0, z1, 2), 1024)) > 1.06 * exact
    assert geo.length == pytest.approx(exact, rel=0.01)
    assert geo.length >= exact * (1 - 1e-6)  # nothing is shorter than the geodesic
    assert geo.max_mf == pytest.approx(float(geo.points[:, 0].sin().max()), rel=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refinement_never_longer_and_energy_non_increasing(seed):
    f = _mlp(2, 6, seed)
    z0, z1 = torch.tensor([-2.0, -1.0], dtype=torch.float64), torch.tensor([2.0, 1.5], dtype=torch.float64)
    line = curve_length(f, resample(straight_line(z0, z1, 2), 1024))
    for method in ("graph+discrete", "discrete"):
        geo = geodesic(f, z0, z1, method=method)
        assert geo.length <= geo.start_length + 1e-12
        assert geo.length <= line + 1e-12
        trace = geo.energy_trace
        assert all(b <= a * (1 + 1e-12) for a, b in zip(trace, trace[1:], strict=False)), trace


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_length_stop_ends_no_later_and_as_short_as_the_energy_stop(seed):
    """Stopping once the length has settled (`GeodesicOptions.length_tol`) runs no more
    iterations than the energy's stop alone and ends within the length tolerance of it."""
    f = _mlp(2, 6, seed)
    z0, z1 = torch.tensor([-2.0, -1.0], dtype=torch.float64), torch.tensor([2.0, 1.5], dtype=torch.float64)
    settled = geodesic(f, z0, z1, method="discrete")
    energy_only = geodesic(f, z0, z1, method="discrete", options=GeodesicOptions(length_tol=0.0))
    assert settled.iterations <= energy_only.iterations
    assert settled.length == pytest.approx(energy_only.length, rel=2 * GeodesicOptions().length_tol)
    with torch.no_grad():  # the reported energy is the returned curve's
        energy = float(curve_energy(f, subdivide(settled.points, GeodesicOptions().energy_subdivisions)))
    assert settled.energy == pytest.approx(energy, rel=1e-9)


def test_mf_spacing_is_reported_and_dense():
    z0, z1 = torch.tensor([1.0, -1.0], dtype=torch.float64), torch.tensor([1.0, 1.0], dtype=torch.float64)
    geo = geodesic(sphere, z0, z1, method="discrete", options=GeodesicOptions(mf_points=2001))
    assert len(geo.mf) == 2001 and geo.t[0] == 0 and geo.t[-1] == pytest.approx(1.0)
    latent_len = float((geo.points[1:] - geo.points[:-1]).norm(dim=1).sum())
    assert geo.mf_spacing == pytest.approx(latent_len / 2000, rel=1e-3)


def test_disconnected_knn_graph_is_a_clear_error():
    g = torch.Generator().manual_seed(0)
    left = torch.randn(30, 2, generator=g, dtype=torch.float64) * 0.1 - 5
    right = torch.randn(30, 2, generator=g, dtype=torch.float64) * 0.1 + 5
    with pytest.raises(GeodesicError, match="not connected"):
        geodesic(linear, left[0], right[0], method="graph", latents=torch.cat([left, right]),
                 options=GeodesicOptions(graph="knn", knn=3))


def test_mf_finite_and_positive_far_away_on_trained_model(trained_toy):
    result, _ = trained_toy
    z = torch.tensor([[1e3, 0.0], [0.0, -1e3], [-7e2, 7e2]])
    log_mf = log_magnification_factor(result.model.embedding, z)
    assert torch.isfinite(log_mf).all()
    assert (magnification_factor(result.model.embedding, z) > 0).all()


def test_chunked_mf_equals_unchunked(trained_toy):
    result, x = trained_toy
    z = result.model.encoder_means(x)
    a = log_magnification_factor(result.model.embedding, z, chunk_size=97)
    b = log_magnification_factor(result.model.embedding, z, chunk_size=None)
    torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


def test_threshold_is_mean_plus_std():
    mf = torch.tensor([1.0, 2.0, 3.0, 10.0])
    assert threshold(mf) == pytest.approx(4.0 + math.sqrt(12.5))
    logs = mf.double().log()
    assert threshold(mf, log_space=True) == pytest.approx(math.exp(logs.mean() + logs.std(unbiased=False)))
    with pytest.raises(ValueError):
        threshold(torch.tensor([1.0, -1.0]))


def test_nn_solver_is_deterministic_and_leaves_global_rng_alone():
    z0, z1 = torch.tensor([1.0, -1.0], dtype=torch.float64), torch.tensor([1.0, 1.0], dtype=torch.float64)
    opts = GeodesicOptions(nn_steps=50)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = geodesic(sphere, z0, z1, method="nn", options=opts)
    assert torch.equal(torch.rand(1), before)
    torch.manual_seed(999)
    b = geodesic(sphere, z0, z1, method="nn", options=opts)
    assert torch.equal(a.points, b.points)


def _ring(z: torch.Tensor) -> torch.Tensor:
    """f(z) = (z, 50 (‖z‖ − 1)): leaving the unit circle costs 50 per unit of radius, so the
    geodesic between two points of the circle is (nearly) the arc between them."""
    return torch.cat([z, 50.0 * (z.norm(dim=-1, keepdim=True) - 1.0)], -1)


@pytest.mark.parametrize("graph", ["knn", "grid+knn"])
def test_graph_with_latents_follows_a_thin_manifold(graph):
    """Closed form: on the circle the geodesic from 0° to 120° is the arc, length 2π/3, while
    the straight line costs ≥ 2·50·0.5 under f. The latents' k-NN edges follow the arc.
    (A polygon inscribed in the circle pays the barrier on its chords' sagitta, measured on the
    dense resampling, so the length is bounded loosely; the curve itself must hug the circle.)"""
    phi = torch.linspace(0, 2 * math.pi, 600, dtype=torch.float64)[:-1]
    circle = torch.stack([phi.cos(), phi.sin()], 1)  # (599, 2), the "training latents"
    z0, z1 = circle[0], torch.tensor([math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)],
                                     dtype=torch.float64)
    opts = GeodesicOptions(graph=graph, grid_size=16, edge_subdivisions=8)
    geo = geodesic(_ring, z0, z1, n_points=64, latents=circle, options=opts)
    arc = 2 * math.pi / 3
    assert curve_length(_ring, straight_line(z0, z1, 1024)) > 20 * arc  # the shortcut is dear
    assert arc * 0.99 < geo.length < arc * 1.15
    assert float((geo.points.norm(dim=1) - 1).abs().max()) < 0.02
    angle = torch.atan2(geo.points[:, 1], geo.points[:, 0])
    assert (angle.diff() > -1e-9).all()  # along the arc, never back


def test_grid_and_knn_graph_joins_disconnected_islands():
    """Two separated latent clusters: the k-NN graph alone is disconnected (a clear error, see
    above); grid ∪ k-NN crosses the gap through the grid and still starts the straight line
    for a linear map (whose geodesic is the segment)."""
    g = torch.Generator().manual_seed(0)
    left = torch.randn(30, 2, generator=g, dtype=torch.float64) * 0.1 - 5
    right = torch.randn(30, 2, generator=g, dtype=torch.float64) * 0.1 + 5
    geo = geodesic(linear, left[0], right[0], latents=torch.cat([left, right]),
                   options=GeodesicOptions(graph="grid+knn", knn=3))
    expected = float(linear((right[0] - left[0]).unsqueeze(0)).norm())
    assert geo.length == pytest.approx(expected, rel=1e-4)


def test_grid_and_knn_graph_reaches_a_run_of_repeated_latents():
    """A run of k + 1 or more near-identical latents (a demonstration's rest frames at 1 kHz)
    in the middle of a grid cell whose corners hold such runs too is a k-NN island: every
    point's k nearest are its own copies, and the nearby grid nodes' are their corner copies.
    Each latent's edges to its 4 nearest grid nodes join it; under a linear map the path's
    length is then the straight segment's."""
    from geoal.geometry.graph import grid

    ends = torch.tensor([[-3.0, -3.0], [3.0, 3.0]], dtype=torch.float64)  # they set the box
    nodes, _, _, cell = grid(ends, 16, 0.25)
    centre = nodes[(nodes - 0.1).norm(dim=1).argmin()] + cell / 2  # (2,) a cell's centre
    corners = nodes[(nodes - centre).norm(dim=1) < cell]  # (4, 2)
    g = torch.Generator().manual_seed(0)
    runs = [p + 1e-9 * torch.randn(10, 2, generator=g, dtype=torch.float64)
            for p in (*corners, centre)]
    latents = torch.cat(runs)  # (50, 2): four runs on the corners, one in the middle
    opts = GeodesicOptions(graph="grid+knn", knn=8, grid_size=16)
    graph = LatentGraph.build(linear, latents, opts, ends)
    path = graph.path(ends[0], runs[-1][0])
    assert torch.allclose(path[-1], runs[-1][0])
    geo = geodesic(linear, ends[0], runs[-1][0], latents=latents, options=opts)
    expected = float(linear((runs[-1][0] - ends[0]).unsqueeze(0)).norm())
    assert geo.length == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize(("decoder", "activation", "distance", "variance"), [
    ("mlp", "softplus", "squared", "rbf"),
    ("residual", "sigmoid", "norm", "rbf"),
    ("mlp", "identity", "squared", "global"),
])
def test_the_embeddings_forward_mode_jacobian_equals_jacfwd(decoder, activation, distance, variance):
    """`IWAE.embedding.jacobian` (hand-written forward mode, the RBF head in closed form) is the
    exact Jacobian: equal to torch.func.jacfwd of the same map to 1e-10 in float64, away from the
    centres and at one, for both decoders, every output activation and both RBF distances."""
    from geoal.config import ModelConfig
    from geoal.model import IWAE

    torch.manual_seed(0)
    model = IWAE(ModelConfig(x_dim=7, decoder=decoder, decoder_hidden=24, decoder_layers=3,
                             mean_activation=activation, rbf_distance=distance, n_centres=5))
    model = model.double()
    with torch.no_grad():
        model.rbf.centres.normal_()
        model.rbf.raw_weight.normal_()
        for p in model.decoder_mean.parameters():
            p.normal_(0, 0.5)  # residual blocks start at zero: make their branch count
    model.variance = variance
    z = torch.cat([torch.randn(30, 2, dtype=torch.float64), model.rbf.centres[:1]])
    with torch.no_grad():
        exact = model.embedding.jacobian(z)  # (B, 2D, d)
    reference = jacobian(lambda t: model.embedding(t), z)  # a plain callable: jacfwd under vmap
    assert exact.shape == (31, 14, 2)
    if variance == "rbf":  # J_σ carries signal, so the comparison below tests the RBF rule
        assert float(exact[:, 7:].abs().max()) > 1e-3
    else:  # a global σ does not depend on z
        assert float(exact[:, 7:].abs().max()) == 0.0
    torch.testing.assert_close(exact, reference, rtol=0, atol=1e-10)


def test_quantile_threshold_is_the_datas_quantile():
    mf = torch.arange(1.0, 1002.0)  # 1 … 1001: the q-quantile is 1 + 1000 q exactly
    assert quantile_threshold(mf, 0.999) == pytest.approx(1000.0)
    assert quantile_threshold(mf, 0.5) == pytest.approx(501.0)
    with pytest.raises(ValueError):
        quantile_threshold(torch.tensor([1.0, float("nan")]), 0.5)


def test_tau_of_follows_the_calibration_rule_and_data(trained_toy):
    from geoal.config import CalibrationConfig
    from geoal.fit import tau_of
    from tests.conftest import tiny_config

    result, x = trained_toy
    model, z = result.model, result.model.encoder_means(x)
    with torch.no_grad():
        mf = log_magnification_factor(model.embedding, z).exp()
    cfg = tiny_config()
    assert tau_of(model, z, cfg) == pytest.approx((threshold(mf), threshold(mf)))
    cfg = cfg.model_copy(update={"calibration": CalibrationConfig(
        threshold="quantile", threshold_quantile=0.99, threshold_data="initial")})
    tau, paper = tau_of(model, z, cfg, n_initial=300)  # the first 300 rows are "the initial data"
    assert tau == pytest.approx(float(torch.quantile(mf[:300].double(), 0.99)))
    assert paper == pytest.approx(threshold(mf))  # the paper's τ is always over all latents
    assert tau != pytest.approx(float(torch.quantile(mf.double(), 0.99)))


def test_constant_speed_equalises_the_length_under_the_map():
    from geoal.geometry import constant_speed

    scale = torch.tensor([1.0, 3.0], dtype=torch.float64)

    def f(z):  # a linear map: lengths along z2 count 3×
        return z * scale

    # an L: (0,0) → (1,0) (length 1 under f) → (1,1) (length 3), densely sampled
    leg = torch.linspace(0, 1, 201, dtype=torch.float64)
    curve = torch.cat([torch.stack([leg, 0 * leg], 1), torch.stack([1 + 0 * leg[1:], leg[1:]], 1)])
    points, t = constant_speed(curve, 5, f)  # lengths 0, 1, 2, 3, 4 under f
    expected = torch.tensor([[0, 0], [1, 0], [1, 1 / 3], [1, 2 / 3], [1, 1]], dtype=torch.float64)
    torch.testing.assert_close(points, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(t, torch.tensor([0, 0.5, 0.5 + 1 / 6, 0.5 + 1 / 3, 1.0],
                                               dtype=torch.float64), atol=1e-12, rtol=0)
    steps = (f(points[1:]) - f(points[:-1])).norm(dim=-1)
    torch.testing.assert_close(steps, torch.ones(4, dtype=torch.float64), atol=1e-12, rtol=0)


def test_subdivide_puts_equally_spaced_points_on_every_segment():
    from geoal.geometry.curve import subdivide

    p = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]], dtype=torch.float64)
    assert subdivide(p, 1) is p
    q = subdivide(p, 4)  # (2·4 + 1, 2)
    expected = torch.tensor([[0, 0], [0.25, 0], [0.5, 0], [0.75, 0], [1, 0],
                             [1, 0.5], [1, 1], [1, 1.5], [1, 2]], dtype=torch.float64)
    torch.testing.assert_close(q, expected, atol=0, rtol=0)


@pytest.mark.parametrize("s", [1, 3])
def test_gauss_newton_system_is_the_residuals_jacobian_squared(s):
    """H = JᵣᵀJᵣ and g = Jᵣᵀr of the subdivided curve's residuals r_m = f(q_{m+1}) − f(q_m)
    over the interior points, with Jᵣ from torch.autograd."""
    from geoal.geometry.curve import subdivide
    from geoal.geometry.geodesic import _block_system

    f = _mlp(2, 5, 3)
    p = torch.randn(6, 2, dtype=torch.float64)

    def residuals(inner: torch.Tensor) -> torch.Tensor:  # ((T − 2)·d,) → ((T − 1)·s·D,)
        y = f(subdivide(torch.cat([p[:1], inner.view(-1, 2), p[-1:]]), s))
        return (y[1:] - y[:-1]).flatten()

    inner = p[1:-1].flatten()
    Jr = autograd_jacobian(residuals, inner)  # (R·D, (T − 2)·d)
    q = subdivide(p, s)
    H, g = _block_system(jacobian(f, q), (f(q)[1:] - f(q)[:-1]), s)
    torch.testing.assert_close(H, Jr.T @ Jr, atol=1e-12, rtol=0)
    torch.testing.assert_close(g, Jr.T @ residuals(inner), atol=1e-12, rtol=0)


def test_value_and_jacobian_of_a_plain_map_and_of_the_embedding(trained_toy):
    """A plain map: f and its closed-form Jacobian (the sphere's columns, see `sphere`). The
    trained embedding's one forward-mode pass: the map's values and torch.func.jacfwd of the map
    as a plain callable, in float32."""
    from geoal.geometry.metric import value_and_jacobian

    z = torch.randn(9, 2, dtype=torch.float64)
    y, J = value_and_jacobian(sphere, z)
    th, ph = z[:, 0], z[:, 1]
    d_theta = torch.stack([th.cos() * ph.cos(), th.cos() * ph.sin(), -th.sin()], 1)  # (B, 3)
    d_phi = torch.stack([-th.sin() * ph.sin(), th.sin() * ph.cos(), 0 * th], 1)
    torch.testing.assert_close(y, sphere(z), atol=0, rtol=0)
    torch.testing.assert_close(J, torch.stack([d_theta, d_phi], 2), atol=1e-12, rtol=0)
    f = trained_toy[0].model.embedding
    zf = z.float()
    y, J = value_and_jacobian(f, zf)
    torch.testing.assert_close(y, f(zf), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(J, jacobian(lambda t: f(t), zf), atol=1e-4, rtol=1e-4)
