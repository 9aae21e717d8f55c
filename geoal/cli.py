"""The ``geoal`` command.

    geoal demo CONFIG [--set a.b=value ...] [--out DIR]   train the toy model, write figures
    geoal ui [--port N]                                   MLflow UI on the project's store

Bad input (config, data, model file) gives one line on stderr naming the cause and the fix, exit
status 2, no traceback, and nothing written.
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
from pathlib import Path

import geoal  # noqa: F401 — applies the offline defaults before anything else is imported
from geoal import settings
from geoal.config import ConfigError, ExperimentConfig, load_config
from geoal.data import DataError, Dataset, load_npz, make_toy
from geoal.model import CalibrationError, CheckpointError

USER_ERRORS = (ConfigError, DataError, CheckpointError, CalibrationError)


def load_dataset(cfg: ExperimentConfig) -> Dataset:
    """The data set a config names (toy or a user's .npz), checked against the model."""
    data = cfg.data
    if data.kind == "toy":
        if cfg.model.x_dim != 2:
            raise ConfigError(f"model.x_dim: the toy data have D = 2, got {cfg.model.x_dim}")
        return make_toy(data.n_train, data.n_test, data.n_pool, data.noise, data.seed)
    if data.kind == "npz":
        return load_npz(data.path, x_dim=cfg.model.x_dim)
    raise ConfigError(f"data.kind: '{data.kind}' data are not available to this command")


def _demo(args: argparse.Namespace) -> int:
    from geoal.demo import run_demo  # heavy imports (torch, lightning) only when needed

    cfg = load_config(args.config, args.set)
    dataset = load_dataset(cfg)
    out = Path(args.out) if args.out else settings.OUTPUTS_DIR / cfg.name
    run_demo(cfg, dataset, out)
    return 0


def _ui(args: argparse.Namespace) -> int:
    uri = settings.mlflow_tracking_uri()
    print(f"MLflow UI for {uri} on http://127.0.0.1:{args.port} (Ctrl-C to stop)")
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(args.port)]
    if uri.startswith("sqlite:///") and "MLFLOW_TRACKING_URI" not in __import__("os").environ:
        settings.MLRUNS_DIR.mkdir(exist_ok=True)
        cmd += ["--default-artifact-root", settings.mlflow_artifact_root()]
    return subprocess.call(cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="geoal", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="train the toy model and write its figures")
    demo.add_argument("config", help="experiment YAML, e.g. configs/toy-quick.yaml")
    demo.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="override a config value, e.g. --set train.lr=1e-3 (repeatable)")
    demo.add_argument("--out", help="output folder (default: outputs/<config name>)")
    demo.set_defaults(func=_demo)
    ui = sub.add_parser("ui", help="open the MLflow UI on the project's store")
    ui.add_argument("--port", type=int, default=5000)
    ui.set_defaults(func=_ui)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as err:
        print(f"geoal: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
