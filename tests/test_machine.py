"""What ran: ``precision: auto`` decided by the measured step times (injected here, so the
verdicts are deterministic), cached per (CPU model, torch version, model shapes); the runtime every run
records; and a run resumed at another resolved precision refused."""

from __future__ import annotations

import json
import math

import pytest
import torch

from geoal import machine, runs
from geoal.config_loader import load_config
from geoal.errors import RunError
from tests.conftest import tiny_config
from tests.test_bad_input import _fails, _snapshot, store  # noqa: F401 — the fixture
from tests.test_runs import _unfinished_run

AVX512_ONLY = "fpu sse sse2 avx avx2 avx512f avx512bw avx512vl avx512_vnni"  # the Xeon
AMX = AVX512_ONLY + " avx512_bf16 amx_bf16 amx_tile"


@pytest.fixture
def cpu(monkeypatch, tmp_path):
    """A pretend CPU: ``cpu(name, flags)`` (flags None: no /proc/cpuinfo) with an empty cache
    folder; returns the list of the probes that run from then on."""
    monkeypatch.setenv("GEOAL_CACHE", str(tmp_path / "cache"))

    def pretend(name: str, flags: str | None, timings: machine.Timings | None = None):
        probes: list[tuple] = []
        info = {"model name": name} if flags is None else {"model name": name, "flags": flags}
        monkeypatch.setattr(machine, "_cpuinfo", lambda: info)

        def probe(model_cfg, batch, k):
            probes.append((model_cfg.encoder_hidden, batch, k))
            if timings is None:
                raise AssertionError("no probe expected")
            return timings

        monkeypatch.setattr(machine, "probe", probe)
        machine.cpu_precision.cache_clear()
        return probes

    yield pretend
    machine.cpu_precision.cache_clear()


def test_the_verdict_needs_bf16_to_be_clearly_faster():
    assert machine.choose(machine.Timings(fp32_ms=3.4, bf16_ms=12.5)) == "32-true"  # emulated
    assert machine.choose(machine.Timings(fp32_ms=10.0, bf16_ms=8.5)) == "32-true"  # 1.18×
    assert machine.choose(machine.Timings(fp32_ms=12.0, bf16_ms=10.0)) == "bf16-mixed"  # 1.2×
    assert machine.choose(machine.Timings(fp32_ms=14.0, bf16_ms=7.0)) == "bf16-mixed"  # AMX


def test_auto_is_float32_on_a_cpu_without_native_bf16_without_measuring(cpu):
    cfg = tiny_config()
    probes = cpu("Intel(R) Xeon(R) CPU @ 2.00GHz", AVX512_ONLY)  # any probe would fail
    assert machine.resolve_precision(cfg, torch.device("cpu")) == "32-true"
    assert probes == []


def _keys(tmp_path) -> list[str]:
    """The cache's keys without their model hash: ``<CPU> | torch <version>``, one per entry."""
    cached = json.loads((tmp_path / "cache" / machine.CACHE_FILE).read_text())
    return sorted(key.rsplit(" | model ", 1)[0] for key in cached)


def test_auto_follows_the_measurement_and_caches_it_per_cpu_and_torch(cpu, tmp_path):
    cfg = tiny_config()
    device = torch.device("cpu")
    probes = cpu("Sapphire Rapids", AMX, machine.Timings(fp32_ms=14.0, bf16_ms=7.0))
    assert machine.resolve_precision(cfg, device) == "bf16-mixed"
    assert probes == [(64, 150, cfg.train.n_importance)]  # the config's own shapes
    (entry,) = json.loads((tmp_path / "cache" / machine.CACHE_FILE).read_text()).values()
    assert entry["precision"] == "bf16-mixed"
    assert entry["native_bf16_flags"] == ["amx_bf16", "avx512_bf16"]
    assert entry["shapes"]["model"]["encoder_hidden"] == 64 and entry["shapes"]["batch"] == 150
    # a new process on the same machine reads the verdict (a probe now would fail)
    probes = cpu("Sapphire Rapids", AMX)
    assert machine.resolve_precision(cfg, device) == "bf16-mixed" and probes == []
    # another CPU model is measured anew: flags claim bf16, the timings say it is slower
    probes = cpu("Cooper Lake", AMX, machine.Timings(fp32_ms=3.4, bf16_ms=12.5))
    assert machine.resolve_precision(cfg, device) == "32-true" and len(probes) == 1
    assert _keys(tmp_path) == [f"Cooper Lake | torch {torch.__version__}",
                               f"Sapphire Rapids | torch {torch.__version__}"]


