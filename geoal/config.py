"""Typed, validated experiment configs.

Experiment YAML files (``configs/*.yaml``) hold values; the defaults and the rules live here,
one documented field each. Configs are validated once, at the entry point, by
`geoal.config_loader.load_config`; a bad config raises `ConfigError` with one line naming the
field and the rule.

Fields the paper does not give (number of RBF centres, the precision floor ζ, the refresh
period n, the warm-up length, ...) say so in their docstrings.

The ``data`` section belongs to the experiment it names (``data.kind``): each experiment plugin
(`geoal.experiments`) declares its own section, a subclass of `DataSection`, and the config
resolves ``kind`` through the registry — a discriminated union that a new experiment joins by
registering, without an edit here. A strategy's own parameters live with the strategy
(`geoal.acquisition.Strategy.Params`); this module holds only what every strategy shares.
See docs/ARCHITECTURE.md for how a config travels to the loops and to MLflow.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    SerializeAsAny,
    ValidationError,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from geoal.errors import ConfigError
from geoal.registry import get_experiment

PositiveInt = Annotated[int, Field(gt=0)]
PositiveFloat = Annotated[float, Field(gt=0)]

NAME_RULE = "1 to 100 letters, digits or '-_.:', not starting with '.'"
"""The rule for every config value that becomes a folder or file name under outputs/ (the
experiment name, strategy names): no separators, no '..', no NUL, nothing hidden."""
_NAME = re.compile(r"[A-Za-z0-9_:-][A-Za-z0-9._:-]{0,99}")


def check_name(value: str) -> str:
    """``value`` if it follows `NAME_RULE`; raises ValueError naming the rule otherwise."""
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ValueError(f"must be {NAME_RULE} (it names a folder under outputs/)")
    return value


SafeName = Annotated[str, AfterValidator(check_name)]

__all__ = ["ConfigError", "DataSection", "ExperimentConfig", "one_line"]


class Strict(BaseModel):
    """Base: unknown keys are errors, types are not coerced from strings, fields are documented."""

    model_config = ConfigDict(
        extra="forbid", strict=True, frozen=True, use_attribute_docstrings=True
    )


# ----------------------------------------------------------------------------- data


class DataSection(Strict):
    """Base of an experiment's ``data`` section: ``kind`` names the experiment
    (`geoal.registry.get_experiment`); each experiment's subclass adds its fields."""

    kind: str
    """The experiment: toy, npz, pendulum, panda, or a registered plugin's name."""


def _data_section(value: object) -> DataSection:
    """Resolve ``data.kind`` through the experiment registry and validate with its section."""
    if isinstance(value, DataSection):
        return value
    if not isinstance(value, Mapping):
        raise ValueError("must be a mapping with a 'kind' (e.g. kind: toy)")
    cls = get_experiment(str(value.get("kind", "toy")))  # also ``module:ClassName``
    return cls.Data.model_validate({**value, "kind": cls.kind})


_DATA_SCHEMA = {"type": "object", "properties": {"kind": {"type": "string"}}, "required": ["kind"],
                "additionalProperties": True,
                "description": "The experiment (kind) and its parameters; the experiment's own "
                               "section validates the rest (geoal.experiments)."}
"""JSON schema of the ``data`` field: the registry decides its fields at validation time, so
the schema (e.g. a Prefect deployment's parameter schema) admits any keys beside ``kind``."""


# ----------------------------------------------------------------------------- model


