"""Stream decisions: does a curve between two anchors leave what the model has seen?

A rule reads a curve through the decoder's embedding f = [μ, σ] (`Along`: the curve densely
resampled, f and its Jacobian there), takes the maximum of a profile along it, and compares
that with a threshold set under the round's model (`Rule.threshold`). ratio = statistic /
threshold; a ratio above 1 asks for a demonstration.

Rules are looked up by name in `RULES` (a user's as ``module:ClassName``, `get_rule`):

* ``mf`` — the paper's rule (Section methods-threshold, eq. acqfct on the curve): max MF along
  the curve against τ of `geoal.fit.Fit`, set pointwise over the training latents by
  `geoal.config.CalibrationConfig`. MF = sqrt(det G) is a density in latent coordinates:
  a retrained model that spreads its latents by s scales it by s⁻² (in 2-D), and an area
  measure stays moderate where the decoder stretches one direction only (a cross-fade).
* ``stretch`` — geoal's: the largest speed under G per unit of latent speed along the curve,
  ‖J(c) ċ‖ / ‖ċ‖ (the integrand of the curve length, paper eq. length_final), which sees a
  one-directional stretch.
* ``mean_stretch`` — geoal's: the same for the decoded mean alone, ‖J_μ(c) ċ‖ / ‖ċ‖ (the
  decoded step per unit of latent length), blind to σ's variation between the RBF centres.
* ``lambda_max`` — geoal's: sqrt of G's largest eigenvalue, the stretch in the worst direction
  at each point, whether or not the curve goes that way.
* ``roundtrip`` — geoal's: how far a decoded point moves when it is encoded and decoded again,
  ‖μ(c) − μ(m(μ(c)))‖ (RMS per observation dimension, m the encoder mean). A decoder that
  cross-fades between two observations across a gap decodes blends no observation looks like;
  the encoder sends a blend to one side, and its decoding is that side's, not the blend. It
  reads the observation space only, so no reparametrisation of the latent moves it.
* ``nearest_data`` — geoal's: how much farther a decoded point lies from the nearest training
  observation than the model's own reconstruction of that observation, ‖μ(c) − x_n‖ /
  ‖μ(m(x_n)) − x_n‖ (`Observed`). A cross-fade's blend is far from every observation, while a
  point on the data's manifold is about as near its neighbour as the model reconstructs it,
  wherever the model reconstructs well or badly. Observation space only, like ``roundtrip``,
  with the data in place of an encoder applied to decoded points.

geoal's rules are calibrated per curve (a deviation from the paper's pointwise τ):
the profile is divided by its median over in-distribution reference curves of the same model
(`reference_curves`, or the decisions' own geodesics between their ends:
`geodesic_references`), so a global rescale of the latent cancels, and the threshold is the
conformal order statistic of the reference curves' maxima (`conformal_threshold`), so that
``stream.reference.false_alarm`` is the false-alarm rate per decision, not per point.

Imports torch, scipy and the geometry only.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from geoal.config import ReferenceConfig
from geoal.geometry import half_logdet_of_jacobian, resample, value_and_jacobian
from geoal.geometry.metric import METRIC_EPS, Map
from geoal.parametrised import Parametrised, from_spec
from geoal.registry import registrar


@dataclass(frozen=True)
class Along:
    """A curve's points and the embedding there."""

    points: torch.Tensor
    """(M, d) points along the curve, in order."""
    y: torch.Tensor
    """(M, D) f at the points: [μ, σ] for a `geoal.model.Embedding`."""
    J: torch.Tensor
    """(M, D, d) Jacobian of f at the points."""
    back: torch.Tensor | None = None
    """(M, D_μ) the decoded points encoded and decoded again, μ(m(μ(c))), where f has an
    encoder (`geoal.model.Embedding.reencoded`); None otherwise."""
    near: torch.Tensor | None = None
    """(M,) float64 each decoded point's distance to its nearest training observation over
    that observation's reconstruction error (`Observed.nearest`), where the training data
    were given; None otherwise."""

    def part(self, i: int, j: int) -> Along:
        """Points i…j − 1 of the curve, with what was computed there."""
        return Along(self.points[i:j], self.y[i:j], self.J[i:j],
                     None if self.back is None else self.back[i:j],
                     None if self.near is None else self.near[i:j])

    def length(self) -> float:
        """Latent (Euclidean) length of the polyline through the points."""
        return float((self.points[1:] - self.points[:-1]).norm(dim=-1).sum())

    def tangents(self) -> torch.Tensor:
        """(M, d) unit tangents, float64: central differences, one-sided at the ends."""
        p = self.points.double()
        if len(p) < 2:
            return torch.zeros_like(p)
        d = torch.cat([p[1:2] - p[:1], p[2:] - p[:-2], p[-1:] - p[-2:-1]])  # (M, d)
        return d / d.norm(dim=-1, keepdim=True).clamp(min=1e-300)


