"""The machine a run runs on: its device, the training precision ``auto`` resolves to, and the
record of what ran (versions, CPU, threads) that every run logs.

``train.precision: auto`` is decided by measurement, not by a capability flag: oneDNN reports
bf16 support on any AVX-512 CPU and then *emulates* it (measured on an AVX-512 Xeon without
AMX or AVX512_BF16: a 750×512 @ 512×512 matmul 3.6× slower in bf16 than in float32). The first
run on a machine times one training step of the model's own shapes — forward and backward of
the IWAE bound, in float32 and under bf16 autocast — and picks ``bf16-mixed`` only where it is
at least `BF16_SPEED_UP` × faster. The verdict is cached per (CPU model, torch version, model
and batch shapes) in `cache_dir`, so every later run, Dask worker and resume of that config on
that machine resolves the same way. The shapes belong in the key: on one CPU the verdict differs
between models (an AMD EPYC with AVX512_BF16: bf16-mixed 1.77× faster on the toy model, 1.02× on
the pendulum's, docs/speed.md).
A CPU whose flags show no bf16 hardware at all (`NATIVE_BF16_FLAGS`) is float32 without a
measurement: there bf16 can only be emulated, and one emulated step takes 0.5–1 s (measured on an
AVX2 EPYC: 14× float32's), longer than the probe should.

The measurement runs in a child process: a torch kernel in the flow's long-lived main thread
makes training in task threads 3–4× slower on 2 cores (two OpenMP teams; see
docs/ARCHITECTURE.md, stack facts), and a fresh process measures without the parent's state.

Imports torch only (and pydantic through `geoal.config`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import platform
import subprocess
import sys
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import torch

from geoal.atomic import write_text
from geoal.config import ExperimentConfig, ModelConfig
from geoal.errors import ConfigError

log = logging.getLogger(__name__)

BF16_SPEED_UP = 1.2
"""bf16-mixed is chosen only when its training step is at least this many times faster."""

NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
"""CPU flags (``/proc/cpuinfo``) of hardware bf16 multiplies; recorded beside the measurement."""

CACHE_FILE = "precision.json"


def cache_dir() -> Path:
    """geoal's cache folder: ``GEOAL_CACHE``, else ``$XDG_CACHE_HOME/geoal``, else
    ``~/.cache/geoal``."""
    if path := os.environ.get("GEOAL_CACHE"):
        return Path(path)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "geoal"


# ----------------------------------------------------------------------------- the CPU


@functools.cache
def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in text.split("\n\n")[0].splitlines():
        key, _, value = line.partition(":")
        fields[key.strip()] = value.strip()
    return fields


def cpu_model() -> str:
    """The CPU's model name (``AMD EPYC``, ``Intel(R) Xeon(R) CPU @ 2.00GHz``)."""
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()


def native_bf16_flags() -> list[str] | None:
    """Which of `NATIVE_BF16_FLAGS` the CPU reports (empty: bf16 would be emulated; None: the
    flags are unknown, no ``/proc/cpuinfo``)."""
    if "flags" not in _cpuinfo():
        return None
    flags = set(_cpuinfo()["flags"].split())
    return [f for f in NATIVE_BF16_FLAGS if f in flags]


# ----------------------------------------------------------------------------- the probe


@dataclass(frozen=True)
class Timings:
    """One training step (forward + backward of the bound) of the probe's model, each precision.

    Attributes:
        fp32_ms: best of the timed steps in float32, milliseconds.
        bf16_ms: best of the timed steps under bf16 autocast (``bf16-mixed``), milliseconds.
    """

    fp32_ms: float
    bf16_ms: float

    @property
    def speed_up(self) -> float:
        """float32's step time over bf16's (> 1: bf16 is faster)."""
        return self.fp32_ms / self.bf16_ms


def choose(timings: Timings) -> str:
    """The precision ``auto`` resolves to on a CPU with these step timings: ``bf16-mixed`` when
    it is at least `BF16_SPEED_UP` × faster than float32, else ``32-true``."""
    return "bf16-mixed" if timings.speed_up >= BF16_SPEED_UP else "32-true"


def probe(model_cfg: ModelConfig, batch: int, k: int) -> Timings:
    """`geoal.model.probe.measure` in a child process (no torch kernel in this one).

    Raises:
        RuntimeError: the child failed (its stderr's last line).
    """
    args = json.dumps({"model": model_cfg.model_dump(mode="json"), "batch": batch, "k": k})
    done = subprocess.run([sys.executable, "-m", "geoal.model.probe", args], capture_output=True,
                          text=True, timeout=300)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"the precision probe failed: {last}")
    return Timings(**json.loads(done.stdout.strip().splitlines()[-1]))


def _shapes(model_cfg: ModelConfig, batch: int, k: int) -> dict:
    """What the probe's step depends on: the whole model config, the batch and K."""
    return {"model": model_cfg.model_dump(mode="json"), "batch": batch, "k": k}


def _cache_key(shapes: dict) -> str:
    """``<CPU model> | torch <version> | model <hash of the shapes>``."""
    digest = hashlib.sha1(json.dumps(shapes, sort_keys=True).encode()).hexdigest()[:12]
    return f"{cpu_model()} | torch {torch.__version__} | model {digest}"