class ModelConfig(Strict):
    """IWAE architecture (paper appendix tables) and the RBF precision head."""

    x_dim: PositiveInt | None = None
    """Observation dimension N_x (toy 2, pendulum 256, robot 7). None: the experiment's own D
    (a user's .npz: its columns), filled in when the config is validated; a value that
    disagrees with the data is a one-line error."""
    z_dim: PositiveInt = 2
    """Latent dimension N_z (2 in every experiment of the paper)."""
    encoder_hidden: PositiveInt = 512
    """Width of the encoder's tanh layers (paper: 512)."""
    encoder_layers: PositiveInt = 2
    """Number of encoder tanh layers (paper: 2)."""
    decoder: Literal["mlp", "residual"] = "mlp"
    """Decoder-mean network: tanh MLP (toy) or residual tanh network (pendulum, robot)."""
    decoder_hidden: PositiveInt = 512
    """Width of the decoder-mean network (toy 512, pendulum 128, robot 64)."""
    decoder_layers: PositiveInt = 2
    """Hidden layers of the MLP, or residual blocks of the residual net (toy 2, others 10)."""
    mean_activation: Literal["softplus", "sigmoid", "identity"] = "softplus"
    """Output activation of the decoder mean (toy/robot softplus, pendulum sigmoid)."""
    n_centres: PositiveInt = 64
    """Number of RBF centres (K-means clusters). Not given in the paper."""
    zeta: PositiveFloat = 1e-2
    """Precision floor ζ in ψ(z) = W v(z) + ζ; caps σ at ζ^-1/2 far from the data.
    Not in the paper's formula (it leaves the floor implicit): a named deviation."""
    rbf_distance: Literal["squared", "norm"] = "squared"
    """d(z, c) in v_k = exp(-λ_k d): squared distance (default, as Arvanitidis et al.) or the
    paper's plain norm, smoothed at zero as sqrt(‖z − c‖² + ε²)."""
    rbf_norm_eps: PositiveFloat = 1e-3
    """ε of the smoothed norm (only for rbf_distance = norm)."""
    bandwidth: Literal["paper", "cluster_spread"] = "paper"
    """λ_k rule: the paper's α·(mean_i ‖c_k − c_i‖)⁻², or Arvanitidis et al.'s
    α·(mean spread of cluster k)⁻²."""
    alpha: PositiveFloat = 1.0
    """Bandwidth scale α used during training; recalibrated afterwards (paper eq. upal)."""


# ----------------------------------------------------------------------------- training


