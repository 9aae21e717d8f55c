"""Stream decision rules against closed forms: a linear map's stretch, a decoder that
cross-fades along one axis, a global rescale of the latent, and the conformal threshold's
false-alarm rate on exchangeable curves."""

from __future__ import annotations

import math
import sys

import pytest
import torch

from geoal.config import ConfigError, ReferenceConfig
from geoal.decision import (
    BUILTIN,
    RULES,
    Along,
    Observed,
    Rule,
    along,
    calibrate,
    conformal_threshold,
    get_rule,
    reference_curves,
)
from geoal.geometry import GeodesicOptions, geodesic, resample, straight_line

A = torch.tensor([[2.0, 0.5], [-1.0, 1.5], [0.3, -0.7]], dtype=torch.float64)


def linear(z: torch.Tensor) -> torch.Tensor:
    return z @ A.T


def _line(direction, n: int = 33) -> torch.Tensor:
    v = torch.as_tensor(direction, dtype=torch.float64)
    return straight_line(-v, v, n)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.6, -0.8)])
def test_linear_map_profiles_are_closed_form(direction):
    """f(z) = A z: the stretch along direction v is ‖A v‖ / ‖v‖ at every point, λ_max is the
    largest singular value of A, MF is sqrt(det AᵀA) (+ the floor ε, 1e-12)."""
    a = along(linear, _line(direction))
    v = torch.tensor(direction, dtype=torch.float64)
    stretch = RULES["stretch"]().profile(a)
    torch.testing.assert_close(stretch, torch.full((33,), float((A @ v).norm() / v.norm()),
                                                   dtype=torch.float64), atol=1e-12, rtol=0)
    top = float(torch.linalg.svdvals(A)[0])
    torch.testing.assert_close(RULES["lambda_max"]().profile(a), torch.full((33,), top,
                                                                             dtype=torch.float64))
    mf = float(torch.det(A.T @ A).sqrt())
    assert torch.allclose(RULES["mf"]().profile(a), torch.tensor(mf, dtype=torch.float64), rtol=1e-9)


B = torch.tensor([[0.0, 4.0], [1.0, -2.0], [5.0, 0.0]], dtype=torch.float64)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.6, -0.8)])
def test_mean_stretch_reads_the_mean_half_of_the_jacobian(direction):
    """f(z) = [A z, B z + c], an embedding [μ, σ]: the mean stretch along v is ‖A v‖ / ‖v‖ at
    every point, whatever σ does, while the stretch is ‖[A; B] v‖ / ‖v‖."""
    c = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    a = along(lambda z: torch.cat([z @ A.T, z @ B.T + c], -1), _line(direction))
    v = torch.tensor(direction, dtype=torch.float64)
    torch.testing.assert_close(RULES["mean_stretch"]().profile(a),
                               torch.full((33,), float((A @ v).norm()), dtype=torch.float64),
                               atol=1e-12, rtol=0)
    both = float(torch.cat([A @ v, B @ v]).norm())
    torch.testing.assert_close(RULES["stretch"]().profile(a),
                               torch.full((33,), both, dtype=torch.float64), atol=1e-12, rtol=0)


def crossfade(z: torch.Tensor, width: float = 0.05) -> torch.Tensor:
    """Two images a, b (orthogonal, ‖b − a‖ = sqrt 2 · 3) cross-faded along z₁ over ``width``:
    f(z) = a + s(z₁ / w)(b − a), s the logistic function. Rank one: G = s'² ‖b − a‖² / w² e₁e₁ᵀ."""
    a = torch.zeros(8, dtype=z.dtype)
    b = torch.zeros(8, dtype=z.dtype)
    a[0], b[1] = 3.0, 3.0
    return a + torch.sigmoid(z[:, :1] / width) * (b - a)


