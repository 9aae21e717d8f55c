"""The latent graph of the geodesic solver: nodes in latent space, straight edges weighted by
their length under f, shortest paths by Dijkstra (the start of ``graph+discrete``).

A graph depends on the map and the latents, not on the pair of ends: `LatentGraph.build` weighs
its edges once (the expensive part: every edge's chords through f), and `LatentGraph.path`
answers each pair by attaching its two ends and running Dijkstra — so the four pendulum pairs
of a round, or a user's `geoal decide`, share one build.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from geoal.errors import GeodesicError
from geoal.geometry.metric import Map


def edge_weights(
    f: Map, nodes: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, m: int,
    y_nodes: torch.Tensor | None = None,
) -> np.ndarray:
    """Length under f of the straight edges nodes[src] → nodes[dst], as m chords: (E,).

    f is evaluated once per node (unless ``y_nodes`` (N, D) gives f(nodes)) and once per interior
    subdivision point of each edge.
    """
    with torch.no_grad():
        if y_nodes is None:
            y_nodes = torch.cat([f(c) for c in nodes.split(16384)])  # (N, D)
        a, b = nodes[src], nodes[dst]
        if m > 1:
            s = torch.linspace(0, 1, m + 1, dtype=nodes.dtype)[1:-1].view(1, -1, 1)
            inner = (a.unsqueeze(1) + s * (b - a).unsqueeze(1)).reshape(-1, nodes.shape[-1])
            y_inner = torch.cat([f(c) for c in inner.split(16384)]).view(len(a), m - 1, -1)
            y = torch.cat([y_nodes[src].unsqueeze(1), y_inner, y_nodes[dst].unsqueeze(1)], 1)
        else:
            y = torch.stack([y_nodes[src], y_nodes[dst]], 1)  # (E, 2, D)
    return (y[:, 1:] - y[:, :-1]).norm(dim=-1).sum(-1).double().numpy()


def grid(
    box: torch.Tensor, size: int, pad: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """A 2-D grid over the bounding box of ``box`` (P, 2) with an 8 + 8-neighbour stencil.

    Returns:
        nodes (n², 2), edge sources (E,), edge targets (E,), cell size.
    """
    if box.shape[1] != 2:
        raise GeodesicError("the grid graph is 2-D; use graph='knn' for other latent dimensions")
    lo, hi = box.min(0).values, box.max(0).values
    pad = pad * float((hi - lo).max().clamp(min=1e-6))
    n = size
    axes = [torch.linspace(float(lo[i]) - pad, float(hi[i]) + pad, n, dtype=box.dtype)
            for i in range(2)]
    gi, gj = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    nodes = torch.stack([axes[0][gi.flatten()], axes[1][gj.flatten()]], 1)  # (n², 2)
    src, dst = [], []
    for di, dj in [(1, 0), (0, 1), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)]:
        ok = (gi + di < n) & (gj + dj >= 0) & (gj + dj < n)
        a = (gi * n + gj)[ok]
        src.append(a)
        dst.append(a + di * n + dj)
    cell = float(max(axes[0][1] - axes[0][0], axes[1][1] - axes[1][0]))
    return nodes, torch.cat(src), torch.cat(dst), cell


def knn_edges(nodes: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each node to its k nearest other nodes (a k-d tree, so N need not fit N² memory)."""
    k = min(k, len(nodes) - 1)
    _, nbr = cKDTree(nodes.double().numpy()).query(nodes.double().numpy(), k=k + 1)
    nbr = torch.as_tensor(nbr[:, 1:], dtype=torch.long)  # (N, k), self dropped
    return torch.arange(len(nodes)).repeat_interleave(k), nbr.flatten()