class TrainConfig(Strict):
    """Optimisation (paper appendix tables) and the two-phase training recipe."""

    lr: PositiveFloat = 2e-3
    """Adam learning rate (toy 2e-3, pendulum 1e-4, robot 5e-4)."""
    batch_size: PositiveInt = 150
    """Mini-batch size (toy 150, pendulum 32, robot 150)."""
    n_importance: PositiveInt = 5
    """Importance samples K of the IWAE bound (toy 5, pendulum 5, robot 15)."""
    warmup_steps: Annotated[int, Field(ge=0)] = 1000
    """Phase 1 steps with a learned global decoder variance, before the RBF head is switched on.
    Not in the paper: training the RBF head from step 0 collapses (see geoal.model.training)."""
    rbf_steps: PositiveInt = 1000
    """Phase 2 steps with the RBF precision head (trained as ``rbf_phase`` says)."""
    steps_scale: Literal["fixed", "data"] = "fixed"
    """How a retraining on grown data sets its step budget. ``fixed``: ``warmup_steps`` and
    ``rbf_steps`` in every round (the paper's retraining). ``data``: both multiplied by N / N₀,
    N the round's training points and N₀ the initial data set's, so every round trains the same
    number of epochs (a deviation: the stream loop's demonstrations grow the data by a fifth or
    more per round; the pool's few points change the budget by under 3 %)."""
    demo_repeats: PositiveInt = 1
    """How many times each training row beyond the initial data set (a stream run's
    demonstrations) enters a retraining's data: its mini-batches, its RBF centres and its
    variance fit; α, τ and the latents are of the data as recorded, each row once. Not in the
    paper, which trains on the data as recorded: a demonstration moves fastest where it crosses
    the gap it was asked for (a minimum-jerk time law), so its frames there are a few per degree
    against the data's tens, and a retraining fits them worst exactly there (measured on the
    pendulum, docs/reports/decisions.md)."""
    rbf_phase: Literal["joint", "variance"] = "joint"
    """What phase 2 trains: ``joint`` — the RBF weights with the encoder and decoder mean (the
    paper's joint update); ``variance`` — the RBF weights only, encoder and decoder mean frozen
    at their warm-up values (a deviation: the two-stage recipe of Arvanitidis et al. 2018; the
    image pendulum needs it, see configs/pendulum.yaml)."""
    centre_refresh_every: PositiveInt = 250
    """Refresh the RBF centres by K-means every n phase-2 steps (the paper's n; value not given)."""
    lr_decay_fraction: Annotated[float, Field(ge=0, le=1)] = 0.3
    """Fraction of each phase over which the learning rate decays linearly (not in the paper)."""
    lr_final_factor: Annotated[float, Field(gt=0, le=1)] = 0.05
    """Learning rate at the end of the decay, as a fraction of lr."""
    init_std_fraction: PositiveFloat = 0.2
    """Initial global decoder std as a fraction of the data's per-dimension std (start low)."""
    warmup_std: PositiveFloat | None = None
    """A fixed decoder std for every dimension during the warm-up, not learned (None: learn a
    global std from ``init_std_fraction``). Not in the paper: a fixed, larger σ weighs the prior
    more — on the image pendulum it gives two clean arcs where a learned σ (→ 0.03) curls and
    crosses them (measured, see configs/pendulum.yaml)."""
    warm_warmup_std: PositiveFloat | None = None
    """The fixed warm-up std of a training warm-started from an earlier model (``warm_phases:
    both``); None: ``warmup_std``. Not in the paper: a larger σ for round 0's training keeps the
    pendulum's arcs open, while the retrainings that join demonstrations to the data may want
    the smaller one (measured in docs/reports/decisions.md)."""
    init: Literal["random", "pca"] = "random"
    """How the encoder and decoder mean start. ``random``: PyTorch's default initialisation (the
    paper). ``pca``: first fitted for ``init_steps`` to the data's top-d principal components,
    whitened (`geoal.model.training.pca_init`: the encoder mean regresses the scores, the decoder
    mean maps the scores back to the data). Not in the paper: the image pendulum's PCA plane is
    already the paper's ring of two arcs, and the IWAE refines that layout where from a random
    start it curls each arc (measured, see configs/pendulum.yaml)."""
    init_steps: PositiveInt = 1000
    """Adam steps of the ``pca`` initialisation (batches of ``batch_size``)."""
    warm_phases: Literal["rbf", "both"] = "rbf"
    """What a training warm-started from an earlier model (``acquisition.warm_start``,
    ``stream.warm_start``) trains. ``rbf``: the RBF phase only, from the earlier model's RBF head
    with its centres refreshed. ``both``: the warm-up phase (σ back to the global value, or
    ``warmup_std``), then a new RBF head and the RBF phase — the means start from the earlier
    model's instead of ``init``, so the latent layout carries over (a deviation: the paper
    retrains from scratch)."""
    init_lr: PositiveFloat = 1e-3
    """Learning rate of the ``pca`` initialisation."""
    restarts: PositiveInt = 1
    """Trainings from different seeds (the first from the run's seed, the rest derived); the one
    with the highest IWAE bound over the training data is kept (`geoal.model.training.
    training_bound`; a passing training before a failed one). Not in the paper: model
    selection by the training objective. On the pendulum, 2 restarts changed one seed's outcome
    of two and fixed neither (measured, docs/reports/pendulum.md)."""
    max_retries: Annotated[int, Field(ge=0)] = 2
    """Retrainings from a derived seed when a training fails (see failure_mse_ratio)."""
    failure_mse_ratio: PositiveFloat = 0.5
    """A training whose reconstruction MSE exceeds this fraction of the data variance failed."""
    precision: Literal["auto", "32-true", "bf16-mixed"] = "auto"
    """Lightning precision of the training steps. ``bf16-mixed``: the hidden layers' matmuls in
    bfloat16, the heads, RBF precision and log-densities in float32 (`geoal.model.networks.
    full_precision`); faster only on a CPU that multiplies bf16 natively (docs/speed.md).
    ``auto``: bf16-mixed where `geoal.machine` measures it ≥ 1.2× faster than float32, else
    ``32-true``. The geometry (metric, MF, geodesics, α, τ) is always float32 / float64."""
    progress_bar: bool | None = None
    """Show Lightning's progress bar while training (None: when stderr is a terminal and
    ``CI`` is not ``true``; off on Dask workers, whose bars would interleave)."""