def along(f: Map, points: torch.Tensor, chunk: int = 2048, data: Observed | None = None) -> Along:
    """f and its Jacobian at ``points`` (M, d), in chunks (`geoal.geometry.value_and_jacobian`),
    the round trip through f's encoder where it has one (``f.reencoded``), and the decoded
    points' nearest training observations where ``data`` is given."""
    with torch.no_grad():
        parts = [value_and_jacobian(f, part) for part in points.split(chunk)]
        y = torch.cat([y for y, _ in parts])
        reencoded = getattr(f, "reencoded", None)
        back = None if reencoded is None else torch.cat([reencoded(p) for p in y.split(chunk)])
        near = None if data is None else data.nearest(y[:, : data.observations.shape[1]])
    return Along(points, y, torch.cat([J for _, J in parts]), back, near)


ERROR_FLOOR = 1e-6
"""ζ of `Observed`: reconstruction errors are floored at this fraction of the observations'
mean norm, so that a model that reconstructs its data exactly has a finite unit."""


@dataclass(frozen=True)
class Observed:
    """The data a round's model trained on, for `NearestData`: the observations and how well
    the model reconstructs each of them."""

    observations: torch.Tensor
    """(N, D) the training observations, float32."""
    errors: torch.Tensor
    """(N,) float64 ‖μ(m(x_n)) − x_n‖, the decoder mean at x_n's encoder mean, floored at
    `ERROR_FLOOR` × mean ‖x_n‖ (a floor ζ, a deviation named here)."""

    @classmethod
    def of(cls, f: Map, latents: torch.Tensor, observations: torch.Tensor,
           chunk: int = 4096) -> Observed:
        """The data ``observations`` (N, D) with their encoder means ``latents`` (N, d) under
        f = [μ, σ] (or f = μ: the first D outputs of f are the decoded mean)."""
        x = observations.float()
        with torch.no_grad():
            recon = torch.cat([f(z)[:, : x.shape[1]] for z in latents.split(chunk)])  # (N, D)
        errors = (recon.double() - x.double()).norm(dim=-1)
        floor = ERROR_FLOOR * float(x.double().norm(dim=-1).mean())
        return cls(x, errors.clamp(min=max(floor, 1e-300)))

    def nearest(self, mean: torch.Tensor, chunk: int = 512) -> torch.Tensor:
        """(M,) float64 ‖μ_m − x_n‖ / errors_n for each decoded mean μ_m (M, D), x_n the
        observation nearest to it (found in float32, the distance taken in float64)."""
        x, xx = self.observations, self.observations.pow(2).sum(-1)  # (N, D), (N,)
        out = []
        for m in mean.float().split(chunk):
            n = ((m * m).sum(-1, keepdim=True) - 2 * m @ x.T + xx).argmin(-1)  # (B,)
            out.append((m.double() - x[n].double()).norm(dim=-1) / self.errors[n])
        return torch.cat(out) if out else torch.zeros(0, dtype=torch.float64)


