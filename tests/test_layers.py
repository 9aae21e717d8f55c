"""The layering docs/ARCHITECTURE.md promises: the math imports no orchestration, and loading a
config imports no experiment it does not name."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("lightning", "mlflow", "prefect", "mujoco")


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys, json\n"
                          "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"],
                         capture_output=True, text=True, timeout=120, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("module", ["geoal.geometry", "geoal.acquisition", "geoal.experiments"])
def test_math_and_registry_import_no_orchestration(module):
    assert not _modules_after(f"import {module}") & set(HEAVY)


def test_a_config_imports_only_the_experiment_it_names():
    loaded = _modules_after("from geoal.config import load_config\n"
                            "load_config('configs/toy-quick.yaml')\n"
                            "import sys\n"
                            "assert 'geoal.experiments.toy' in sys.modules\n"
                            "assert 'geoal.experiments.panda' not in sys.modules\n"
                            "assert 'geoal.experiments.pendulum' not in sys.modules")
    assert not loaded & set(HEAVY)
