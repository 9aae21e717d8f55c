"""Strategies on a model whose MF, σ and bound are known in closed form."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import torch

from geoal.acquisition import STRATEGIES, Strategy, get_strategy, register, score_all
from geoal.config import ConfigError


class Analytic:
    """x = z (identity encoder), μ(z) = A z, σ_d(z) = exp(w_d·z + b_d), bound(x) = −‖x‖².

    G(z) = AᵀA + Wᵀ diag(σ(z)²) W, so MF(z) = sqrt(det G(z)) in closed form.
    """

    def __init__(self, a: torch.Tensor, w: torch.Tensor, b: torch.Tensor):
        self.a, self.w, self.b = a.double(), w.double(), b.double()  # (D, 2), (D, 2), (D,)

    def encoder_means(self, x):
        return x.double()

    def decoder_mean(self, z):
        return z @ self.a.T

    def decoder_std(self, z):
        return torch.exp(z @ self.w.T + self.b)

    def embedding(self, z):
        return torch.cat([self.decoder_mean(z), self.decoder_std(z)], -1)

    def bound(self, x, k, generator=None):
        return -x.double().pow(2).sum(-1)

    def mf(self, z: np.ndarray) -> np.ndarray:
        a, w, b = self.a.numpy(), self.w.numpy(), self.b.numpy()
        out = []
        for zi in z:
            s2 = np.exp(2 * (w @ zi + b))
            out.append(math.sqrt(np.linalg.det(a.T @ a + w.T @ np.diag(s2) @ w)))
        return np.array(out)


@pytest.fixture
def model():
    a = torch.tensor([[1.0, 0.3], [0.0, 0.8], [0.5, -0.2]])
    w = torch.tensor([[0.9, 0.0], [0.4, 0.2], [0.0, 0.0]])
    return Analytic(a, w, torch.tensor([-1.0, -0.5, -2.0]))


@pytest.fixture
def pool():
    return torch.rand(500, 2, generator=torch.Generator().manual_seed(3)) * 4 - 2  # (500, 2)


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_mf_scores_equal_the_closed_form_and_rank_by_it(model, pool):
    mf = get_strategy("mf")
    scores = score_all(mf, model, pool, gen())
    np.testing.assert_allclose(scores.numpy(), model.mf(pool.numpy()), rtol=1e-9)
    idx, top = mf.select(model, pool, 10, gen())
    assert idx.tolist() == np.argsort(-model.mf(pool.numpy()), kind="stable")[:10].tolist()
    assert torch.all(top[:-1] >= top[1:])


def test_mf_with_constant_sigma_is_det_a_everywhere():
    a = torch.tensor([[2.0, 1.0], [0.0, 3.0]])
    flat = Analytic(a, torch.zeros(2, 2), torch.full((2,), -1.0))
    z = torch.randn(50, 2, generator=gen(1))
    scores = score_all(get_strategy("mf"), flat, z, gen())
    np.testing.assert_allclose(scores.numpy(), 6.0, rtol=1e-10)  # J_σ = 0: G = AᵀA, MF = |det A|


def test_max_entropy_is_the_gaussian_entropy(model, pool):
    scores = score_all(get_strategy("max_entropy"), model, pool, gen()).numpy()
    z = pool.double().numpy()
    log_sigma = z @ model.w.numpy().T + model.b.numpy()  # (N, D)
    expected = (log_sigma + 0.5 * math.log(2 * math.pi * math.e)).sum(1)
    np.testing.assert_allclose(scores, expected, rtol=1e-10)
    idx, _ = get_strategy("max_entropy").select(model, pool, 5, gen())
    assert set(idx.tolist()) == set(np.argsort(-expected)[:5].tolist())


def test_entropy_and_mf_disagree_where_the_mean_changes_but_sigma_does_not():
    """The paper's case: σ flat, μ steep in one region → MF ranks it first, entropy does not."""
    a = torch.tensor([[5.0, 0.0], [0.0, 5.0]])

    class Steep(Analytic):
        def decoder_mean(self, z):  # steep only near z1 = 0 (a transition between clusters)
            return torch.stack([10 * torch.tanh(5 * z[:, 0]), z[:, 1]], -1)

    m = Steep(a, torch.tensor([[0.0, 0.3], [0.0, 0.3]]), torch.zeros(2))
    x = torch.tensor([[0.0, 0.0], [1.5, 0.5], [-1.5, 0.5]])
    mf = score_all(get_strategy("mf"), m, x, gen())
    ent = score_all(get_strategy("max_entropy"), m, x, gen())
    assert mf.argmax() == 0 and ent.argmax() != 0