def test_each_model_is_measured_on_its_own(cpu, tmp_path):
    # measured on one AMD EPYC with AVX512_BF16: the toy model 1.77× faster in bf16-mixed, the
    # pendulum's 1.02× — a verdict of one model must not decide another's
    device = torch.device("cpu")
    toy = tiny_config()
    other = toy.model_copy(update={"model": toy.model.model_copy(update={"encoder_hidden": 32})})
    probes = cpu("AMD EPYC", "avx512f avx512_bf16", machine.Timings(fp32_ms=29.3, bf16_ms=16.6))
    assert machine.resolve_precision(toy, device) == "bf16-mixed" and len(probes) == 1
    probes = cpu("AMD EPYC", "avx512f avx512_bf16", machine.Timings(fp32_ms=22.5, bf16_ms=22.0))
    assert machine.resolve_precision(other, device) == "32-true" and len(probes) == 1
    assert probes == [(32, 150, other.train.n_importance)]
    probes = cpu("AMD EPYC", "avx512f avx512_bf16")  # both cached now: no probe
    assert machine.resolve_precision(toy, device) == "bf16-mixed"
    assert machine.resolve_precision(other, device) == "32-true" and probes == []
    assert _keys(tmp_path) == [f"AMD EPYC | torch {torch.__version__}"] * 2


def test_a_probe_that_fails_falls_back_to_float32_uncached(cpu, monkeypatch, tmp_path, caplog):
    cpu("Sapphire Rapids", AMX)

    def broken(model_cfg, batch, k):
        raise RuntimeError("the precision probe failed: killed")

    monkeypatch.setattr(machine, "probe", broken)
    machine.log.addHandler(caplog.handler)  # geoal's logger may not propagate (configure_logging)
    try:
        assert machine.resolve_precision(tiny_config(), torch.device("cpu")) == "32-true"
    finally:
        machine.log.removeHandler(caplog.handler)
    assert "the precision probe failed: killed" in caplog.text
    assert not (tmp_path / "cache" / machine.CACHE_FILE).exists()


def test_unknown_flags_are_measured(cpu):
    probes = cpu("some arm64 machine", None, machine.Timings(fp32_ms=5.0, bf16_ms=6.0))
    assert machine.resolve_precision(tiny_config(), torch.device("cpu")) == "32-true"
    assert len(probes) == 1


def test_an_explicit_precision_is_never_measured(cpu):
    cpu("Sapphire Rapids", AMX)  # a probe would fail
    for setting in ("32-true", "bf16-mixed"):
        assert machine.resolve_precision(tiny_config(precision=setting)) == setting


def test_the_probe_measures_both_precisions_in_a_child_process():
    """A batch smaller than the RBF centres (the pendulum's 64 against 256) is measured too."""
    model = tiny_config().model.model_copy(update={"x_dim": 2})
    t = machine.probe(model, batch=model.n_centres // 2, k=2)
    assert all(math.isfinite(v) and v > 0 for v in (t.fp32_ms, t.bf16_ms))


def test_the_runtime_tags_name_what_ran(cpu):
    cpu("Sapphire Rapids", AMX, machine.Timings(fp32_ms=14.0, bf16_ms=7.0))
    cfg = load_config("configs/toy-quick.yaml", ["torch_threads=1", "device=cpu"])
    tags = machine.runtime_tags(cfg)
    assert tags["runtime.precision"] == "bf16-mixed" and tags["runtime.device"] == "cpu"
    assert tags["runtime.torch"] == torch.__version__ and tags["runtime.torch_threads"] == "1"
    assert tags["runtime.cpu"] == "Sapphire Rapids"
    assert tags["runtime.native_bf16"] == "amx_bf16, avx512_bf16"
    assert tags["runtime.cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert {"runtime.lightning", "runtime.mlflow", "runtime.prefect"} <= set(tags)
    assert "not installed" not in tags.values()


def test_a_run_resumed_at_another_precision_is_refused_in_one_line(store, capsys):  # noqa: F811
    tmp_path, tracker = store
    cfg = load_config("configs/toy-quick.yaml")
    here = machine.resolved(cfg)
    other = {**here, "precision": "bf16-mixed" if here["precision"] == "32-true" else "32-true"}
    _, run = _unfinished_run(tracker, runs.code_version(), other)
    before = _snapshot(tmp_path, tracker)
    line = _fails(capsys, ["run", "configs/toy-quick.yaml"],
                  f"was made by precision {other['precision']} on cpu, this is precision "
                  f"{here['precision']} on cpu")
    assert "--fresh" in line and "--resume-other-version" in line
    assert _snapshot(tmp_path, tracker) == before
    root, key = run.path.parent, runs.run_key(cfg)
    with pytest.raises(RunError, match="made by precision"):
        runs.claim(root, key, tracker.uri, runtime=here)
    assert runs.claim(root, key, tracker.uri, other_version="new", runtime=here) is None
    again = runs.claim(root, key, tracker.uri, other_version="continue", runtime=here)
    assert again is not None and again.path == run.path
    again.release()
    # the same precision continues
    rec = json.loads((run.path / runs.RUN_FILE).read_text())
    rec["runtime"] = here
    (run.path / runs.RUN_FILE).write_text(json.dumps(rec))
    same = runs.claim(root, key, tracker.uri, runtime=here)
    assert same is not None and same.path == run.path
    same.release()
