"""Encoder and decoder-mean networks (paper appendix tables)."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

#: Added to the encoder's softplus variance so that s(x) > 0 in float32.
ENCODER_MIN_VAR = 1e-6

_ACTIVATIONS = {"softplus": F.softplus, "sigmoid": torch.sigmoid, "identity": lambda t: t}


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
        return h + self.outer(torch.tanh(self.inner(h)))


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

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(B, d) → (B, D)."""
        return self.activation(self.out(self.body(z)))