def _read_cache() -> dict:
    try:
        return json.loads((cache_dir() / CACHE_FILE).read_text())
    except (OSError, ValueError):
        return {}


def _write_cache(entries: dict) -> None:
    """Atomically (`geoal.atomic.write_text`); a cache that can't be written is measured again
    next time, with a warning."""
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_text(folder / CACHE_FILE, json.dumps(entries, indent=2, sort_keys=True))
    except OSError as err:  # DiskError included
        log.warning("could not cache the precision verdict in %s (%s); it is measured again "
                    "next run", folder, err)


@functools.cache
def cpu_precision(model_cfg: ModelConfig, batch: int, k: int) -> str:
    """``auto`` on the CPU: float32 where the CPU has no bf16 hardware (`native_bf16_flags`
    empty), else the cached verdict for this (CPU model, torch version, shapes), or a `probe`
    with these shapes whose verdict is cached. Logs the verdict once per process, in one line."""
    if native_bf16_flags() == []:
        log.info("precision auto → 32-true on %s: no native bf16 (none of the CPU flags %s; "
                 "bf16 would be emulated)", cpu_model(), ", ".join(NATIVE_BF16_FLAGS))
        return "32-true"
    shapes = _shapes(model_cfg, batch, k)
    key = _cache_key(shapes)
    entries = _read_cache()
    entry = entries.get(key)
    if entry is None:
        try:
            timings = probe(model_cfg, batch, k)
        except (RuntimeError, subprocess.TimeoutExpired) as err:  # float32 is always correct
            log.warning("precision auto → 32-true on %s: %s (not cached; set "
                        "train.precision to skip the probe)", cpu_model(), err)
            return "32-true"
        entry = {**asdict(timings), "precision": choose(timings),
                 "native_bf16_flags": native_bf16_flags(), "shapes": shapes}
        entries[key] = entry
        _write_cache(entries)
        how = "measured now"
    else:
        how = "measured earlier"
    flags = ", ".join(entry.get("native_bf16_flags") or []) or "CPU flags unknown"
    log.info("precision auto → %s on %s (%s): a training step takes %.1f ms in float32, %.1f ms "
             "in bf16-mixed (%.2f×; bf16 needs ≥ %.1f×), %s, cached in %s",
             entry["precision"], cpu_model(), flags, entry["fp32_ms"], entry["bf16_ms"],
             entry["fp32_ms"] / entry["bf16_ms"], BF16_SPEED_UP, how, cache_dir() / CACHE_FILE)
    return entry["precision"]


# ----------------------------------------------------------------------------- resolution


def resolve_device(setting: str) -> torch.device:
    """``ExperimentConfig.device`` resolved: ``auto`` is CUDA when torch sees a GPU, else CPU.

    Raises:
        ConfigError: ``cuda`` asked for where torch sees no CUDA device.
    """
    if setting == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda, but torch sees no CUDA device (a CPU build of torch, "
                          "or no GPU); set device: auto or cpu")
    if setting == "auto":
        setting = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(setting)


def resolve_precision(cfg: ExperimentConfig, device: torch.device | None = None) -> str:
    """``cfg.train.precision`` resolved to a Lightning precision string: as given, or for
    ``auto`` ``bf16-mixed`` on a CUDA device that supports it and, on the CPU, the measured
    verdict (`cpu_precision`, with the config's model and batch shapes)."""
    setting = cfg.train.precision
    if setting != "auto":
        return setting
    device = device or resolve_device(cfg.device)
    if device.type == "cuda":
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "32-true"
    return cpu_precision(cfg.model, cfg.train.batch_size, cfg.train.n_importance)


def resolved(cfg: ExperimentConfig) -> dict[str, str]:
    """What a run's numbers depend on beyond its config: the resolved ``precision`` and
    ``device``. A run resumed where these resolve differently is refused (`geoal.runs`)."""
    device = resolve_device(cfg.device)
    return {"precision": resolve_precision(cfg, device), "device": device.type}


def runtime_tags(cfg: ExperimentConfig, runtime: dict[str, str] | None = None) -> dict[str, str]:
    """What ran, as MLflow tags (``runtime.*``): the resolved precision and device (``runtime``,
    `resolved` of ``cfg`` when not given), the versions of torch, lightning, mlflow and prefect,
    the CPU model and torch's CPU capability (or the GPU's name), and the torch thread count.
    Reads no torch kernel."""
    tags = {f"runtime.{k}": v for k, v in (runtime or resolved(cfg)).items()}
    for package in ("torch", "lightning", "mlflow", "prefect"):
        try:
            tags[f"runtime.{package}"] = metadata.version(package)
        except metadata.PackageNotFoundError:
            tags[f"runtime.{package}"] = "not installed"
    tags["runtime.cpu"] = cpu_model()
    tags["runtime.cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    flags = native_bf16_flags()
    tags["runtime.native_bf16"] = "unknown" if flags is None else ", ".join(flags) or "none"
    if tags["runtime.device"] == "cuda":
        tags["runtime.gpu"] = torch.cuda.get_device_name()
    tags["runtime.torch_threads"] = str(cfg.torch_threads or torch.get_num_threads())
    return tags