class CalibrationConfig(Strict):
    """α calibration after training (paper eq. upal)."""

    alpha_min: PositiveFloat = 1e-3
    """Lower end of the log grid scanned for a crossing."""
    alpha_max: PositiveFloat = 1e3
    """Upper end of the log grid scanned for a crossing."""
    n_grid: Annotated[int, Field(ge=3)] = 49
    """Points of the log grid."""
    rtol: PositiveFloat = 1e-3
    """Relative tolerance on |max‖J_σ‖ − max‖J_μ‖| / max‖J_μ‖."""
    max_bisections: PositiveInt = 100
    """Bisection steps (in log α) after the scan."""
    alpha_scale: PositiveFloat = 1.0
    """The calibrated α is multiplied by this (1: the paper's eq. upal). Above 1 the RBF kernels
    λ_k = α s_k⁻² narrow, so that σ rises between arcs of data that lie closer together than the
    paper's α lets a kernel's reach fall off — where a geodesic would otherwise cut across
    between them. A deviation, measured in docs/reports/decisions.md: × 3 keeps round 0's
    in-range geodesics on the data, and makes every rule lenient after a retraining (σ then
    varies along the data too). The run's ``alpha`` is the scaled value."""
    threshold: Literal["mean_std", "quantile"] = "mean_std"
    """How τ is read off the MF over the training latents. ``mean_std``: mean + std (the paper's
    Section methods-threshold). ``quantile``: their ``threshold_quantile`` quantile
    (`geoal.acquisition.quantile_threshold`). Not in the paper: a stream decision compares the
    *maximum* of 1 024 MF samples along a geodesic with τ; mean + std sits near the 88th
    percentile of the pendulum's heavy-tailed MF, so geodesics that stay on the data exceeded it
    (measured, see configs/pendulum.yaml)."""
    threshold_quantile: Annotated[float, Field(gt=0, lt=1)] = 0.999
    """The quantile of ``threshold: quantile``."""
    threshold_data: Literal["all", "initial"] = "all"
    """The training latents τ is computed over. ``all``: the data the round trained on,
    demonstrations included (the paper). ``initial``: the initial data set only — the
    demonstrations, recorded where MF was high, do not move τ (a stream run; a pool run has no
    demonstrations and is the same either way)."""

    @model_validator(mode="after")
    def _range(self) -> CalibrationConfig:
        if not self.alpha_min < self.alpha_max:
            raise ValueError("alpha_min must be smaller than alpha_max")
        return self


# ----------------------------------------------------------------------------- active learning


class AcquisitionConfig(Strict):
    """Pool-based active learning (paper Section toy_experiment): strategies, seeds, rounds."""

    strategies: Annotated[
        tuple[str | dict[str, object], ...], Field(min_length=1, strict=False)
    ] = ("mf", "max_entropy", "random")
    """Strategies compared: a registry name (`geoal.acquisition.STRATEGIES`) or
    ``module:ClassName`` of a user's `Strategy`, alone or as a mapping with the strategy's own
    parameters, e.g. ``{name: mf_diverse, radius: 0.1}`` (validated by the strategy's
    ``Params`` before the run starts)."""
    seeds: Annotated[tuple[int, ...], Field(min_length=1, strict=False)] = (0,)
    """Model seeds. Each seed's round-0 model is trained once and shared by its strategies,
    and round r trains from the same seed for every strategy, so strategies pair by seed."""
    k: PositiveInt = 10
    """Points acquired per round (paper: ten)."""
    rounds: PositiveInt = 7
    """Acquisition rounds R (paper: seven). Rounds 0..R are evaluated; acquisition happens after
    rounds 0..R-1, so round r trains on n_train + r·k points."""
    warm_start: bool = False
    """Initialise round r from round r-1's model and train only the RBF phase (not in the
    paper, which retrains from scratch: the default)."""
    stop: Annotated[tuple[str | dict[str, object], ...], Field(strict=False)] = ()
    """Stopping rules (`geoal.stopping.STOP_RULES`; not in the paper, whose loop runs all
    ``rounds``): a lane ends without acquiring again after the first round any of them fires
    on, e.g. ``[mf]`` (no pool point above τ) or ``[{name: plateau, rounds: 2}, {name: budget,
    labels: 40}]``. Empty: every lane runs all rounds, so strategies compare round by round."""

    @field_validator("strategies", "stop", mode="after")
    @classmethod
    def _specs(cls, specs: tuple, info) -> tuple:
        what, example = (("a strategy", "{name: mf_diverse, radius: 0.1}") if info.field_name == "strategies"
                         else ("a stopping rule", "{name: budget, labels: 40}"))
        for spec in specs:
            if isinstance(spec, dict) and not isinstance(spec.get("name"), str):
                raise ValueError(f"{what} given as a mapping needs a 'name', e.g. {example}")
            if info.field_name == "strategies":  # a strategy's name names lane folders
                check_name(spec if isinstance(spec, str) else spec["name"])
        return specs

    @property
    def strategy_names(self) -> tuple[str, ...]:
        """The strategies' names, in order (a lane's strategy name)."""
        return tuple(s if isinstance(s, str) else str(s["name"]) for s in self.strategies)

    def spec(self, name: str) -> str | dict[str, object]:
        """The config entry of the strategy named ``name`` (`geoal.acquisition.get_strategy`)."""
        return self.strategies[self.strategy_names.index(name)]

    @model_validator(mode="after")
    def _unique(self) -> AcquisitionConfig:
        if len(set(self.strategy_names)) != len(self.strategies):
            raise ValueError("strategies must not repeat")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError("seeds must not repeat")
        return self


