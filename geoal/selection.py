"""Check pairs for choosing among round-0 restarts: pairs of training observations labelled by
the data alone, as in-distribution or across a gap.

The training objective does not see how a latent arranges its arcs: on the pendulum a
round-0 model whose in-range geodesics cross another arc reaches a higher IWAE bound than a
model whose geodesics follow the arcs (docs/reports/decisions.md), so selection by the bound
(`geoal.config.TrainConfig.restarts`) keeps the wrong one. The labels here come from the
observations instead: two observations joined by a chain of short k-NN edges in observation
space are one part of the data, and a curve between them is in-distribution; two observations
of different parts are a gap the decision should flag. `geoal.stream` judges each restart's
decisions on these pairs and keeps the one that errs least (`StreamConfig.initial_restarts`,
a deviation from the paper, which trains once).

Imports torch, numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class CheckPairs:
    """Pairs of rows of the observations `check_pairs` drew them from."""

    first: np.ndarray
    """(P,) row of each pair's first observation."""
    second: np.ndarray
    """(P,) row of each pair's second observation."""
    across: np.ndarray
    """(P,) bool: the two lie in different parts of the data (a gap the decision should flag);
    False: in one part (a curve the decision should pass)."""


def data_parts(x: torch.Tensor, knn: int, max_edge: float) -> np.ndarray:
    """Connected parts of the k-NN graph of the observations ``x`` (n, D) in observation
    space, edges longer than ``max_edge`` × the median k-NN edge dropped: (n,) a part label
    per row."""
    k = min(knn, len(x) - 1)
    x = x.double()
    dist, nbr = torch.cdist(x, x).fill_diagonal_(float("inf")).topk(k, largest=False)  # (n, k)
    positive = dist[dist > 0]
    median = float(positive.median()) if len(positive) else 0.0
    keep = (dist <= max_edge * median).flatten().numpy()
    src = np.repeat(np.arange(len(x)), k)[keep]
    graph = coo_matrix((np.ones(int(keep.sum())), (src, nbr.flatten().numpy()[keep])),
                       shape=(len(x), len(x)))
    return connected_components(graph, directed=False)[1]


def check_pairs(x: torch.Tensor, n_pairs: int, generator: torch.Generator, nodes: int = 1000,
                knn: int = 8, max_edge: float = 3.0, min_part: float = 0.05) -> CheckPairs:
    """``n_pairs`` pairs inside one part of the observations ``x`` (N, D) and ``n_pairs``
    across two parts (`data_parts` over at most ``nodes`` rows drawn at random). Parts with
    fewer than ``min_part`` of the nodes are left out: a few noisy observations cut off from
    their neighbours are not a gap. With one part only, no pair is across.

    Raises:
        ValueError: no part holds ``min_part`` of the nodes and two of them.
    """
    pick = torch.randperm(len(x), generator=generator)[:nodes].numpy()
    label = data_parts(x[pick], knn, max_edge)
    sizes = np.bincount(label)
    big = np.flatnonzero((sizes >= min_part * len(pick)) & (sizes >= 2))
    if not len(big):
        raise ValueError(f"check_pairs: no part of the data holds two and {min_part:.0%} of "
                         f"the {len(pick)} observations drawn")
    members = [np.flatnonzero(label == p) for p in big]
    weights = torch.as_tensor(sizes[big], dtype=torch.float64)

    def member(part: int) -> int:
        rows = members[part]
        return int(pick[rows[int(torch.randint(len(rows), (1,), generator=generator))]])

    pairs = []  # (first row, second row, across)
    for _ in range(n_pairs):  # inside one part, the part drawn by its size
        p = int(torch.multinomial(weights, 1, generator=generator))
        a = member(p)
        while (b := member(p)) == a:  # two distinct rows (the part has at least two)
            pass
        pairs.append((a, b, False))
    if len(big) > 1:
        for _ in range(n_pairs):  # across two parts, both drawn by their sizes
            p, q = torch.multinomial(weights, 2, generator=generator).tolist()
            pairs.append((member(p), member(q), True))
    first, second, across = zip(*pairs, strict=True)
    return CheckPairs(np.array(first), np.array(second), np.array(across))


def errors(flagged: np.ndarray, pairs: CheckPairs) -> int:
    """How many of ``pairs`` a decision got wrong: in-part pairs flagged and across pairs
    passed; ``flagged`` (P,) bool, the decision's verdict per pair."""
    return int((flagged != pairs.across).sum())
