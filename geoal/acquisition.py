"""Acquisition: the threshold τ on the magnification factor and the pool-based strategies
(paper Section methods-active-learning, eqs. acqfct and upal's threshold).

A strategy scores pool points — higher means "acquire first" — through the encoder mean
z = m(x); a round takes the top k. Strategies are looked up by name in `STRATEGIES`; a user adds
one by subclassing `Strategy` and either decorating it with ``@register("name")`` in a module
the run imports, or naming it in the config as ``module:ClassName`` (no change to the flow).
A strategy's own parameters are its nested ``Params`` model, given in the config beside its
name (``{name: mf_diverse, radius: 0.2}``) and validated before the run starts.

The model is duck-typed (anything with ``encoder_means``, ``embedding``, ``decoder_std`` and
``bound``, as `geoal.model.IWAE`), so this module imports torch only.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Annotated

import torch
from pydantic import Field, field_validator

from geoal.config import Strict
from geoal.geometry import log_magnification_factor
from geoal.parametrised import Parametrised, from_spec
from geoal.registry import registrar


def threshold(mf: torch.Tensor, log_space: bool = False) -> float:
    """τ(Ω) = mean(Ω) + sqrt(Var(Ω)), Ω the MF over the training latents (paper's τ).

    Var is the population variance (1/N), as the paper writes it.

    When each fits: MF is heavy-tailed (it multiplies the stretch of both latent directions),
    so a handful of training latents at cluster edges can dominate mean and std, and τ then sits
    far above the bulk. The paper's rule (``log_space=False``) fits when MF over the training
    set is roughly symmetric; with a long right tail (skewness of log MF well below that of MF),
    ``log_space=True`` applies the same rule to log MF and returns exp(mean + std of log MF),
    a geometric-mean threshold that tracks the bulk.

    Args:
        mf: (N,) magnification factors, positive.
        log_space: apply the rule to log MF.

    Returns:
        τ on the MF scale.
    """
    mf = torch.as_tensor(mf, dtype=torch.float64).detach().flatten()
    if mf.numel() == 0 or not torch.isfinite(mf).all() or (mf <= 0).any():
        raise ValueError("threshold needs a non-empty set of finite, positive MF values")
    if log_space:
        v = mf.log()
        return float(torch.exp(v.mean() + v.std(unbiased=False)))
    return float(mf.mean() + mf.std(unbiased=False))


def quantile_threshold(mf: torch.Tensor, q: float) -> float:
    """τ as the q-quantile of the MF over the training latents (linear interpolation).

    Not the paper's rule (`threshold`): a stream decision compares the *maximum* of n MF
    samples along a geodesic with τ, while mean + std describes one sample. The maximum of n
    independent draws from the data's own MF distribution has its median at the 1 − ln 2 / n
    quantile, so q ≈ 1 − 1/n (0.999 for n = 1 024) puts τ where the maximum along a path on
    the data lands; samples along one curve are strongly correlated, so fewer than n are
    independent and such a path stays below it more often than not (see
    `geoal.config.CalibrationConfig.threshold`).

    Args:
        mf: (N,) magnification factors, positive.
        q: the quantile, 0 < q < 1.
    """
    mf = torch.as_tensor(mf, dtype=torch.float64).flatten()
    if mf.numel() == 0 or not torch.isfinite(mf).all() or (mf <= 0).any():
        raise ValueError("quantile_threshold needs a non-empty set of finite, positive MF values")
    return float(torch.quantile(mf, q))


# ----------------------------------------------------------------------------- strategies


class Strategy(Parametrised, ABC):
    """Scores a batch of pool points; `select` takes the top k. Parameters, if any, as a nested
    ``Params`` (`geoal.parametrised.Parametrised`).
    """

    @abstractmethod
    def score(self, model, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """(B, D) pool points → (B,) float64 scores, higher = acquire first."""

    def select(
        self, model, x: torch.Tensor, k: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The k best of ``x`` (N, D): indices into x (k,) and their scores (k,).

        Ties are broken by the lower index (a stable sort), so a selection is reproducible.
        """
        scores = score_all(self, model, x, generator)
        order = torch.argsort(scores, descending=True, stable=True)[:k]
        return order, scores[order]


def score_all(
    strategy: Strategy, model, x: torch.Tensor, generator: torch.Generator, chunk_size: int = 4096
) -> torch.Tensor:
    """Scores of the whole pool, in chunks: (N, D) → (N,) float64."""
    with torch.no_grad():
        parts = [strategy.score(model, part, generator) for part in x.split(chunk_size)]
    return torch.cat(parts).to(torch.float64)


STRATEGIES: dict[str, type[Strategy]] = {}
"""The strategy registry: name → `Strategy` subclass."""


register = registrar(STRATEGIES, "strategy")


@register("mf")
class MagnificationFactor(Strategy):
    """MF(m(x)) = sqrt(det G) of the decoder's embedding (paper eq. acqfct)."""

    def score(self, model, x, generator):
        z = model.encoder_means(x)  # (B, d)
        return log_magnification_factor(model.embedding, z).exp()  # (B,) float64


@register("max_entropy")
class MaxEntropy(Strategy):
    """Differential entropy of p(x|z) at z = m(x): ½ Σ_d log(2πe σ_d²(z))."""

    def score(self, model, x, generator):
        std = model.decoder_std(model.encoder_means(x)).to(torch.float64)  # (B, D)
        return std.log().sum(-1) + 0.5 * std.shape[-1] * math.log(2 * math.pi * math.e)


@register("random")
class Random(Strategy):
    """Uniform at random without replacement (i.i.d. uniform scores from the round's generator)."""

    def score(self, model, x, generator):
        return torch.rand(len(x), generator=generator, dtype=torch.float64)


@register("max_loss")
class MaxLoss(Strategy):
    """The lowest per-point IWAE bound with K = ``samples`` (beyond the paper: what a
    practitioner would try first). Score = −bound."""

    class Params(Strict):
        samples: Annotated[int, Field(gt=0)] = 50
        """Importance samples K of the per-point IWAE bound used as the score."""

    def score(self, model, x, generator):
        return -model.bound(x, self.params.samples, generator=generator).to(torch.float64)


@register("mf_diverse")
class DiverseMagnificationFactor(MagnificationFactor):
    """MF, thinned so that one round's picks do not all land in one spot (beyond the paper).

    Rule (greedy non-maximum suppression in observation space): the candidates are the
    ``candidates × k`` pool points of highest MF; walk them in order of decreasing MF and
    accept a point if its Euclidean distance to every accepted point is at least
    r = ``radius`` × the pool's RMS spread (sqrt of the summed per-dimension variance).
    If fewer than k are accepted, the rest are filled by decreasing MF.
    """

    class Params(Strict):
        candidates: Annotated[int, Field(gt=0)] = 10
        """The candidates are the top ``candidates × k`` pool points by MF."""
        radius: Annotated[float, Field(ge=0)] = 0.1
        """Accepted picks are at least this fraction of the pool's RMS spread apart
        (observation space, Euclidean)."""

    def select(self, model, x, k, generator):
        scores = score_all(self, model, x, generator)
        order = torch.argsort(scores, descending=True, stable=True)
        candidates = order[: self.params.candidates * k]
        radius = self.params.radius * float(x.var(0, unbiased=False).sum().sqrt())
        accepted: list[int] = []
        for i in candidates.tolist():
            if len(accepted) == k:
                break
            if not accepted or bool((x[accepted] - x[i]).norm(dim=-1).min() >= radius):
                accepted.append(i)
        taken = set(accepted)
        accepted += [i for i in order.tolist() if i not in taken][: k - len(accepted)]
        idx = torch.tensor(accepted, dtype=torch.long)
        return idx, scores[idx]


@register("mf_loss")
class RankFusion(Strategy):
    """The rankings of several strategies, interleaved (beyond the paper): a round's picks go
    in turn to each member's best point not picked yet, so each member's region gets its share.

    The default members are the paper's two sources of error in their two strategies: ``mf``
    (model sensitivity — where the mean changes abruptly, the toy's transition) and
    ``max_loss`` (where the data are missing, the toy's arc): each fills its own region and
    leaves the other's alone (docs/reports/toy.md). Scores are ranks, so the members' scales
    never meet. ``score`` is the best member rank as a fraction of the scored set (1 = some
    member's top point); a selection interleaves the members' orders exactly.
    """

    class Params(Strict):
        members: Annotated[tuple[str, ...], Field(min_length=2, strict=False)] = ("mf", "max_loss")
        """The registered strategies whose rankings are interleaved, first member first
        (distinct, none of them a fusion)."""

        @field_validator("members", mode="after")
        @classmethod
        def _distinct(cls, members: tuple[str, ...]) -> tuple[str, ...]:
            if len(set(members)) != len(members):
                raise ValueError("members must be distinct strategies, e.g. [mf, max_loss]")
            if any(STRATEGIES.get(m) is RankFusion for m in members):
                raise ValueError("members cannot be a rank fusion themselves")
            return members

    def __init__(self, params: Strict | None = None):
        super().__init__(params)
        self.members = [get_strategy(name) for name in self.params.members]

    def _orders(self, model, x, generator) -> list[torch.Tensor]:
        """Each member's ranking of ``x`` (N, D): indices, best first (ties: lower index)."""
        return [torch.argsort(score_all(m, model, x, generator), descending=True, stable=True)
                for m in self.members]

    def score(self, model, x, generator):
        n = len(x)
        best = torch.zeros(n, dtype=torch.float64)
        for order in self._orders(model, x, generator):
            rank = torch.empty(n, dtype=torch.float64)
            rank[order] = 1.0 - torch.arange(n, dtype=torch.float64) / n  # (N,) 1 = top
            best = torch.maximum(best, rank)
        return best

    def select(self, model, x, k, generator):
        orders = [o.tolist() for o in self._orders(model, x, generator)]
        taken: list[int] = []
        seen: set[int] = set()
        heads = [0] * len(orders)
        while len(taken) < min(k, len(x)):
            for m, order in enumerate(orders):  # one pick per member in turn
                while heads[m] < len(order) and order[heads[m]] in seen:
                    heads[m] += 1
                if heads[m] < len(order) and len(taken) < k:
                    taken.append(order[heads[m]])
                    seen.add(order[heads[m]])
        idx = torch.tensor(taken, dtype=torch.long)
        return idx, self.score(model, x, generator)[idx]


@register("mf_kcentre")
class KCentreMagnificationFactor(MagnificationFactor):
    """MF, spread along the high-MF set (beyond the paper): the candidates are the
    ``candidates × k`` pool points of highest MF; the first pick is the highest, and each next
    one the candidate farthest (in latent space, z = m(x)) from every pick so far — greedy
    k-centre, ties by MF. Unlike ``mf_diverse`` no pick leaves the candidate set, so the batch
    stays where MF is high and does not pile up in one spot of it."""

    class Params(Strict):
        candidates: Annotated[int, Field(gt=0)] = 3
        """The candidates are the top ``candidates × k`` pool points by MF (1: plain ``mf``)."""

    def select(self, model, x, k, generator):
        scores = score_all(self, model, x, generator)
        order = torch.argsort(scores, descending=True, stable=True)
        cand = order[: self.params.candidates * k]  # (C,) best MF first
        with torch.no_grad():
            z = model.encoder_means(x[cand]).to(torch.float64)  # (C, d)
        picks = [0]
        gap = (z - z[0]).norm(dim=-1)  # (C,) distance to the nearest pick
        for _ in range(1, min(k, len(cand))):
            gap[picks] = -1.0
            nxt = int(torch.argmax(gap))  # the first of equal gaps: the higher MF
            picks.append(nxt)
            gap = torch.minimum(gap, (z - z[nxt]).norm(dim=-1))
        idx = cand[torch.tensor(picks, dtype=torch.long)]
        return idx, scores[idx]


def get_strategy(spec: str | Mapping[str, object]) -> Strategy:
    """A strategy from its config entry (`geoal.parametrised.from_spec`): a registry name or
    ``module:attribute`` (a `Strategy` subclass or instance), alone or as ``{name: ..., <its
    parameters>}``.

    Raises:
        ConfigError: unknown name, an attribute that is not a strategy, or parameters the
            strategy's ``Params`` reject (one line naming the strategy and the field).
    """
    return from_spec(spec, STRATEGIES, Strategy, "acquisition.strategies", "strategy")