def conformal_threshold(maxima: torch.Tensor, false_alarm: float) -> float:
    """The ⌈(n + 1)(1 − a)⌉-th smallest of n reference maxima: a new curve exchangeable with
    them exceeds it with probability at most ``false_alarm`` = a (split conformal; Bates et
    al., Ann. Stat. 2023).

    Raises:
        ValueError: fewer than 1 / a − 1 maxima (the order statistic would not exist).
    """
    n = len(maxima)
    k = math.ceil((n + 1) * (1 - false_alarm))
    if k > n:
        raise ValueError(f"a conformal threshold at false-alarm rate {false_alarm} needs at least "
                         f"{math.ceil(1 / false_alarm - 1)} reference curves, got {n}")
    return float(torch.sort(maxima.double()).values[k - 1])


def reference_curves(latents: torch.Tensor, cfg: ReferenceConfig, generator: torch.Generator,
                     observations: torch.Tensor | None = None) -> list[torch.Tensor]:
    """``cfg.curves`` in-distribution curves through the training latents (N, d): shortest
    paths of the k-NN graph between random pairs of nodes it connects, each resampled every
    ``cfg.spacing`` median k-NN edges. Edges longer than ``cfg.max_edge`` median edges are
    dropped, so that a path does not cross a gap in the data; with
    ``cfg.max_observation_edge``, so are edges between observations (N, D) — the training data
    the latents encode, in the same order — farther apart than that many median edges in
    observation space. Each curve is (P_i, d).

    Raises:
        ValueError: no two latents are connected, or ``cfg.max_observation_edge`` without
            ``observations``.
    """
    if cfg.max_observation_edge is not None and observations is None:
        raise ValueError("reference_curves: stream.reference.max_observation_edge needs the "
                         "training observations")
    pick = torch.randperm(len(latents), generator=generator)[: cfg.nodes]
    z = latents[pick].double()  # (n, d)
    k = min(cfg.knn, len(z) - 1)
    dist, nbr = torch.cdist(z, z).fill_diagonal_(math.inf).topk(k, largest=False)  # (n, k)
    positive = dist[dist > 0]  # repeated latents (a demonstration's rest frames) are at distance 0
    if not len(positive):
        raise ValueError("reference_curves: every sampled training latent is the same point")
    median = float(positive.median())
    keep = (dist <= cfg.max_edge * median).flatten()
    if cfg.max_observation_edge is not None:  # geoal's: paths follow the data in both spaces
        x = observations[pick].double()  # (n, D)
        step = (x.unsqueeze(1) - x[nbr]).norm(dim=-1)  # (n, k) each edge in observation space
        if not (step > 0).any():
            raise ValueError("reference_curves: every sampled training observation is the same")
        keep &= (step <= cfg.max_observation_edge * float(step[step > 0].median())).flatten()
    src = torch.arange(len(z)).repeat_interleave(k)[keep].numpy()
    dst, w = nbr.flatten()[keep].numpy(), dist.flatten()[keep].numpy()
    graph = coo_matrix((w, (src, dst)), shape=(len(z), len(z))).tocsr()
    graph = graph.maximum(graph.T)  # undirected
    _, label = connected_components(graph, directed=False)
    sizes = np.bincount(label)
    if sizes.max() < 2:
        raise ValueError("reference_curves: no two training latents are neighbours")
    weights = torch.as_tensor(sizes[label] - 1, dtype=torch.float64)  # a node in a bigger part
    sources = torch.multinomial(weights, cfg.curves, replacement=True, generator=generator)
    curves = []
    _, pred = dijkstra(graph, directed=False, indices=sources.numpy(), return_predecessors=True)
    for row, s in enumerate(sources.tolist()):
        same = np.flatnonzero((label == label[s]) & (np.arange(len(z)) != s))
        t = int(same[torch.randint(len(same), (1,), generator=generator)])
        path = [t]
        while path[-1] != s:
            path.append(int(pred[row, path[-1]]))
        poly = z[path[::-1]]  # (L, d)
        length = float((poly[1:] - poly[:-1]).norm(dim=-1).sum())
        n = max(2, math.ceil(length / (cfg.spacing * median)) + 1)
        curves.append(resample(poly, n).to(latents.dtype))
    return curves


