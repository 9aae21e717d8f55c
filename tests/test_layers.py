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
    "a config": "from geoal.config_loader import load_config\n"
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


# ---------------------------------------------------------------- the import order, statically

import ast  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("geoal.model", "geoal.geometry", "geoal.data", "geoal.tracking")  # units with their submodules


def import_order(doc: Path = ROOT / "docs" / "ARCHITECTURE.md") -> list[list[str]]:
    """The "Import order" block of docs/ARCHITECTURE.md: units per line, top first."""
    text = doc.read_text().split("## Import order", 1)[1]
    block = text.split("```", 2)[1]
    return [line.split() for line in block.strip().splitlines() if line.strip()]


def modules(root: Path, tops: tuple[str, ...] = ("geoal", "flows")) -> dict[str, Path]:
    """Dotted name → file of every module under ``root/<top>``."""
    out = {}
    for top in tops:
        for path in sorted((root / top).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def unit_of(name: str, units: set[str]) -> str | None:
    """The unit a module belongs to: itself, or the package of `PACKAGES` / ``flows`` above it."""
    for package in (*PACKAGES, "flows"):
        if name == package or name.startswith(package + "."):
            return package if package in units else None
    return name if name in units else None


def imports_of(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The known modules ``name`` imports anywhere in its syntax tree (functions included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, *([node.module] if node.module else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import geoal.model.iwae` → that module
                target = target.rpartition(".")[0]
            if target:
                out.add(target)
    return out


def upward_imports(root: Path, order: list[list[str]], tops=("geoal", "flows")) -> list[str]:
    """Every import that points up (or sideways) ``order``, as "a → b (line i → line j)", and
    every module no line names."""
    level = {u: i for i, line in enumerate(order) for u in line}
    known = modules(root, tops)
    bad = []
    for name, path in known.items():
        unit = unit_of(name, set(level))
        if unit is None:
            bad.append(f"{name}: in no line of the import order")
            continue
        for target in imports_of(name, path, known):
            other = unit_of(target, set(level))
            if other is not None and other != unit and level[other] <= level[unit]:
                bad.append(f"{name} → {target} (line {level[unit] + 1} → line {level[other] + 1})")
    return sorted(bad)


def test_every_import_points_down_the_documented_order():
    assert upward_imports(ROOT, import_order()) == []


def test_the_order_check_finds_an_upward_import_inside_a_function(tmp_path):
    """The check itself, on a package with the shape of the old config ↔ experiments cycle:
    config imports the registry of the experiments (inside a function), which import config."""
    pkg = tmp_path / "geoal"
    (pkg / "experiments").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "config.py").write_text("def f():\n    from geoal.experiments import get\n")
    (pkg / "experiments" / "__init__.py").write_text("from geoal.experiments.base import get\n")
    (pkg / "experiments" / "base.py").write_text("from geoal import config\nget = 1\n")
    order = [["geoal.experiments"], ["geoal.experiments.base"], ["geoal.config"], ["geoal"]]
    assert upward_imports(tmp_path, order, tops=("geoal",)) == [
        "geoal.config → geoal.experiments (line 3 → line 1)"]
    (pkg / "stray.py").write_text("")
    assert "geoal.stray: in no line of the import order" in upward_imports(tmp_path, order, ("geoal",))
