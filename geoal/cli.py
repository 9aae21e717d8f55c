"""The ``geoal`` command.

    geoal run CONFIG [--set a.b=value ...]                run the flow the config names
    geoal demo CONFIG [--set a.b=value ...] [--out DIR]   train one toy model, write its figures
    geoal ui [--port N]                                   MLflow UI on the project's store

Bad input (config, data, model file) gives one line on stderr naming the cause and the fix, exit
status 2, no traceback, and nothing written.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

import geoal  # noqa: F401 — applies the offline defaults before anything else is imported
from geoal import report, settings
from geoal.config import ConfigError, load_config
from geoal.data import DataError, load_dataset
from geoal.model import CalibrationError, CheckpointError

USER_ERRORS = (ConfigError, DataError, CheckpointError, CalibrationError)
log = logging.getLogger("geoal")


def _demo(args: argparse.Namespace) -> int:
    from geoal.demo import run_demo  # heavy imports (torch, lightning) only when needed

    cfg = load_config(args.config, args.set)
    dataset = load_dataset(cfg)
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    out = Path(args.out) if args.out else settings.OUTPUTS_DIR / cfg.name
    run_demo(cfg, dataset, out)
    return 0


FLOWS = {"pool": "flows.pool:pool_active_learning", "pendulum": "flows.pendulum:pendulum_stream",
         "panda": "flows.panda:panda_stream"}
"""Flows by the config's ``flow`` field."""


def _run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.set)
    if cfg.flow == "pool":  # bad data, strategies or budget fail here, before Prefect or MLflow start
        from geoal.pool import check_run

        check_run(cfg, load_dataset(cfg))
    if cfg.flow == "pendulum":
        from geoal.data.pendulum import check_pendulum

        check_pendulum(cfg)
    if cfg.flow == "panda":
        from geoal.data.panda import check_panda

        check_panda(cfg)
    module, _, name = FLOWS[cfg.flow].partition(":")
    flow_fn = getattr(importlib.import_module(module), name)
    if not os.environ.get("PREFECT_API_URL"):
        log.info("starting Prefect's temporary local API (about 10 s; set PREFECT_API_URL to use a server)")
    result = flow_fn(cfg.model_dump(mode="json"))
    print()
    if "comparison" in result:
        table = pd.DataFrame(result["comparison"])
        cols = [c for c in ("strategy", "seeds", "final_mean", "final_std", "auc_mean", "auc_std",
                            "auc_ratio_random", "wins_random") if c in table]
    else:  # a stream flow: one row per (round, trajectory)
        table = pd.DataFrame(result["trajectories"])
        cols = [c for c in ("round", "pair", "max_mf_over_tau", "exceeds", "max_angle_jump",
                            "max_frame_distance", "contacts", "penetration", "jerk", "path_length",
                            "dist_to_demos") if c in table]
    print(report.markdown(table[cols]))
    print(f"\nparent run {result['parent_run_id']} (experiment '{cfg.name}', "
          f"store {settings.mlflow_tracking_uri()})")
    print(f"files: {result['out']}")
    print("open the comparison: make ui   (or: geoal ui), then http://127.0.0.1:5000")
    return 0


def _ui(args: argparse.Namespace) -> int:
    uri = settings.mlflow_tracking_uri()
    print(f"MLflow UI for {uri} on http://127.0.0.1:{args.port} (Ctrl-C to stop)")
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(args.port)]
    if uri.startswith("sqlite:///") and "MLFLOW_TRACKING_URI" not in os.environ:
        settings.MLRUNS_DIR.mkdir(exist_ok=True)
        cmd += ["--default-artifact-root", settings.mlflow_artifact_root()]
    return subprocess.call(cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="geoal", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the flow a config names (e.g. the toy comparison)")
    run.add_argument("config", help="experiment YAML, e.g. configs/toy-quick.yaml")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config value, e.g. --set acquisition.k=5 (repeatable)")
    run.set_defaults(func=_run)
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


def _logging() -> None:
    """geoal's progress lines on stderr; other libraries' INFO chatter stays off."""
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("geoal")
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    root.propagate = False
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")  # before prefect is imported


def main(argv: list[str] | None = None) -> int:
    _logging()
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as err:
        print(f"geoal: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
