"""The IWAE with an RBF-network decoder variance (paper Sections methods-iwae, methods-geodesic).

Generative model p(x|z) = N(μ(z), diag σ²(z)), prior p(z) = N(0, I), proposal
q(z|x) = N(m(x), diag s²(x)). The decoder's variance has two modes:

* ``global`` — a learned per-dimension σ, used in the warm-up phase of training;
* ``rbf`` — σ²(z) = 1/ψ(z) with the RBF precision ψ of `geoal.model.rbf` (the paper's model).

Not in the paper: the warm-up (see `geoal.model.training` for why).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from geoal.atomic import atomic_write
from geoal.config import ModelConfig
from geoal.errors import CheckpointError
from geoal.model.bound import iwae_bound, log_normal_diag, log_standard_normal
from geoal.model.networks import DecoderMean, Encoder
from geoal.model.rbf import RBFPrecision


class IWAE(nn.Module):
    """Encoder, decoder mean, decoder standard deviation.

    Args:
        cfg: architecture (see `geoal.config.ModelConfig`).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.x_dim is None:
            raise ValueError("ModelConfig.x_dim is None: give it, or build the model from an "
                             "ExperimentConfig, which fills it in from the experiment's data")
        self.cfg = cfg
        self.encoder = Encoder(cfg.x_dim, cfg.z_dim, cfg.encoder_hidden, cfg.encoder_layers)
        self.decoder_mean = DecoderMean(
            cfg.z_dim,
            cfg.x_dim,
            cfg.decoder,
            cfg.decoder_hidden,
            cfg.decoder_layers,
            cfg.mean_activation,
        )
        self.rbf = RBFPrecision(
            cfg.z_dim,
            cfg.x_dim,
            cfg.n_centres,
            cfg.zeta,
            cfg.rbf_distance,
            cfg.rbf_norm_eps,
            cfg.bandwidth,
            cfg.alpha,
        )
        self.log_std_global = nn.Parameter(torch.zeros(cfg.x_dim))  # warm-up variance, (D,)
        self.variance = "global"  # "global" (warm-up) or "rbf" (the paper's model)

    # ------------------------------------------------------------------ the maps

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q(z|x): (B, D) → mean (B, d), std (B, d)."""
        return self.encoder(x)

    def decoder_std(self, z: torch.Tensor) -> torch.Tensor:
        """σ(z): (B, d) → (B, D); σ = ψ(z)^-1/2 in ``rbf`` mode."""
        if self.variance == "rbf":
            return torch.rsqrt(self.rbf(z))
        return self.log_std_global.exp().expand(z.shape[0], -1)

    def decode(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """p(x|z): (B, d) → mean (B, D), std (B, D)."""
        return self.decoder_mean(z), self.decoder_std(z)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The reconstruction of x: decoder mean at the encoder mean, (B, D) → (B, D) (what a
        logged MLflow model predicts; `reconstruction_error` scores it)."""
        return self.decoder_mean(self.encode(x)[0])

    @property
    def embedding(self) -> Embedding:
        """z ↦ [μ(z), σ(z)]: (B, d) → (B, 2D), with its exact Jacobian (`Embedding`).

        Its pull-back metric is the paper's E[G] = J_μᵀJ_μ + J_σᵀJ_σ.
        """
        return Embedding(self)

    def std_with_jacobian(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """σ(z) (B, D) and J_σ(z) = ∂σ/∂z (B, D, d) in closed form: σ = ψ^-1/2, so
        J_σ = −½ ψ^-3/2 ∂ψ/∂z (`RBFPrecision.with_jacobian`); zero in ``global`` mode."""
        if self.variance != "rbf":
            std = self.decoder_std(z).to(z.dtype)
            return std, z.new_zeros(len(z), self.cfg.x_dim, z.shape[1])
        psi, dpsi = self.rbf.with_jacobian(z)
        return psi.rsqrt(), (-0.5 * psi.pow(-1.5)).unsqueeze(-1) * dpsi

    def std_jacobian(self, z: torch.Tensor) -> torch.Tensor:
        """J_σ(z): (B, d) → (B, D, d) (see `std_with_jacobian`)."""
        return self.std_with_jacobian(z)[1]

    # ------------------------------------------------------------------ the bound

    def log_weights(
        self, x: torch.Tensor, k: int, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Terms of the importance weights for K samples z_k ~ q(z|x) (reparameterised).

        Args:
            x: (B, D) observations.
            k: number of importance samples K.
            generator: source of the noise; None uses torch's global generator.

        Returns:
            log p(x|z_k), log p(z_k), log q(z_k|x), each (K, B).
        """
        m, s = self.encode(x)  # (B, d)
        eps = torch.randn((k, *m.shape), generator=generator, dtype=m.dtype, device=m.device)  # (K, B, d)
        z = m + s * eps  # (K, B, d)
        zf = z.reshape(-1, z.shape[-1])  # (K·B, d)
        mean, std = self.decode(zf)  # (K·B, D)
        xk = x.expand(k, *x.shape).reshape(-1, x.shape[-1])
        log_px_z = log_normal_diag(xk, mean, std).view(k, -1)  # (K, B)
        log_pz = log_standard_normal(z)  # (K, B)
        log_qz = log_normal_diag(z, m, s)  # (K, B)
        return log_px_z, log_pz, log_qz

    def bound(
        self, x: torch.Tensor, k: int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """IWAE bound per point (paper eq. K): (B, D) → (B,)."""
        return iwae_bound(*self.log_weights(x, k, generator))

    # ------------------------------------------------------------------ phases

    @torch.no_grad()
    def encoder_means(self, x: torch.Tensor, chunk_size: int = 8192) -> torch.Tensor:
        """m(x) for a whole data set: (N, D) → (N, d)."""
        return torch.cat([self.encode(part)[0] for part in x.split(chunk_size)])

    @torch.no_grad()
    def switch_to_rbf(self, x_train: torch.Tensor, seed: int) -> None:
        """End the warm-up: centres by K-means on the trained encoder means, W initialised so that
        ψ starts at the warm-up's global precision, and σ given by the RBF head from now on."""
        z = self.encoder_means(x_train)
        self.rbf.fit_centres(z, seed=seed)
        self.rbf.init_weight(z, target_precision=torch.exp(-2.0 * self.log_std_global))
        self.variance = "rbf"

    @torch.no_grad()
    def refresh_centres(self, x_train: torch.Tensor) -> None:
        """Re-run K-means from the current centres on the current encoder means (the paper's
        refresh every n steps)."""
        self.rbf.fit_centres(self.encoder_means(x_train), seed=0, warm=True)


class Embedding:
    """The map z ↦ [μ(z), σ(z)] of an `IWAE` as `geoal.geometry` uses it: callable (B, d) →
    (B, 2D), and ``jacobian`` (B, d) → (B, 2D, d) exact — forward mode through the decoder
    mean (`DecoderMean.with_jacobian`), the RBF head in closed form — instead of autograd.
    JᵀJ of this Jacobian is the paper's expected metric E[G] = J_μᵀJ_μ + J_σᵀJ_σ (Section
    methods-geodesic), whose sqrt det is the MF of eq. acqfct."""

    def __init__(self, model: IWAE):
        self.model = model

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        mean, std = self.model.decode(z)
        return torch.cat([mean, std], dim=-1)

    def jacobian(self, z: torch.Tensor) -> torch.Tensor:
        """[J_μ; J_σ] at z: (B, d) → (B, 2D, d)."""
        return self.with_jacobian(z)[1]

    def reencoded(self, y: torch.Tensor) -> torch.Tensor:
        """μ(m(μ)) for this map's values y = [μ; σ] (B, 2D) → (B, D): the decoded observations
        encoded (encoder mean m) and decoded again (`geoal.decision.RoundTrip`)."""
        mean = y[:, : self.model.cfg.x_dim].to(next(self.model.parameters()).dtype)
        return self.model.decoder_mean(self.model.encode(mean)[0])

    def with_jacobian(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[μ; σ] (B, 2D) and [J_μ; J_σ] (B, 2D, d) at z, from one forward-mode pass."""
        mean, j_mean = self.model.decoder_mean.with_jacobian(z)
        std, j_std = self.model.std_with_jacobian(z)
        return torch.cat([mean, std], -1), torch.cat([j_mean, j_std], 1)


@torch.no_grad()
def reconstruction_error(model: IWAE, x: torch.Tensor) -> float:
    """Mean squared error of the decoder mean at the encoder mean, over all entries of x (N, D)."""
    z = model.encoder_means(x)
    return float((model.decoder_mean(z) - x).pow(2).mean())


# ---------------------------------------------------------------------- files


def save_model(model: IWAE, path: str | Path, meta: dict | None = None) -> Path:
    """Write weights, architecture and metadata (plain types) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "model_config": model.cfg.model_dump(mode="json"),
        "variance": model.variance,
        "state_dict": model.state_dict(),
        "meta": meta or {},
    }
    return atomic_write(path, lambda fh: torch.save(blob, fh))


def read_checkpoint(path: str | Path) -> dict:
    """The contents of a file written by `save_model`, checked for its parts, without building
    the model (no torch kernels run: safe to call in a thread that does no other torch work).

    Raises:
        CheckpointError: missing or corrupt file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such model file")
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
        ModelConfig.model_validate(blob["model_config"])
        if not isinstance(blob["state_dict"], dict) or "variance" not in blob:
            raise TypeError("state_dict / variance")
    except Exception as err:  # noqa: BLE001 — any failure here means the same thing to the user
        raise CheckpointError(
            f"{path}: not a readable geoal model ({err.__class__.__name__}); "
            "delete it and retrain, or point to another file"
        ) from None
    return blob


def load_model(path: str | Path) -> tuple[IWAE, dict]:
    """Read a model written by `save_model` (``torch.load(weights_only=True)``).

    Returns:
        The model in eval mode, and its metadata.

    Raises:
        CheckpointError: missing, corrupt or incompatible file.
    """
    blob = read_checkpoint(path)
    try:
        model = IWAE(ModelConfig.model_validate(blob["model_config"]))
        model.load_state_dict(blob["state_dict"])
        model.variance = blob["variance"]
    except Exception as err:  # noqa: BLE001 — an architecture that does not fit its weights
        raise CheckpointError(
            f"{path}: not a readable geoal model ({err.__class__.__name__}); "
            "delete it and retrain, or point to another file"
        ) from None
    return model.eval(), dict(blob.get("meta", {}))