def test_max_loss_takes_the_lowest_bound(model, pool):
    idx, scores = get_strategy("max_loss").select(model, pool, 7, gen())
    norms = pool.double().pow(2).sum(-1)
    assert set(idx.tolist()) == set(torch.argsort(norms, descending=True)[:7].tolist())
    np.testing.assert_allclose(scores.numpy(), norms[idx].double().numpy(), rtol=1e-12)


def test_random_is_reproducible_distinct_and_uniform(model, pool):
    rnd = get_strategy("random")
    a, _ = rnd.select(model, pool, 20, gen(5))
    b, _ = rnd.select(model, pool, 20, gen(5))
    c, _ = rnd.select(model, pool, 20, gen(6))
    assert a.tolist() == b.tolist() and a.tolist() != c.tolist()
    assert len(set(a.tolist())) == 20
    counts = np.zeros(len(pool))
    for s in range(400):
        counts[rnd.select(model, pool, 25, gen(100 + s))[0].numpy()] += 1
    expected = 400 * 25 / len(pool)  # 20 per point
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < len(pool) + 5 * math.sqrt(2 * len(pool))  # df = 499: mean 499, sd ≈ 32


def test_mf_diverse_spreads_picks_that_mf_clusters(model):
    hot = torch.tensor([2.5, 2.5]) + 0.02 * torch.randn(60, 2, generator=gen(2))  # high-MF blob
    rest = torch.rand(300, 2, generator=gen(4)) * 4 - 2
    x = torch.cat([hot, rest])
    k = 8
    plain, _ = get_strategy("mf").select(model, x, k, gen())
    thin, thin_scores = get_strategy({"name": "mf_diverse", "radius": 0.15, "candidates": 10}
                                     ).select(model, x, k, gen())
    radius = 0.15 * float(x.var(0, unbiased=False).sum().sqrt())
    assert (plain < 60).all()  # plain MF: every pick in the blob
    d = torch.cdist(x[thin], x[thin])
    assert d[~torch.eye(k, dtype=bool)].min() >= radius
    assert thin[0] == plain[0]  # the best point is always taken
    order = torch.argsort(score_all(get_strategy("mf"), model, x, gen()), descending=True)
    assert set(thin.tolist()) <= set(order[: 10 * k].tolist())
    assert len(set(thin.tolist())) == k and torch.all(thin_scores > 0)


def test_mf_loss_interleaves_the_mf_and_loss_rankings_exactly(model, pool):
    # closed forms: MF from model.mf, the loss −bound = ‖x‖²; one pick from each in turn
    by_mf = np.argsort(-model.mf(pool.numpy()), kind="stable").tolist()
    by_loss = np.argsort(-pool.double().pow(2).sum(-1).numpy(), kind="stable").tolist()
    expected: list[int] = []
    heads = [0, 0]
    while len(expected) < 9:
        for m, order in enumerate((by_mf, by_loss)):
            while order[heads[m]] in expected:
                heads[m] += 1
            if len(expected) < 9:
                expected.append(order[heads[m]])
    fused = get_strategy("mf_loss")
    idx, scores = fused.select(model, pool, 9, gen())
    assert idx.tolist() == expected
    assert set(idx.tolist()) & set(by_mf[:5]) and set(idx.tolist()) & set(by_loss[:4])
    top = score_all(fused, model, pool, gen())  # a member's best point ranks 1
    assert top[by_mf[0]] == 1.0 and top[by_loss[0]] == 1.0 and torch.all(scores > 0.98)
    with pytest.raises(ConfigError, match="unknown strategy 'nope'"):
        get_strategy({"name": "mf_loss", "members": ["mf", "nope"]})