Solver = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""The curve a decision takes between two latents: (d,), (d,) → (T, d), its ends included."""


def geodesic_references(paths: Sequence[torch.Tensor], solve: Solver) -> list[torch.Tensor]:
    """Each reference path (P_i, d) replaced by ``solve``'s curve between its two ends,
    resampled to P_i points equally spaced in latent arc length (`ReferenceConfig.curve`)."""
    return [resample(solve(p[0], p[-1]).to(p.dtype), len(p)) for p in paths]


@dataclass(frozen=True)
class Threshold:
    """What a rule compares a curve with under one model."""

    fixed: float | None = None
    """A threshold that does not depend on the curve: the paper's τ, for ``mf``."""
    scale: float = 1.0
    """The profile's unit: its median over the reference curves (1 for ``mf``)."""
    maxima: tuple[float, ...] = ()
    """The reference curves' maxima, in units of ``scale`` (empty for ``mf``)."""
    lengths: tuple[float, ...] = ()
    """The reference curves' latent lengths, in the order of ``maxima``."""
    false_alarm: float = 0.05
    """The false-alarm rate the conformal threshold is set at."""

    @property
    def value(self) -> float:
        """The threshold over all reference curves (``fixed`` for ``mf``)."""
        return self.at(0.0)

    def at(self, length: float) -> float:
        """The threshold for a curve of latent length ``length``: the conformal order statistic
        of the reference curves at least as long (the maximum of a longer curve is larger),
        or of the 2 / false_alarm longest when fewer are (``value`` for ``mf``)."""
        if self.fixed is not None:
            return self.fixed
        lengths, maxima = torch.tensor(self.lengths), torch.tensor(self.maxima)
        longer = maxima[lengths >= length]
        least = math.ceil(2 / self.false_alarm)
        if len(longer) < least:
            longer = maxima[torch.argsort(lengths, descending=True, stable=True)[:least]]
        return conformal_threshold(longer, self.false_alarm)


class Rule(Parametrised, ABC):
    """A decision rule: a profile along a curve, its maximum, a threshold. Parameters, if any,
    as a nested ``Params`` (`geoal.parametrised.Parametrised`), ``{name: my_rule, ...}``.
    """

    curve_calibrated: bool = True
    """The threshold comes from reference curves (`threshold`); False: from τ."""
    needs_encoder: bool = False
    """The profile reads `Along.back`: the map must have an encoder (``f.reencoded``)."""
    needs_data: bool = False
    """The profile reads `Along.near`: the rules must be calibrated with the training data."""

    @abstractmethod
    def profile(self, a: Along) -> torch.Tensor:
        """The statistic at each point of the curve: (M,) float64, in f's units."""

    def statistic(self, a: Along, t: Threshold) -> float:
        """The curve's maximum profile in the threshold's units."""
        return float(self.profile(a).max()) / t.scale

    def ratio(self, a: Along, t: Threshold) -> float:
        """statistic / threshold for the curve (its length's threshold, `Threshold.at`)."""
        return self.statistic(a, t) / t.at(a.length())

    def threshold(self, tau: float, reference: Sequence[Along], false_alarm: float) -> Threshold:
        """The threshold under one model: the profile's median over ``reference`` as its unit,
        the conformal order statistic of the reference curves' maxima as its value (geoal's
        curve-level calibration, in place of the paper's pointwise τ)."""
        profiles = [self.profile(a) for a in reference]
        scale = float(torch.cat(profiles).median())
        maxima = torch.stack([p.max() for p in profiles]) / scale
        return Threshold(None, scale, tuple(maxima.tolist()), tuple(a.length() for a in reference),
                         false_alarm)


RULES: dict[str, type[Rule]] = {}
"""The rule registry: name → `Rule` subclass."""

BUILTIN = ("mf", "stretch", "mean_stretch", "lambda_max", "uncertainty", "roundtrip",
           "nearest_data")
