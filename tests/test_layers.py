"""The layering docs/ARCHITECTURE.md promises: the math and the model import no orchestration,
and loading a config imports no experiment it does not name.

Each check imports into a process of its own: one interpreter imports what every check shares
(torch, numpy, pydantic), then forks a child per check, which imports the module under test and
reports what ``sys.modules`` holds — the isolation of a fresh interpreter for each check, at the
cost of one start-up."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("lightning", "mlflow", "prefect", "mujoco")

CHECKS = {
    "geoal.geometry": "import geoal.geometry",
    "geoal.acquisition": "import geoal.acquisition",
    "geoal.experiments": "import geoal.experiments",
    "geoal.model": "import geoal.model",
    "a config": "from geoal.config import load_config\n"
                "load_config('configs/toy-quick.yaml')\n"
                "assert 'geoal.experiments.toy' in sys.modules\n"
                "assert 'geoal.experiments.panda' not in sys.modules\n"
                "assert 'geoal.experiments.pendulum' not in sys.modules",
}

_FORKS = """
import json, os, sys
import numpy, pydantic, torch  # shared by every check, none of them orchestration
checks = json.loads(sys.argv[1])
out = {}
for name, code in checks.items():
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: one check, its modules to the pipe
        os.close(read)
        try:
            exec(code, {"sys": sys})
            result = sorted({m.split('.')[0] for m in sys.modules})
        except BaseException as err:
            result = {"error": repr(err)}
        os.write(write, json.dumps(result).encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as f:
        out[name] = json.loads(f.read())
    os.waitpid(pid, 0)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def modules_after() -> dict[str, set[str]]:
    """Check name → the top-level modules loaded after it ran (in a fresh child process)."""
    done = subprocess.run([sys.executable, "-c", _FORKS, json.dumps(CHECKS)], capture_output=True,
                          text=True, timeout=120, check=True)
    out = json.loads(done.stdout.strip().splitlines()[-1])
    errors = {k: v["error"] for k, v in out.items() if isinstance(v, dict)}
    assert not errors, errors
    return {k: set(v) for k, v in out.items()}


@pytest.mark.parametrize("module", ["geoal.geometry", "geoal.acquisition", "geoal.experiments",
                                    "geoal.model"])
def test_math_model_and_registry_import_no_orchestration(modules_after, module):
    assert not modules_after[module] & set(HEAVY)


def test_a_config_imports_only_the_experiment_it_names(modules_after):
    assert not modules_after["a config"] & set(HEAVY)