class ReferenceConfig(Strict):
    """The in-distribution curves a curve-level decision rule is calibrated on, made under each
    round's model (`geoal.decision.reference_curves`): shortest paths through the k-NN graph of
    the training latents, between random pairs of latents the graph connects. Not used by the
    paper's ``mf`` rule, whose τ is `CalibrationConfig`'s."""

    data: Literal["initial", "all"] = "initial"
    """Which training latents the reference curves run through: ``initial``, the data set the
    run started from, so that a curve along squeezed or blurred demonstrations is judged
    against how the model treats well-sampled data; ``all``, demonstrations included."""
    curves: Annotated[int, Field(ge=19)] = 200
    """Reference curves per round (the conformal threshold needs at least 1 / false_alarm − 1)."""
    false_alarm: Annotated[float, Field(gt=0, lt=1)] = 0.05
    """Share of in-distribution curves a rule may flag: the threshold is the ⌈(n + 1)(1 − a)⌉-th
    smallest of the n reference curves' maxima, a conformal bound on the false-alarm rate per
    decision (not to be confused with the paper's α, the RBF variance scale)."""
    nodes: PositiveInt = 2000
    """At most this many training latents (drawn at random) are the graph's nodes."""
    knn: PositiveInt = 8
    """Neighbours per node of the k-NN graph."""
    max_edge: Annotated[float, Field(ge=1)] = 3.0
    """Edges longer than this multiple of the median k-NN edge are dropped, so that no path
    jumps across a gap in the data (the gap is what a rule must flag). At least 1: below the
    median edge most of the graph's edges go and its paths fall apart, which is only found
    after round 0 has trained."""
    spacing: PositiveFloat = 1.0
    """Points along a reference curve, as a fraction of the median k-NN edge apart."""
    curve: Literal["graph", "geodesic"] = "graph"
    """What a reference curve is between its two end latents: ``graph``, the shortest path of
    the k-NN graph itself; ``geodesic``, the geodesic between the path's two ends that the
    stream's decisions solve (`geoal.stream.decide`, started from the round's latent graph),
    resampled to the path's number of points. A decision's curve is a geodesic, which cuts the
    corners a graph path follows along the data: the conformal threshold bounds the false-alarm
    rate of curves exchangeable with the references, so geodesic references are the same kind
    of curve the decisions judge (a deviation from graph references; one geodesic per
    reference curve and round, ≈ 0.25 s each on the pendulum, docs/speed.md). Measured on
    pendulum-quick (docs/reports/decisions.md): fewer false alarms and most gaps missed —
    where the latent folds, geodesics between connected latents cross the folds — so no
    config uses it."""
    max_observation_edge: Annotated[float, Field(ge=1)] | None = None
    """Also drop edges whose two training observations (the data, not their decodings) lie
    farther apart than this multiple of the median k-NN edge's observation distance; None keeps
    every edge ``max_edge`` keeps. A reference path then follows the data in observation space
    as well as in the latent: where a retrained model folds the latent (neighbouring latents of
    images far apart), a path across the fold is not taken for in-distribution motion, and the
    fold does not raise the threshold that should flag a curve crossing it. A deviation from
    latent-only references, measured in docs/reports/decisions.md."""

    @model_validator(mode="after")
    def _enough_curves(self) -> ReferenceConfig:
        if self.nodes <= self.knn:
            raise ValueError(f"nodes: {self.nodes} nodes cannot each have knn = {self.knn} "
                             "neighbours; raise stream.reference.nodes above knn")
        least = math.ceil(1 / self.false_alarm - 1)
        if self.curves < least:
            raise ValueError(f"curves: a false_alarm of {self.false_alarm:g} needs at least {least} "
                             f"reference curves (the conformal order statistic), got {self.curves}")
        return self