def test_mf_kcentre_spreads_over_the_high_mf_set_without_leaving_it(model):
    # two high-MF blobs, one of 12 points at the top, one of 20 just below: plain MF takes
    # every pick from the first; k-centre over the top 3k takes both, and nothing outside them
    hot = torch.tensor([3.0, 0.0]) + 0.02 * torch.randn(12, 2, generator=gen(2))
    warm = torch.tensor([2.8, 2.0]) + 0.02 * torch.randn(20, 2, generator=gen(3))
    rest = torch.rand(300, 2, generator=gen(4)) * 4 - 2
    x = torch.cat([hot, warm, rest])
    k = 8
    order = torch.argsort(score_all(get_strategy("mf"), model, x, gen()), descending=True,
                          stable=True)
    assert set(order[:k].tolist()) <= set(range(12)) and set(order[:3 * k].tolist()) <= set(range(32))
    plain, _ = get_strategy("mf").select(model, x, k, gen())
    spread, scores = get_strategy({"name": "mf_kcentre", "candidates": 3}).select(model, x, k, gen())
    assert spread[0] == plain[0]  # the highest MF first
    assert set(spread.tolist()) <= set(order[: 3 * k].tolist())  # never below the candidates
    assert (spread >= 12).any() and (spread < 12).any()  # both blobs
    d = torch.cdist(x[spread], x[spread])[~torch.eye(k, dtype=bool)].min()
    assert d > torch.cdist(x[plain], x[plain])[~torch.eye(k, dtype=bool)].min()
    same, _ = get_strategy({"name": "mf_kcentre", "candidates": 1}).select(model, x, k, gen())
    assert set(same.tolist()) == set(plain.tolist()) and len(set(spread.tolist())) == k
    np.testing.assert_allclose(scores.numpy(), model.mf(x[spread].numpy()), rtol=1e-9)


def test_registry_names_and_user_strategies(tmp_path, monkeypatch, model, pool):
    assert {"mf", "max_entropy", "random", "max_loss", "mf_diverse"} <= set(STRATEGIES)
    with pytest.raises(ConfigError, match="unknown strategy 'nope'; known: max_entropy"):
        get_strategy("nope")
    (tmp_path / "my_strategies.py").write_text(
        "from geoal.acquisition import Strategy\n"
        "class FirstCoordinate(Strategy):\n"
        "    def score(self, model, x, generator):\n"
        "        return x[:, 0].double()\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    mine = get_strategy("my_strategies:FirstCoordinate")
    idx, _ = mine.select(model, pool, 3, gen())
    assert idx.tolist() == torch.argsort(pool[:, 0], descending=True)[:3].tolist()
    assert mine.name == "my_strategies:FirstCoordinate"
    with pytest.raises(ConfigError, match="cannot import"):
        get_strategy("my_strategies:Missing")
    sys.modules.pop("my_strategies", None)

    @register("test-only-first")
    class First(Strategy):
        def score(self, model, x, generator):
            return -torch.arange(len(x), dtype=torch.float64)

    try:
        assert get_strategy("test-only-first").select(model, pool, 2, gen())[0].tolist() == [0, 1]
    finally:
        STRATEGIES.pop("test-only-first")


def test_a_strategy_takes_its_own_typed_parameters(tmp_path, monkeypatch, model, pool):
    """Parameters given beside the name reach the strategy's Params; a wrong one is one line
    naming the strategy and the field, and a strategy without parameters refuses any."""
    (tmp_path / "my_params.py").write_text(
        "from geoal.acquisition import Strategy\n"
        "from geoal.config import Strict\n"
        "class Coordinate(Strategy):\n"
        "    class Params(Strict):\n"
        "        column: int = 0\n"
        "    def score(self, model, x, generator):\n"
        "        return x[:, self.params.column].double()\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        second = get_strategy({"name": "my_params:Coordinate", "column": 1})
        idx, _ = second.select(model, pool, 3, gen())
        assert idx.tolist() == torch.argsort(pool[:, 1], descending=True)[:3].tolist()
        assert get_strategy("my_params:Coordinate").params.column == 0  # the default
        with pytest.raises(ConfigError, match=r"my_params:Coordinate: colum: Extra inputs"):
            get_strategy({"name": "my_params:Coordinate", "colum": 1})
    finally:
        sys.modules.pop("my_params", None)
    assert get_strategy({"name": "mf_diverse", "radius": 0.3}).params.radius == 0.3
    assert get_strategy({"name": "max_loss", "samples": 7}).params.samples == 7
    with pytest.raises(ConfigError) as info:
        get_strategy({"name": "mf_diverse", "radius": -1.0})
    assert str(info.value) == ("acquisition.strategies: mf_diverse: radius: Input should be "
                               "greater than or equal to 0 (got -1.0)")
    with pytest.raises(ConfigError, match="mf: radius: Extra inputs are not permitted"):
        get_strategy({"name": "mf", "radius": 0.1})


def test_strategy_parameters_from_yaml_are_checked_before_a_run(tmp_path):
    from geoal.config_loader import load_config
    from geoal.experiments import experiment

    path = tmp_path / "c.yaml"
    path.write_text("name: x\nacquisition:\n  strategies: [mf, {name: mf_diverse, candidates: 0}]\n")
    cfg = load_config(path)
    assert cfg.acquisition.strategy_names == ("mf", "mf_diverse")
    with pytest.raises(ConfigError, match="mf_diverse: candidates: Input should be greater than 0"):
        experiment(cfg).check()