"""The rules whose statistics every round records, whichever rule decides."""


register = registrar(RULES, "decision rule")


@register("mf")
class MagnificationFactor(Rule):
    """The paper's rule: max MF = sqrt(det(G + εI)) along the curve > τ (eq. acqfct; the floor
    ε of `geoal.geometry.metric.half_logdet`, as the geodesic's own MF samples)."""

    curve_calibrated = False

    def profile(self, a):
        return torch.exp(half_logdet_of_jacobian(a.J, eps=METRIC_EPS))

    def threshold(self, tau, reference, false_alarm):
        return Threshold(fixed=tau)


@register("stretch")
class Stretch(Rule):
    """‖J(c) ċ‖ / ‖ċ‖ along the curve: its speed under G per unit of latent speed, the
    integrand of the curve's length (paper eq. length_final) per unit of latent length."""

    def profile(self, a):
        return _speed(a.J, a)


def _speed(J: torch.Tensor, a: Along) -> torch.Tensor:
    """‖J(c) ċ‖ / ‖ċ‖ at the curve's points for a Jacobian J (M, D, d) there: (M,) float64."""
    return (J.double() @ a.tangents().unsqueeze(-1)).squeeze(-1).norm(dim=-1)


@register("mean_stretch")
class MeanStretch(Rule):
    """‖J_μ(c) ċ‖ / ‖ċ‖ along the curve: the decoded mean's speed per unit of latent speed (the
    J_μ term of paper eq. length_final's integrand), ``stretch`` with the σ half of G left out
    (for an embedding [μ, σ]). Where the decoder
    cross-fades across a short stretch of latent the mean moves fast there; along the data σ
    varies between the RBF centres, which ``stretch`` counts and this does not. Measured on the
    pendulum's saved decisions (docs/reports/decisions.md): as many misses as ``stretch`` and
    three times its false alarms, so no config decides with it."""

    def profile(self, a):
        return _speed(a.J[:, : a.J.shape[1] // 2], a)  # (M, D_μ, d): the μ half of [J_μ; J_σ]


@register("lambda_max")
class LargestStretch(Rule):
    """sqrt(λ_max(G)) at each point, G = J_μᵀJ_μ + J_σᵀJ_σ (paper Section methods-geodesic):
    the stretch of f in its most stretched direction."""

    def profile(self, a):
        J = a.J.double()
        return torch.linalg.eigvalsh(J.transpose(1, 2) @ J)[..., -1].clamp(min=0).sqrt()


@register("uncertainty")
class Uncertainty(Rule):
    """The decoder's RMS standard deviation sqrt(mean_d σ_d(c)²) at each point, for an
    embedding [μ, σ]: the data uncertainty alone, a function of the point and not of the
    latent's coordinates."""

    def profile(self, a):
        std = a.y[:, a.y.shape[1] // 2:].double()  # (M, D) the σ half of [μ, σ]
        return std.pow(2).mean(-1).sqrt()


@register("roundtrip")
class RoundTrip(Rule):
    """‖μ(c) − μ(m(μ(c)))‖ / sqrt(D) at each point: the RMS change of a decoded observation
    encoded and decoded again (m the encoder mean) — zero where the encoder inverts the
    decoder, and large on a cross-fade's blends, which the encoder sends to one side."""

    needs_encoder = True

    def profile(self, a):
        if a.back is None:
            raise ValueError("the roundtrip rule needs an embedding with an encoder "
                             "(geoal.model.Embedding.reencoded)")
        mean = a.y[:, : a.back.shape[1]].double()  # the μ half of [μ, σ]
        return (mean - a.back.double()).pow(2).mean(-1).sqrt()


@register("nearest_data")
class NearestData(Rule):
    """‖μ(c) − x_n‖ / ‖μ(m(x_n)) − x_n‖ at each point, x_n the training observation nearest to
    the decoded point (`Observed.nearest`): 1 where the curve decodes as near the data as the
    model reconstructs it, large on a cross-fade's blends, which no observation looks like."""

    needs_data = True

    def profile(self, a):
        if a.near is None:
            raise ValueError("the nearest_data rule needs the round's training data "
                             "(geoal.decision.calibrate's data)")
        return a.near


def get_rule(spec: str | Mapping[str, object]) -> Rule:
    """A rule from its config entry (``stream.decision``, `geoal.parametrised.from_spec`): a
    registry name or ``module:ClassName``, alone or as ``{name: ..., <its parameters>}``.

    Raises:
        ConfigError: unknown name, not a `Rule`, or parameters its ``Params`` reject.
    """
    return from_spec(spec, RULES, Rule, "stream.decision", "rule")


@dataclass(frozen=True)
class Decisions:
    """A round's rules, each with its threshold under the round's model."""

    rule: str
    """The rule that decides (``stream.decision``)."""
    rules: dict[str, Rule]
    thresholds: dict[str, Threshold]
    data: Observed | None = None
    """The training data the rules that need them read (`Rule.needs_data`); pass it to
    `along` for the curves they judge."""

    def ratios(self, a: Along) -> dict[str, float]:
        """Every rule's statistic / threshold for one curve."""
        return {n: r.ratio(a, self.thresholds[n]) for n, r in self.rules.items()}

    def metrics(self) -> dict[str, float]:
        """The thresholds and units of the curve-calibrated rules (``threshold_<rule>``,
        ``scale_<rule>``)."""
        out = {}
        for n, r in self.rules.items():
            if r.curve_calibrated:
                out |= {f"threshold_{n}": self.thresholds[n].value,
                        f"scale_{n}": self.thresholds[n].scale}
        return out


def calibrate(spec: str | Mapping[str, object], f: Map, latents: torch.Tensor, tau: float,
              cfg: ReferenceConfig, seed: int, observations: torch.Tensor | None = None,
              data: Observed | None = None, solve: Solver | None = None) -> Decisions:
    """The deciding rule ``spec`` and every built-in rule that applies (those that read an
    encoder need f to have one, `Rule.needs_encoder`; those that read the training data need
    ``data``, `Rule.needs_data`), calibrated under one model: f its embedding, ``latents``
    (N, d) the training latents the reference curves run through, τ its `geoal.fit.Fit`
    threshold; the reference curves drawn from ``seed`` (through ``observations`` (N, D), the
    data those latents encode, where ``cfg.max_observation_edge`` asks for them:
    `reference_curves`). ``data``: all the data the model trained on (`Observed`).
    ``solve``: the curve a decision takes between two latents, which ``cfg.curve: geodesic``
    puts in place of each graph path between the same ends (`geodesic_references`).

    Raises:
        ValueError: the deciding rule needs an encoder that f does not have (`RoundTrip`), the
            training data and ``data`` is None (`NearestData`), or ``cfg.curve`` is
            ``geodesic`` and ``solve`` is None.
    """
    deciding = get_rule(spec)
    encoder = hasattr(f, "reencoded")
    rules = {n: RULES[n]() for n in BUILTIN
             if (encoder or not RULES[n].needs_encoder) and (data is not None or not RULES[n].needs_data)}
    rules[deciding.name] = deciding
    reference: list[Along] = []
    if any(r.curve_calibrated for r in rules.values()):
        curves = reference_curves(latents, cfg, torch.Generator().manual_seed(seed), observations)
        if cfg.curve == "geodesic":
            if solve is None:
                raise ValueError("calibrate: stream.reference.curve 'geodesic' needs the "
                                 "decisions' geodesic solver (solve)")
            curves = geodesic_references(curves, solve)
        a = along(f, torch.cat(curves), data=data)
        ends = np.cumsum([0] + [len(c) for c in curves])
        reference = [a.part(i, j) for i, j in zip(ends[:-1], ends[1:], strict=True)]
    thresholds = {n: r.threshold(tau, reference, cfg.false_alarm) for n, r in rules.items()}
    return Decisions(deciding.name, rules, thresholds, data)