class StreamConfig(Strict):
    """Stream-based active learning (paper Sections pendulum_experiment, robot_experiment):
    geodesics between the experiment's anchor states, MF against τ, a demonstration where it
    exceeds. The anchors are the experiment's (`geoal.oracle.Oracle.anchor_observations`)."""

    cyclic: bool = True
    """Trajectories join consecutive anchors and the last to the first (A1→A2, …, An→A1)."""
    rounds: PositiveInt = 3
    """Most retrainings: round 0 trains on the data set, each later round adds the requested
    demonstrations and retrains; the loop stops early when no trajectory exceeds (under
    ``decision``)."""
    warm_start: bool = False
    """Round r > 0 starts from round r−1's model (trained as ``train.warm_phases`` says) instead
    of training from scratch as the paper does (the default): the latent layout, and with it the
    MF scale, carries over from round to round (docs/reports/decisions.md measures it)."""
    initial_restarts: PositiveInt = 1
    """Round-0 trainings from different seeds (the first from the run's seed, the rest derived
    as ``train.restarts`` derives them); the one whose decisions err least on data-labelled
    check pairs (`geoal.selection.check_pairs`: pairs inside one part of the initial data
    should pass, pairs across two parts should be flagged) is kept, the earlier on a tie. Not
    in the paper, which trains once: model selection by the decision's errors on labels the
    data give, where the IWAE bound (``train.restarts``) prefers a latent whose geodesics cross
    from one arc to another (measured, docs/reports/decisions.md). Retrainings start from the
    kept model where ``warm_start`` is set."""
    check_pairs: PositiveInt = 20
    """Check pairs of each kind (inside one part, across two) that judge the round-0 restarts;
    read only with ``initial_restarts`` > 1."""
    demo_frames: Annotated[int, Field(ge=2)] = 100
    """Frames of one requested demonstration (the movement between the pair's anchors; at
    least 2, its start and its end)."""
    demos_per_request: PositiveInt = 1
    """Demonstrations recorded per exceeding trajectory and round (each with its own noise)."""
    oracle: Literal["simulator", "human"] = "simulator"
    """Who demonstrates a requested movement: the experiment's simulator, or a person — the
    flow run pauses in Prefect until they answer with a file (Prefect UI form, or
    ``geoal demonstrate RUN_ID --pair A2A3 --file demo.npz``; see `geoal.oracle.HumanOracle`)."""
    human_timeout_hours: PositiveFloat = 24.0
    """How long a paused flow run waits for a person's demonstration before it stops (its
    files are kept; the same command asks again)."""
    geodesic_method: Literal["graph+discrete", "discrete", "graph", "nn"] = "graph+discrete"
    """Geodesic solver (`geoal.geometry.geodesic`)."""
    geodesic_graph: Literal["grid+knn", "knn", "grid"] = "grid+knn"
    """Graph of the geodesic's start (`geoal.geometry.GeodesicOptions.graph`): ``grid+knn`` adds
    the training latents' k-NN edges to the grid, so the start can follow thin data manifolds
    (the pendulum's arcs) that a coarse grid cuts across, and still cross between them."""
    geodesic_points: Annotated[int, Field(ge=3)] = 64
    """Points of the optimised curve (32 cut the corners of the pendulum's curled arcs: the
    refined curve was 12 % longer than the data path it should follow, measured)."""
    geodesic_subdivisions: PositiveInt = 8
    """Chords per graph edge when weighing it (`GeodesicOptions.edge_subdivisions`): a grid
    edge across a thin high-MF gap measured with 2 chords skips the gap and looks cheap."""
    geodesic_graph_latents: PositiveInt = 3000
    """At most this many training latents (every n-th) enter the geodesic's graph."""
    decision: str | dict[str, object] = "mf"
    """The rule that decides whether a curve asks for a demonstration (`geoal.decision.RULES`):
    ``mf``, the paper's max MF > τ; ``stretch`` or ``lambda_max``, geoal's, calibrated per curve
    on ``reference``; or ``module:ClassName`` of a user's `geoal.decision.Rule`, alone or as a
    mapping with the rule's own parameters. Every built-in rule's statistic is recorded beside
    the deciding one's."""
    reference: ReferenceConfig = ReferenceConfig()
    """The in-distribution curves of the curve-level rules."""
    frames: Annotated[int, Field(ge=2)] = 24
    """Decoded frames per trajectory (spaced as ``frame_spacing`` says): the image strips and
    the smoothness figures (largest angle jump, largest consecutive-frame distance)."""
    frame_spacing: Literal["riemannian", "latent"] = "riemannian"
    """Where along the geodesic the frames are decoded. ``riemannian``: equal arc length under
    the metric G — the geodesic traversed at constant speed, as a geodesic is; frames of a
    movement through data then change equally (a decoder that cross-fades across a gap still
    jumps). ``latent``: equal Euclidean arc length in latent coordinates, which have no
    geometric meaning (a densely packed stretch of data is crossed in one frame); for
    comparison with ``riemannian`` (docs/reports/pendulum.md)."""