@dataclass
class LatentGraph:
    """A latent graph whose edges are weighted by their length under f.

    Build it with `LatentGraph.build`; `path` gives the shortest path between two latents.
    """

    f: Map
    """The map the weights were measured under."""
    kind: str
    """``grid``, ``knn`` or ``grid+knn`` (`geoal.geometry.GeodesicOptions.graph`)."""
    nodes: torch.Tensor
    """(N, d) node positions."""
    y_nodes: torch.Tensor
    """(N, D) f at the nodes (reused when the ends are attached)."""
    src: np.ndarray
    """(E,) edge sources."""
    dst: np.ndarray
    """(E,) edge targets."""
    weights: np.ndarray
    """(E,) edge lengths under f."""
    attach_radius: float | None
    """An end joins every node within this latent distance (grid graphs)."""
    attach_k: int | None
    """An end joins its k nearest nodes (k-NN graphs, and a grid end with no node in reach)."""
    subdivisions: int
    """Chords per edge when weighting an edge."""
    seconds: float
    """Wall time of the build."""

    @classmethod
    def build(cls, f: Map, latents: torch.Tensor | None, opts, ends: torch.Tensor | None = None
              ) -> LatentGraph:
        """The ``opts.graph`` graph around ``latents`` (N, d) and ``ends`` (P, d).

        ``grid+knn``: the grid's nodes and stencil edges plus k-NN edges over the grid nodes and
        the latents together, and each latent joined to its 4 nearest grid nodes — the latents
        let a path follow thin data manifolds that the grid cuts across, and the grid keeps
        data islands connected through the space between them.
        The grid's box covers ``ends`` and ``latents`` (a pair's ends, or all anchors of a round).

        Args:
            f: (B, d) → (B, D).
            latents: training latents (needed by ``knn`` and ``grid+knn``).
            opts: a `geoal.geometry.GeodesicOptions` (graph, grid_size, grid_pad, knn,
                edge_subdivisions).
            ends: points the grid's box must cover besides the latents.
        """
        t0 = time.perf_counter()
        attach_radius, attach_k = None, None
        if opts.graph in ("grid", "grid+knn"):
            parts = [p for p in (ends, latents) if p is not None]
            if not parts:
                raise GeodesicError("a grid graph needs latents or ends to set its box")
            dtype = (ends if ends is not None else latents).dtype
            box = torch.cat([p.to(dtype) for p in parts])
            nodes, src, dst, cell = grid(box, opts.grid_size, opts.grid_pad)
            attach_radius = 1.5 * cell
            if opts.graph == "grid+knn":
                if latents is None or len(latents) < 2:
                    raise GeodesicError("graph='grid+knn' needs latents=(N, d) training latents")
                n_grid = len(nodes)
                nodes = torch.cat([nodes, latents.to(dtype)])
                ks, kd = knn_edges(nodes, opts.knn)
                # each latent also joins the 4 grid nodes nearest to it (its cell's corners):
                # k-NN alone leaves a run of ≥ k + 1 near-identical latents (a demonstration's
                # rest frames at 1 kHz) an island, found on a Panda round-1 model
                _, corner = cKDTree(nodes[:n_grid].double().numpy()).query(
                    latents.double().numpy(), k=4)  # (N, 4)
                ls = torch.arange(n_grid, len(nodes)).repeat_interleave(4)
                src = torch.cat([src, ks, ls])
                dst = torch.cat([dst, kd, torch.as_tensor(corner, dtype=torch.long).flatten()])
                attach_radius, attach_k = None, opts.knn
        elif opts.graph == "knn":
            if latents is None or len(latents) < 2:
                raise GeodesicError("graph='knn' needs latents: pass latents=(N, d) training latents")
            nodes = latents.to(ends.dtype if ends is not None else latents.dtype)
            src, dst = knn_edges(nodes, opts.knn)
            attach_k = min(opts.knn, len(nodes) - 1)
        else:
            raise GeodesicError(f"unknown graph {opts.graph!r}: use 'grid', 'knn' or 'grid+knn'")
        with torch.no_grad():
            y_nodes = torch.cat([f(c) for c in nodes.split(16384)])  # (N, D)
        w = edge_weights(f, nodes, src, dst, opts.edge_subdivisions, y_nodes)
        return cls(f, opts.graph, nodes, y_nodes, src.numpy(), dst.numpy(), w, attach_radius,
                   attach_k, opts.edge_subdivisions, time.perf_counter() - t0)

    def _attach(self, z: torch.Tensor) -> torch.Tensor:
        """The nodes an end at z (d,) joins."""
        d = (self.nodes - z.to(self.nodes.dtype)).norm(dim=1)
        if self.attach_k is None:
            near = (d <= self.attach_radius).nonzero().flatten()
            if len(near):
                return near
        return d.topk(min(self.attach_k or 8, len(d)), largest=False).indices

    def path(self, z0: torch.Tensor, z1: torch.Tensor) -> torch.Tensor:
        """The shortest graph path from z0 to z1 (d,): (P, d), z0 first and z1 last.

        Raises:
            GeodesicError: z0 and z1 are not connected in the graph.
        """
        N = len(self.nodes)
        ends = torch.stack([z0, z1]).to(self.nodes.dtype)  # nodes N (z0) and N + 1 (z1)
        near = [self._attach(z) for z in ends]
        src = torch.cat([torch.full_like(n, N + e) for e, n in enumerate(near)])
        dst = torch.cat(near)
        allnodes = torch.cat([self.nodes, ends])
        with torch.no_grad():
            y = torch.cat([self.y_nodes, self.f(ends)])
        w_ends = edge_weights(self.f, allnodes, src, dst, self.subdivisions, y)
        w = np.maximum(np.concatenate([self.weights, w_ends]), 1e-300)  # scipy drops zeros
        rows = np.concatenate([self.src, src.numpy()])
        cols = np.concatenate([self.dst, dst.numpy()])
        graph = coo_matrix((w, (rows, cols)), shape=(N + 2, N + 2)).tocsr()
        dist, pred = dijkstra(graph, directed=False, indices=N, return_predecessors=True)
        if not np.isfinite(dist[N + 1]):
            raise GeodesicError(
                f"start and end are not connected in the {self.kind} graph ({N} nodes"
                f"{'' if self.attach_k is None else f', k = {self.attach_k}'}): "
                "raise GeodesicOptions.knn, or use graph='grid'"
            )
        path = [N + 1]
        while path[-1] != N:
            path.append(int(pred[path[-1]]))
        return allnodes[torch.as_tensor(path[::-1])]