def test_a_crossfade_is_seen_by_the_stretch_and_hidden_from_mf():
    """Along z₁ through the fade the stretch peaks at ‖b − a‖ / (4w) (s'(0) = 1/4), and so
    does sqrt λ_max; det G = 0, so MF is the floor sqrt(ε (λ + ε)) — the area measure misses a
    one-directional stretch however steep."""
    a = along(crossfade, _line((1.0, 0.0), 101))  # the midpoint is z = 0
    peak = 3 * math.sqrt(2) / (4 * 0.05)
    assert float(RULES["stretch"]().profile(a).max()) == pytest.approx(peak, rel=1e-9)
    assert float(RULES["lambda_max"]().profile(a).max()) == pytest.approx(peak, rel=1e-9)
    floor = math.sqrt(1e-12 * (peak**2 + 1e-12))
    assert float(RULES["mf"]().profile(a).max()) == pytest.approx(floor, rel=1e-6)
    across = along(crossfade, _line((0.0, 1.0), 101) + torch.tensor([0.5, 0.0], dtype=torch.float64))
    assert float(RULES["stretch"]().profile(across).max()) < 1e-9  # nothing changes along z₂


def _mlp(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(2, 16), torch.nn.Tanh(), torch.nn.Linear(16, 6)).double()


def _two_clusters(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, 2, generator=g, dtype=torch.float64) * 0.2
    z[: n // 2, 0] += 2.0
    return z


def test_geoals_rules_do_not_move_with_a_global_rescale_of_the_latent():
    """z' = s z, f'(z') = f(z' / s): the same model in other coordinates. MF moves by s⁻²;
    stretch and λ_max, in units of their median over the reference curves and against a
    threshold from those curves, stay the same to 1e-6."""
    f, z = _mlp(0), _two_clusters(400, 1)
    curve = straight_line(z[0], z[-1], 64)
    ratios = {}
    for s in (1.0, 7.3):
        fs = lambda x, s=s: f(x / s)  # noqa: E731
        dec = calibrate("stretch", fs, z * s, 1.0, ReferenceConfig(curves=50), seed=3)
        ratios[s] = dec.ratios(along(fs, resample(curve * s, 256)))  # τ = 1: "mf" is MF itself
    for rule in ("stretch", "mean_stretch", "lambda_max"):
        assert ratios[7.3][rule] == pytest.approx(ratios[1.0][rule], rel=1e-6), rule
    assert ratios[7.3]["mf"] == pytest.approx(ratios[1.0]["mf"] / 7.3**2, rel=1e-6)


class _Autoencoder:
    """f(z) = [μ(z), σ(z)] of a decoder μ with an encoder m, as `geoal.model.Embedding` gives
    them: μ, m and the constant σ are given functions, in latent coordinates scaled by s
    (μ_s(z) = μ(z / s), m_s(x) = s m(x): the same model in other coordinates)."""

    def __init__(self, mean, encoder, scale: float = 1.0):
        self.mean, self.encoder, self.scale = mean, encoder, scale

    def __call__(self, z):
        mu = self.mean(z / self.scale)
        return torch.cat([mu, torch.full_like(mu, 0.1)], -1)

    def reencoded(self, y):
        return self.mean(self.encoder(y[:, : y.shape[1] // 2]) / self.scale)  # μ_s(m_s(x))


def _pinv_encoder(x):  # the exact inverse of `linear` on its range
    return x @ torch.linalg.pinv(A).T


def _nearest_end(x):
    """The latent of whichever of `crossfade`'s two images is nearer (ties to a): (B, D) → (B, 2)."""
    a, b = crossfade(torch.tensor([[-1.0, 0.0], [1.0, 0.0]], dtype=x.dtype))
    to_b = ((x - b).norm(dim=-1) < (x - a).norm(dim=-1)).to(x.dtype)
    return torch.stack([2 * to_b - 1, torch.zeros_like(to_b)], -1)


def test_roundtrip_is_zero_for_an_exact_inverse_and_half_the_difference_on_a_crossfade():
    """μ(z) = A z with m = A⁺: μ(m(μ(z))) = μ(z), the profile is 0. A cross-fade between a and
    b with an encoder that sends an image to the nearer of the two: at the fade's midpoint the
    blend (a + b)/2 goes back to (almost) a, so the profile peaks at ≈ ‖b − a‖ / (2 sqrt D)
    there, and is at most s(−12) ‖b − a‖ / sqrt D where |z₁| ≥ 0.6 (12 fade widths)."""
    exact = along(_Autoencoder(linear, _pinv_encoder), _line((0.6, -0.8)))
    assert float(RULES["roundtrip"]().profile(exact).max()) < 1e-12
    a = along(_Autoencoder(crossfade, _nearest_end), _line((1.0, 0.0), 101))  # z = 0 at index 50
    profile = RULES["roundtrip"]().profile(a)
    back = 0.5 - torch.sigmoid(torch.tensor(-1 / 0.05, dtype=torch.float64))  # μ(−1, 0) = a + s(−20)(b − a)
    assert float(profile[50]) == pytest.approx(float(back) * 3 * math.sqrt(2) / math.sqrt(8), rel=1e-9)
    away = float(torch.sigmoid(torch.tensor(-0.6 / 0.05))) * 3 * math.sqrt(2) / math.sqrt(8)
    assert float(profile[:21].max()) <= away * (1 + 1e-6)  # |z₁| ≥ 0.6: the image is a or b
    assert float(profile[80:].max()) <= away * (1 + 1e-6)


def test_roundtrip_does_not_move_with_a_global_rescale_and_needs_an_encoder():
    """The same model in latent coordinates scaled by 7.3: the roundtrip ratio (profile,
    reference curves, threshold) equal to 1e-6. A map with no encoder records no roundtrip
    ratio, and cannot decide by it."""
    mlp, z = _mlp(0), _two_clusters(400, 1)
    encoder = lambda x: x[:, :2].tanh() * 2  # noqa: E731 — any encoder: the rule measures it
    curve = straight_line(z[0], z[-1], 64)
    ratios = {}
    for s in (1.0, 7.3):
        fs = _Autoencoder(lambda x: mlp(x)[:, :3], lambda x, s=s: s * encoder(x), s)
        dec = calibrate("roundtrip", fs, z * s, 1.0, ReferenceConfig(curves=50), seed=3)
        ratios[s] = dec.ratios(along(fs, resample(curve * s, 256)))
    assert set(ratios[1.0]) == set(BUILTIN) - {"nearest_data"}  # no training data given
    assert ratios[7.3]["roundtrip"] == pytest.approx(ratios[1.0]["roundtrip"], rel=1e-6)
    plain = calibrate("stretch", mlp, z, 1.0, ReferenceConfig(curves=50), seed=3)
    assert set(plain.ratios(along(mlp, curve))) == set(BUILTIN) - {"roundtrip", "nearest_data"}
    with pytest.raises(ValueError, match="roundtrip rule needs an embedding with an encoder"):
        calibrate("roundtrip", mlp, z, 1.0, ReferenceConfig(curves=50), seed=3)


def _off_range(n: int, eps: float, seed: int) -> torch.Tensor:
    """(n, 3) offsets of norm ``eps`` orthogonal to range(A): data x = A z + e that `linear`
    reconstructs to A z, each with error exactly ``eps``."""
    normal = torch.linalg.svd(A).U[:, 2]  # (3,) spans the complement of range(A)
    sign = torch.randint(0, 2, (n, 1), generator=torch.Generator().manual_seed(seed)) * 2 - 1
    return eps * sign.double() * normal


def test_nearest_data_is_one_on_the_data_and_the_closed_form_on_a_crossfade():
    """f(z) = A z, data x_n = A z_n + e_n with e_n ⊥ range(A), ‖e_n‖ = ε: each x_n
    reconstructs to A z_n with error ε, and at z = z_k the nearest observation is x_k, at
    distance ε: the profile is 1. A cross-fade between images a and b, observed as a + e and
    b + e' (‖e‖ = ‖e'‖ = ε, orthogonal to a, b and each other): at the fade's midpoint the blend
    (a + b)/2 is sqrt(‖b − a‖²/4 + ε²) from both, the profile sqrt(‖b − a‖² / (4ε²) + 1)."""
    z = _two_clusters(50, 3)
    x = linear(z) + _off_range(50, 0.1, 0)
    data = Observed.of(linear, z, x)
    torch.testing.assert_close(data.errors, torch.full((50,), 0.1, dtype=torch.float64))
    on = along(linear, z[:10], data=data)
    torch.testing.assert_close(RULES["nearest_data"]().profile(on),
                               torch.ones(10, dtype=torch.float64), rtol=1e-6, atol=0)
    ends = crossfade(torch.tensor([[-1.0, 0.0], [1.0, 0.0]], dtype=torch.float64))  # a, b: (2, 8)
    noise = torch.zeros(2, 8, dtype=torch.float64)
    noise[0, 2], noise[1, 3] = 0.2, 0.2
    fade = along(crossfade, _line((1.0, 0.0), 101),
                 data=Observed.of(crossfade, torch.tensor([[-1.0, 0.0], [1.0, 0.0]],
                                                          dtype=torch.float64), ends + noise))
    profile = RULES["nearest_data"]().profile(fade)
    gap = float((ends[1] - ends[0]).norm())  # ≈ 3 sqrt 2 (the ends are s(∓20) into the fade)
    assert float(profile[50]) == pytest.approx(math.sqrt(gap**2 / (4 * 0.2**2) + 1), rel=1e-6)
    assert float(profile[50]) == pytest.approx(float(profile.max()), rel=1e-12)
    assert float(profile[0]) == pytest.approx(1.0, rel=1e-6)  # the curve's end is an observation's


def test_nearest_data_does_not_move_with_a_global_rescale_and_needs_the_data():
    """The same model in latent coordinates scaled by 7.3, the data unchanged: the ratio
    (profile, reference curves, threshold) equal to 1e-6. Without the data the rule is not
    recorded, and cannot decide."""
    mlp, z = _mlp(0), _two_clusters(400, 1)
    g = torch.Generator().manual_seed(7)
    x = mlp(z).detach() + 0.05 * torch.randn(400, 6, generator=g, dtype=torch.float64)
    curve = straight_line(z[0], z[-1], 64)
    ratios = {}
    for s in (1.0, 7.3):
        fs = lambda v, s=s: mlp(v / s)  # noqa: E731
        data = Observed.of(fs, z * s, x)
        dec = calibrate("nearest_data", fs, z * s, 1.0, ReferenceConfig(curves=50), seed=3,
                        data=data)
        ratios[s] = dec.ratios(along(fs, resample(curve * s, 256), data=dec.data))
    assert "nearest_data" in ratios[1.0]
    assert ratios[7.3]["nearest_data"] == pytest.approx(ratios[1.0]["nearest_data"], rel=1e-6)
    with pytest.raises(ValueError, match="nearest_data rule needs the round's training data"):
        calibrate("nearest_data", mlp, z, 1.0, ReferenceConfig(curves=50), seed=3)


def test_reference_curves_stay_inside_the_data_and_repeat_under_a_seed():
    """Two clusters 2 apart (σ 0.2): no reference curve crosses between them (the long edges
    are dropped), each is spaced as asked, and the same seed draws the same curves."""
    z = _two_clusters(600, 2)
    cfg = ReferenceConfig(curves=60)
    curves = reference_curves(z, cfg, torch.Generator().manual_seed(0))
    assert len(curves) == 60
    for c in curves:
        assert bool(((c[:, 0] > 1.0).all()) or ((c[:, 0] < 1.0).all())), "a curve crossed the gap"
    again = reference_curves(z, cfg, torch.Generator().manual_seed(0))
    assert all(torch.equal(a, b) for a, b in zip(curves, again, strict=True))
    repeated = torch.cat([z, z[:1].expand(400, 2)])  # a run of rest frames: one latent 400 times
    for c in reference_curves(repeated, cfg, torch.Generator().manual_seed(1)):
        assert torch.isfinite(c).all() and len(c) >= 2


def test_reference_curves_do_not_cross_a_fold_of_the_latent():
    """A folded latent: two strips of latents 0.001 apart (neighbours in the latent), encoding
    observations 10 apart (two ends of the data). Through the latent alone, paths step between
    the strips; with ``max_observation_edge`` no edge joins observations that far apart, so every
    curve stays in one strip. Without the observations the option is refused."""
    g = torch.Generator().manual_seed(0)
    t = torch.rand(800, generator=g)
    strip = (torch.arange(800) % 2).double()  # 0: one strip, 1: the other
    z = torch.stack([t, 0.001 * strip], 1)  # (800, 2)
    x = torch.stack([t, 10 * strip, torch.zeros(800)], 1)  # (800, 3): the strips far apart

    def crossing(curves):
        return sum(bool(c[:, 1].max() - c[:, 1].min() > 1e-7) for c in curves)

    plain = reference_curves(z, ReferenceConfig(curves=60), torch.Generator().manual_seed(1))
    assert crossing(plain) > 10  # the fold is taken for motion through the data
    cfg = ReferenceConfig(curves=60, max_observation_edge=3.0)
    folded = reference_curves(z, cfg, torch.Generator().manual_seed(1), x)
    assert len(folded) == 60 and crossing(folded) == 0
    with pytest.raises(ValueError, match="needs the training observations"):
        reference_curves(z, cfg, torch.Generator().manual_seed(1))


def test_geodesic_references_are_the_solvers_curves_between_the_graph_paths_ends():
    """f(z) = A z: geodesics are straight lines, so with ``curve: geodesic`` (the real solver
    between each graph path's ends) every reference curve is its chord, with the path's number
    of points, and its stretch profile is the closed form ‖A u‖ of the chord's direction u at
    every point — the threshold's maxima are those values over their median — where the graph
    paths between the same ends zigzag through the data. Without a solver it is refused."""
    z = _two_clusters(400, 6)
    cfg = ReferenceConfig(curves=40, curve="geodesic")
    paths = reference_curves(z, cfg, torch.Generator().manual_seed(2))

    def solve(z0, z1):
        return geodesic(linear, z0, z1, method="discrete", n_points=16).points

    dec = calibrate("stretch", linear, z, 1.0, cfg, seed=2, solve=solve)
    t = dec.thresholds["stretch"]
    chords = torch.stack([p[-1] - p[0] for p in paths])  # (n, d)
    closed = (chords @ A.T).norm(dim=-1) / chords.norm(dim=-1)  # ‖A u‖ per reference curve
    torch.testing.assert_close(torch.tensor(t.maxima, dtype=torch.float64) * t.scale, closed,
                               atol=1e-6, rtol=0)
    lengths = torch.tensor(t.lengths, dtype=torch.float64)
    torch.testing.assert_close(lengths, chords.norm(dim=-1), atol=1e-6, rtol=0)  # straight
    graph = calibrate("stretch", linear, z, 1.0, ReferenceConfig(curves=40), seed=2)
    bent = torch.tensor(graph.thresholds["stretch"].lengths) > chords.norm(dim=-1) * 1.01
    assert int(bent.sum()) > 20  # the same ends: the graph paths zigzag through the data
    with pytest.raises(ValueError, match="needs the decisions' geodesic solver"):
        calibrate("stretch", linear, z, 1.0, cfg, seed=2)


@pytest.mark.parametrize("false_alarm", [0.05, 0.2])
def test_the_conformal_threshold_flags_its_share_of_exchangeable_curves(false_alarm):
    """Reference and test curves drawn alike: straight unit segments in uniform random
    directions under f(z) = A z, whose max stretch ‖A v‖ is a continuous statistic. Over 300
    calibrations of n = 59 curves, each judging 40 fresh curves, the share flagged is within
    3.5 standard deviations of its exact value 1 − k / (n + 1) ≤ a, k = ⌈(n + 1)(1 − a)⌉ (the
    threshold's own Beta(n + 1 − k, k) spread included)."""
    g = torch.Generator().manual_seed(0)
    rule, n, m, trials = RULES["stretch"](), 59, 40, 300

    def curves(count: int) -> list[Along]:  # J = A at every point of a linear map
        angle = torch.rand(count, generator=g, dtype=torch.float64) * 2 * math.pi
        return [Along(p := _line((math.cos(t), math.sin(t)), 5), linear(p), A.expand(5, 3, 2))
                for t in angle.tolist()]

    flagged = 0
    for _ in range(trials):
        t = rule.threshold(1.0, curves(n), false_alarm)
        flagged += sum(rule.statistic(a, t) > t.value for a in curves(m))
    k = math.ceil((n + 1) * (1 - false_alarm))
    p = 1 - k / (n + 1)
    assert p <= false_alarm + 1e-12
    var_p = p * (1 - p) / (n + 2)  # Beta(n + 1 − k, k)
    sd = math.sqrt((p * (1 - p) / m + var_p * (1 - 1 / m)) / trials)
    assert abs(flagged / (m * trials) - p) < 3.5 * sd, (flagged / (m * trials), p, sd)


def test_conformal_threshold_order_statistic_and_too_few_curves():
    x = torch.arange(1, 20, dtype=torch.float64)  # n = 19: k = ⌈20 · 0.95⌉ = 19
    assert conformal_threshold(x, 0.05) == 19.0
    assert conformal_threshold(x, 0.5) == 10.0
    with pytest.raises(ValueError, match="at least 19 reference curves"):
        conformal_threshold(x[:18], 0.05)


def test_mf_rule_is_the_geodesics_own_max_mf_over_tau():
    """The paper's rule reads the MF the geodesic reports: the same dense samples, the same
    value, bit for bit."""
    f, z = _mlp(4), _two_clusters(300, 5)
    g = geodesic(f, z[0], z[-1], method="discrete", n_points=16)
    dec = calibrate("mf", f, z, tau=0.37, cfg=ReferenceConfig(curves=20), seed=0)
    ratio = dec.ratios(along(f, resample(g.points, GeodesicOptions().mf_points)))["mf"]
    assert ratio == g.max_mf / 0.37
    assert dec.rule == "mf"  # every built-in rule that reads f alone (an MLP has no encoder)
    assert set(dec.ratios(along(f, g.points))) == set(BUILTIN) - {"roundtrip", "nearest_data"}


class Doubled(Rule):
    """A user's rule: twice the stretch."""

    class Params(Rule.Params):
        factor: float = 2.0
        """Multiplier."""

    def profile(self, a):
        return self.params.factor * RULES["stretch"]().profile(a)


def test_rules_resolve_by_name_by_import_and_refuse_bad_entries(monkeypatch):
    monkeypatch.setitem(sys.modules, "my_rules", sys.modules[__name__])
    assert get_rule("stretch").name == "stretch"
    mine = get_rule({"name": "my_rules:Doubled", "factor": 3.0})
    assert mine.params.factor == 3.0 and mine.name == "my_rules:Doubled"
    for spec, message in [("nope", "unknown rule 'nope'"),
                          ({"name": "stretch", "alpha": 1}, "stretch"),
                          ("my_rules:linear", "not a geoal.decision.Rule subclass")]:
        with pytest.raises(ConfigError, match=message):
            get_rule(spec)