# ----------------------------------------------------------------------------- execution


class RunnerConfig(Strict):
    """Where a pool flow's strategy × seed lanes run. Execution only: not part of `digest`, and
    the results do not depend on it as long as ``torch_threads`` is set (numerics depend on the
    thread count)."""

    kind: Literal["sequential", "dask"] = "sequential"
    """``sequential``: one lane at a time in the flow's process. ``dask``: lanes in parallel on
    dask.distributed workers (prefect-dask), one lane at a time per worker process — training
    seeds torch's global RNG, so lanes must not share a process."""
    workers: PositiveInt | None = None
    """Worker processes of the LocalCluster (None: CPU cores // torch threads per worker, at
    least 1). Each worker runs ``torch_threads`` torch threads, or cores // workers when
    ``torch_threads`` is None, so the cores are not oversubscribed."""
    address: str | None = None
    """Scheduler address of an existing Dask cluster (``tcp://host:8786``) instead of a
    LocalCluster; its workers need the same geoal installed, the Prefect API, the MLflow store
    and the output folder (see docs/running.md, "Several hosts")."""


# ----------------------------------------------------------------------------- experiment


class ExperimentConfig(Strict):
    """One experiment run: the experiment and its data, model, training, calibration, the
    active-learning loop's settings and where it runs."""

    name: SafeName
    """Experiment name: the MLflow experiment and the folder ``outputs/<name>/`` (`NAME_RULE`)."""
    seed: int = 0
    """Seed of model initialisation and training (seeded once, at the entry point)."""
    data: Annotated[SerializeAsAny[DataSection], WithJsonSchema(_DATA_SCHEMA)] = Field(
        default_factory=lambda: _data_section({"kind": "toy"}))
    """The experiment (``kind``) and its parameters: its data, and for a stream experiment its
    anchors (see `geoal.experiments`)."""
    model: ModelConfig = ModelConfig()
    """IWAE architecture."""
    train: TrainConfig = TrainConfig()
    """Optimisation."""
    calibration: CalibrationConfig = CalibrationConfig()
    """α calibration."""
    acquisition: AcquisitionConfig = AcquisitionConfig()
    """Pool-based active learning (used by pool experiments: toy, npz)."""
    stream: StreamConfig = StreamConfig()
    """Stream-based active learning (used by stream experiments: pendulum, panda)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where the IWAE trains: ``auto`` — CUDA when torch sees a GPU, else the CPU. The trained
    model comes back to the CPU for calibration, acquisition and geodesics."""
    torch_threads: PositiveInt | None = None
    """torch intra-op threads, set once at the entry point (None: torch's default). Training
    numerics depend on it; results are deterministic per thread count."""
    runner: RunnerConfig = RunnerConfig()
    """Where the lanes run (``geoal run --runner dask``)."""

    @field_validator("data", mode="before")
    @classmethod
    def _experiment(cls, value: object) -> DataSection:
        return _data_section(value)

    @model_validator(mode="after")
    def _x_dim(self) -> ExperimentConfig:
        """``model.x_dim`` None → the experiment's observation dimension (its data's D)."""
        if self.model.x_dim is not None:
            return self
        dim = get_experiment(self.data.kind).observation_dim(self.data)
        if dim is not None:  # None: unreadable data, which the experiment's check names
            # in place (frozen model): pydantic ignores a new instance returned from __init__
            object.__setattr__(self, "model", self.model.model_copy(update={"x_dim": dim}))
        return self

    @model_validator(mode="before")
    @classmethod
    def _moved(cls, tree: object) -> object:
        """One-line migrations for keys of earlier versions."""
        if isinstance(tree, Mapping):
            for path, fix in MOVED.items():
                node: object = tree
                for key in path.split("."):
                    node = node.get(key, _ABSENT) if isinstance(node, Mapping) else _ABSENT
                if node is not _ABSENT:
                    raise ValueError(f"{path} is no longer a config key: {fix}")
        return tree

    def digest(self) -> str:
        """A short, stable hash of what determines the results: the resolved config without
        ``runner`` and ``train.progress_bar`` (for run keys and tags)."""
        return self._hash({})

    def compare_digest(self) -> str:
        """`digest` without ``acquisition.seeds``: runs that differ only in which seeds they ran
        compare like with like (a lane depends on its own seed only), so `geoal compare` pools
        them (a nightly schedule advancing its seeds, `geoal serve --seeds-per-run`)."""
        return self._hash({"acquisition": {"seeds"}})

    def _hash(self, exclude: dict) -> str:
        """12 hex digits of the resolved config without ``runner``, ``train.progress_bar`` and
        ``exclude``."""
        tree = self.model_dump(mode="json", exclude={"runner": True, "train": {"progress_bar"},
                                                     **exclude})
        return hashlib.sha256(json.dumps(tree, sort_keys=True).encode()).hexdigest()[:12]


