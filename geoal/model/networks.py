"""Encoder and decoder-mean networks (paper appendix tables)."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

#: Added to the encoder's softplus variance so that s(x) > 0 in float32.
ENCODER_MIN_VAR = 1e-6

_ACTIVATIONS = {"softplus": F.softplus, "sigmoid": torch.sigmoid, "identity": lambda t: t}

# ------------------------------------------------------------ forward mode (exact Jacobians)
# A dual value is a pair (h, ḣ): the primal h(z) (B, w) and its tangents ḣ = ∂h/∂z (B, d, w),
# row j the derivative along z_j. A linear layer maps the primal with its bias (one addmm) and
# the B·d tangent rows without (one matmul), so a Jacobian costs one forward pass at (1 + d)×
# the rows — what jacfwd under vmap does in d separate passes. Primal and tangents are kept
# apart rather than stacked in one (B, 1 + d, w) batch: the primal stays contiguous for the
# activations (torch's tanh is ≈ 3× slower on a strided row), and no layer concatenates
# (docs/benchmarks.md: the pendulum decoder's Jacobian ≈ 1.5× faster, bit-identical).

Dual = tuple[torch.Tensor, torch.Tensor]


def dual_input(z: torch.Tensor) -> Dual:
    """z (B, d) with its identity tangents (B, d, d)."""
    eye = torch.eye(z.shape[1], dtype=z.dtype, device=z.device)
    return z, eye.expand(len(z), -1, -1)


def dual_linear(layer: nn.Linear, h: Dual) -> Dual:
    """W h + b on the primal, W ḣ on the tangents: (B, n), (B, d, n) → (B, m), (B, d, m)."""
    p, t = h
    w = layer.weight.to(p.dtype)  # in h's dtype: float64 geometry of a float32 model
    return torch.addmm(layer.bias.to(p.dtype), p, w.T), t @ w.T


def dual_tanh(h: Dual) -> Dual:
    """tanh(h), (1 − tanh²(h)) ḣ."""
    y = torch.tanh(h[0])
    return y, (1 - y * y).unsqueeze(1) * h[1]


def _dual_activation(name: str, h: Dual) -> Dual:
    """The output activation and its derivative on a dual value."""
    a, t = h
    if name == "softplus":
        y, dy = F.softplus(a), torch.sigmoid(a)
    elif name == "sigmoid":
        y = torch.sigmoid(a)
        dy = y * (1 - y)
    else:
        return h
    return y, dy.unsqueeze(1) * t


def _dual(module: nn.Module, h: Dual) -> Dual:
    """A body layer on a dual value (Linear, Tanh, `ResidualBlock`, or a Sequential of them)."""
    if isinstance(module, nn.Sequential):
        for layer in module:
            h = _dual(layer, h)
        return h
    if isinstance(module, nn.Linear):
        return dual_linear(module, h)
    if isinstance(module, nn.Tanh):
        return dual_tanh(h)
    if isinstance(module, ResidualBlock):
        b, bt = dual_linear(module.outer, dual_tanh(dual_linear(module.inner, h)))
        return h[0] + b, h[1] + bt
    raise TypeError(f"no forward-mode rule for {type(module).__name__}")


def full_precision(t: torch.Tensor):
    """A context that leaves mixed precision (autocast) for the small layers after it.

    Under ``TrainConfig.precision = bf16-mixed`` only the hidden layers' matmuls run in
    bfloat16; the heads (encoder mean / variance, decoder output), the RBF precision and the
    log-densities stay float32 — a bf16 decoder mean carries ≈ 3 significant digits, which is a
    sizeable fraction of a learned σ of a few hundredths.
    """
    return torch.autocast(t.device.type, enabled=False)


def widened(t: torch.Tensor) -> torch.Tensor:
    """``t`` in float32 if autocast left it in a 16-bit type, else unchanged (float64 stays)."""
    return t.float() if t.dtype in (torch.bfloat16, torch.float16) else t


def tanh_mlp(n_in: int, width: int, n_layers: int) -> nn.Sequential:
    """``n_layers`` fully connected tanh layers of ``width`` units: (B, n_in) → (B, width)."""
    layers: list[nn.Module] = []
    for i in range(n_layers):
        layers += [nn.Linear(n_in if i == 0 else width, width), nn.Tanh()]
    return nn.Sequential(*layers)


class ResidualBlock(nn.Module):
    """h ↦ h + W₂ tanh(W₁ h + b₁) + b₂, width preserved: (B, w) → (B, w).

    A pre-activation-free residual block (He et al. 2016 without batch norm, which would make
    the decoder's Jacobian depend on the batch). W₂ starts at zero so that a deep stack starts
    as the identity and the decoder's Jacobian starts bounded.
    """

    def __init__(self, width: int):
        super().__init__()
        self.inner = nn.Linear(width, width)
        self.outer = nn.Linear(width, width)
        nn.init.zeros_(self.outer.weight)
        nn.init.zeros_(self.outer.bias)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        # the residual stream stays float32 under mixed precision; only the branch is bf16
        return widened(h) + widened(self.outer(torch.tanh(self.inner(h))))


class Encoder(nn.Module):
    """q(z|x) = N(m(x), diag s²(x)): tanh MLP, linear mean head, softplus variance head."""

    def __init__(self, x_dim: int, z_dim: int, width: int, n_layers: int):
        super().__init__()
        self.body = tanh_mlp(x_dim, width, n_layers)
        self.mean_head = nn.Linear(width, z_dim)
        self.var_head = nn.Linear(width, z_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, D) → mean (B, d), std (B, d)."""
        h = self.body(x)
        with full_precision(h):
            h = widened(h)
            var = F.softplus(self.var_head(h)) + ENCODER_MIN_VAR
            return self.mean_head(h), var.sqrt()


class DecoderMean(nn.Module):
    """μ(z): a tanh MLP (toy) or a residual tanh network (pendulum, robot), then an output layer
    with the paper's activation (softplus or sigmoid).

    The residual variant is Linear(d, w) → tanh → ``n_blocks`` × `ResidualBlock` → Linear(w, D).
    """

    def __init__(
        self, z_dim: int, x_dim: int, kind: str, width: int, n_layers: int, activation: str
    ):
        super().__init__()
        if kind == "mlp":
            self.body: nn.Module = tanh_mlp(z_dim, width, n_layers)
        elif kind == "residual":
            self.body = nn.Sequential(
                nn.Linear(z_dim, width), nn.Tanh(), *[ResidualBlock(width) for _ in range(n_layers)]
            )
        else:
            raise ValueError(f"unknown decoder kind {kind!r}: use 'mlp' or 'residual'")
        self.out = nn.Linear(width, x_dim)
        self.activation = _ACTIVATIONS[activation]
        self.activation_name = activation

    def with_jacobian(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """μ(z) (B, D) and J_μ(z) = ∂μ/∂z (B, D, d), exactly, by forward mode in one pass."""
        y, t = _dual_activation(self.activation_name,
                                dual_linear(self.out, _dual(self.body, dual_input(z))))
        return y, t.transpose(1, 2)  # (B, D), (B, D, d)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(B, d) → (B, D)."""
        h = self.body(z)
        with full_precision(h):
            return self.activation(self.out(widened(h)))