_ABSENT = object()

MOVED = {
    "flow": "the experiment (data.kind) chooses the loop; delete the line",
    "stream.anchors": "the anchors belong to the pendulum; write them as data.anchors",
    "acquisition.diverse_candidates": "write it as the strategy's own parameter, "
                                      "strategies: [{name: mf_diverse, candidates: 10}]",
    "acquisition.diverse_radius": "write it as the strategy's own parameter, "
                                  "strategies: [{name: mf_diverse, radius: 0.1}]",
    "acquisition.loss_samples": "write it as the strategy's own parameter, "
                                "strategies: [{name: max_loss, samples: 50}]",
}
"""Keys of earlier versions → how to write them now (each a one-line `ConfigError`)."""


# ----------------------------------------------------------------------------- errors


def one_line(err: ValidationError, source: str) -> str:
    """A validation error as one line: the source, the first failing field and its rule."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"] if not str(p).endswith("Config"))
    loc = loc or "(top level)"
    msg = first["msg"].removeprefix("Value error, ")
    got = first.get("input")
    extra = f" (got {got!r})" if first["type"] != "missing" and not isinstance(got, dict) else ""
    more = f"; and {len(err.errors()) - 1} more" if len(err.errors()) > 1 else ""
    if msg.startswith((f"{loc}.", f"{loc}:")):  # the message names its field already
        return f"{source}: {msg}{extra}{more}"
    return f"{source}: {loc}: {msg}{extra}{more}"
