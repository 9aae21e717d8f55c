"""The ``geoal`` command.

    geoal run CONFIG [--set a.b=value ...] [--runner dask] [--fresh | --resume-other-version]
                     [--register NAME]
                                                          run the config's experiment through
                                                          its loop's flow (a rerun after a
                                                          crash continues it)
    geoal demo CONFIG [--set a.b=value ...] [--out DIR]   train one toy model, write its figures
    geoal server [--port 4200]                            a Prefect server (schedules need one)
    geoal serve CONFIG (--cron EXPR | --interval S) [--seeds-per-run N]
                                                          rerun a config on a schedule
    geoal compare [EXPERIMENT] [--all]                    strategies over all finished runs (MLflow),
                                                          a table per distinct config
    geoal demonstrate RUN_ID --pair A2A3 --file F.npz     answer a stream run waiting for a person
    geoal ui [--port N]                                   MLflow UI on the project's store

Bad input (config, data, model file) gives one line on stderr naming the cause and the fix, exit
status 2, no traceback, and nothing written: every `geoal.errors.GeoalError`. SIGTERM and Ctrl-C
stop a run within a training step (`geoal.stop`): its MLflow runs end as KILLED, its lock is
released, its files are kept, and the same command continues it (exit status 143 / 130). Nothing here is
experiment-specific: the experiment (`geoal.experiments`) checks itself and picks its loop.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import geoal  # noqa: F401 — applies the offline defaults before anything else is imported
from geoal import prefect_api, report, settings, stop
from geoal.config_loader import load_config
from geoal.errors import ConfigError, GeoalError, ServerError
from geoal.experiments import PoolExperiment, experiment
from geoal.tracking import check_model_name, check_store

# geoal.runs and geoal.store import torch and Lightning (≈ 4 s): imported where a command needs
# them, so that `geoal compare` and `geoal ui` start fast.

log = logging.getLogger("geoal")


def _demo(args: argparse.Namespace) -> int:
    from geoal.demo import run_demo  # heavy imports (torch, lightning) only when needed

    cfg = load_config(args.config, args.set)
    exp = experiment(cfg)
    if not isinstance(exp, PoolExperiment):
        raise ConfigError(f"data.kind: the demo trains on a pool experiment's training set "
                          f"(toy, npz), got '{cfg.data.kind}'; run it with geoal run")
    dataset = exp.dataset()
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    out = Path(args.out) if args.out else settings.OUTPUTS_DIR / cfg.name
    run_demo(cfg, dataset, out)
    return 0


FLOWS = {"pool": ("pool", "pool_active_learning"), "stream": ("stream", "stream_active_learning")}
"""The flow of each loop (`geoal.experiments.Experiment.loop`): (module of `flows`, name)."""


def _flows(module: str):
    """``flows.<module>``: the one way the CLI reaches the Prefect wiring (`flows/`, the layer
    above the library, which the library never imports), imported when a command needs it."""
    return importlib.import_module(f"flows.{module}")


def _runner_overrides(args: argparse.Namespace) -> list[str]:
    """--runner / --workers / --dask-address as config overrides (they are config fields)."""
    out = []
    if args.runner:
        out.append(f"runner.kind={args.runner}")
    if args.workers:
        out.append(f"runner.workers={args.workers}")
    if args.dask_address:
        out += ["runner.kind=dask", f"runner.address={args.dask_address}"]
    return out


def _check(cfg, fresh: bool, other_version: str = "refuse") -> None:
    """Everything a run can reject before Prefect or MLflow start: the experiment's own checks
    (data, strategies, budget, model shape), the tracking store, the checkpoints of an
    unfinished run to continue."""
    from geoal import machine, runs
    from geoal.store import contained

    machine.resolve_device(cfg.device)
    experiment(cfg).check()
    if cfg.runner.kind == "dask" and cfg.runner.address:
        check_scheduler(cfg.runner.address)
    uri = settings.mlflow_tracking_uri()
    check_store(uri)
    runtime = machine.resolved(cfg)  # the first run on a machine measures its precision here
    root = contained(settings.OUTPUTS_DIR, cfg.name)
    if not fresh and (earlier := runs.precheck(root, runs.run_key(cfg), uri, other_version,
                                               runtime)):
        log.info("continuing the unfinished run in %s (--fresh starts a new one)", earlier)


def check_scheduler(address: str, timeout: float = 3.0) -> None:
    """A Dask scheduler must listen at ``address`` (``tcp://host:port``) before a run is
    started on it: a TCP connection within ``timeout`` seconds.

    Raises:
        ConfigError: a malformed address, or nothing listening there (one line, the fix).
    """
    import socket
    from urllib.parse import urlparse

    parsed = urlparse(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parsed.hostname, parsed.port
    except ValueError:
        host = port = None
    if parsed.scheme not in ("tcp", "tls") or not host or not port:
        raise ConfigError(f"runner.address {address!r}: not a Dask scheduler address; give "
                          "tcp://HOST:PORT, e.g. --dask-address tcp://127.0.0.1:8786")
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as err:
        raise ConfigError(f"runner.address {address}: no Dask scheduler answers there "
                          f"({err.strerror or err}); start one (dask scheduler --port {port}) or "
                          "drop --dask-address to run on a LocalCluster") from None


def _flow(cfg):
    """The Prefect flow that runs ``cfg``'s experiment."""
    module, name = FLOWS[experiment(cfg).loop]
    return getattr(_flows(module), name)


def _prefect_call(flow_fn, *args, **kwargs):
    """Call a flow; a Prefect API that stops answering during it (after its client's retries,
    about 3 minutes) becomes a `ServerError` saying how to continue."""
    import httpx
    from prefect.exceptions import PrefectHTTPStatusError

    try:
        return flow_fn(*args, **kwargs)
    except (httpx.TransportError, PrefectHTTPStatusError) as err:
        if stop.requested():  # interrupted first (Ctrl-C also reaches a server in the terminal)
            raise KeyboardInterrupt from None
        api = os.environ.get("PREFECT_API_URL")
        raise ServerError(
            f"the Prefect API at {api} stopped answering during the run ({err or type(err).__name__}); its "
            "files are kept and its MLflow runs marked FAILED: start the server again (geoal "
            "server) and rerun the same command to continue it (finished rounds are kept)"
        ) from None


def _run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, [*args.set, *_runner_overrides(args)])
    if args.fresh and args.resume_other_version:
        raise ConfigError("run: --fresh starts a new run and --resume-other-version continues one; "
                          "give one of them")
    other_version = "continue" if args.resume_other_version else "refuse"
    if args.register is not None:
        check_model_name(args.register)
    _check(cfg, args.fresh, other_version)
    with contextlib.ExitStack() as stack:
        if not os.environ.get("PREFECT_API_URL"):  # before Prefect is imported (_flow)
            log.info("starting a temporary Prefect API (a few seconds; set PREFECT_API_URL "
                     "to use a server)")
            stack.enter_context(prefect_api.temporary_api())
        result = _prefect_call(_flow(cfg), cfg, fresh=args.fresh,
                               other_version=other_version, register_as=args.register)
    from geoal.tracking import experiment_url

    uri = settings.mlflow_tracking_uri()
    print()
    print(report.markdown(result.table()))
    print(f"\n{result.headline}")
    print(f"parent run {result.parent_run_id} (experiment '{cfg.name}', store {uri})")
    if result.registered:
        print(f"registered: {result.registered} (mlflow.pytorch.load_model('models:/"
              f"{args.register}@best'))")
    print(f"files: {result.out}")
    local = "" if uri.startswith(("http://", "https://")) else "start the UI (geoal ui), then "
    print(f"open the comparison: {local}{experiment_url(uri, result.experiment_id)}")
    return 0


def _server(args: argparse.Namespace) -> int:
    """``prefect server start`` on 127.0.0.1 (``--host`` to serve other hosts), analytics off,
    state under the project's PREFECT_HOME (set by `geoal.settings`)."""
    print(f"Prefect server on http://{args.host}:{args.port} (state in {os.environ['PREFECT_HOME']}; "
          f"Ctrl-C to stop). In another terminal: geoal serve CONFIG --interval SECONDS")
    cmd = [prefect_api.prefect_command(), "server", "start", "--host", args.host,
           "--port", str(args.port), "--analytics-off"]
    # The UI finds its API through the server's settings, not the command's --port (measured:
    # with --port 4333 the UI called 127.0.0.1:4200 and showed "Can't connect to Server API").
    ui_host = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    env = {**os.environ, "PREFECT_SERVER_API_HOST": args.host, "PREFECT_SERVER_API_PORT": str(args.port)}
    env.setdefault("PREFECT_UI_API_URL", f"http://{ui_host}:{args.port}/api")
    return subprocess.call(cmd, env=env)


def _serve(args: argparse.Namespace) -> int:
    """A Prefect deployment of the config's flow with the schedule, served until Ctrl-C. Each
    scheduled run is a `geoal run` of the config: it continues an unfinished run of it, else
    starts a new one."""
    if (args.cron is None) == (args.interval is None):
        raise ConfigError("serve: give exactly one schedule, --cron '0 3 * * *' or --interval SECONDS")
    if args.interval is not None and args.interval <= 0:
        raise ConfigError(f"serve: --interval must be a positive number of seconds, got {args.interval}")
    cfg = load_config(args.config, [*args.set, *_runner_overrides(args)])
    _check(cfg, fresh=True)  # an unfinished run's checkpoints are checked when a scheduled run starts
    api = os.environ.get("PREFECT_API_URL") or prefect_api.DEFAULT_PREFECT_API
    prefect_api.check_server(api)
    os.environ["PREFECT_API_URL"] = api  # before prefect reads its settings
    if args.cron:
        from prefect.schedules import Cron

        try:
            Cron(args.cron)
        except ValueError as err:
            raise ConfigError(f"serve: --cron '{args.cron}' is not a cron expression ({err})") from None
    if args.seeds_per_run is not None and (args.seeds_per_run < 1 or experiment(cfg).loop != "pool"):
        raise ConfigError("serve: --seeds-per-run N needs N ≥ 1 and a pool experiment (its lanes "
                          f"are seeds); got {args.seeds_per_run} for a {experiment(cfg).loop} experiment")
    name = args.name or cfg.name
    print(f"serving deployment '{_flow(cfg).name}/{name}' on {api}: "
          f"{'cron ' + args.cron if args.cron else f'every {args.interval:g} s'} (Ctrl-C to stop); "
          f"runs are logged to {settings.mlflow_tracking_uri()}", flush=True)
    # A scheduled run continues an unfinished run of the same code; one that other code made
    # (the code was upgraded since) is left as it is and a new run starts: a schedule must not
    # stall on it (each run would refuse with the other-version message). A run that would
    # repeat a finished one bit for bit is skipped; --seeds-per-run makes each run new seeds.
    params = {"config": cfg.model_dump(mode="json"), "other_version": "new", "skip_repeats": True}
    if args.seeds_per_run:
        params["seeds_per_run"] = args.seeds_per_run
    # One run of the deployment at a time (global_limit: a deployment concurrency limit, later
    # runs wait for the slot): overlapping runs would compete for the cores, and with
    # --seeds-per-run the second would pick the seeds the first is still running.
    _flow(cfg).serve(name=name, parameters=params, cron=args.cron, interval=args.interval,
                     global_limit=1, print_starting_message=False)
    return 0


def _compare(args: argparse.Namespace) -> int:
    import pandas as pd

    from geoal.tracking import Tracker, experiments

    uri = settings.mlflow_tracking_uri()
    check_store(uri)
    existing = experiments(uri)
    names = [args.experiment] if args.experiment else existing
    shown = 0
    cols = report.ACROSS_RUNS
    for name in names:
        tracker = Tracker(name, uri) if name in existing else None
        rounds = (report.lane_rounds(tracker.child_histories(report.ERROR, ("strategy", "seed")))
                  if tracker else pd.DataFrame())
        if rounds.empty:
            continue
        groups = report.config_groups(rounds, tracker.parent_params())
        if args.all:  # pooled on request: configs that differ are averaged together
            tables = [("all configs", rounds, f"{len(groups)} configs pooled (--all)")]
        else:
            if len(groups) > 1:
                print(f"\n{name}: {len(groups)} distinct configs, one table each, newest first "
                      "(--all pools them)")
            tables = []
            for i, (digest, rows, differ) in enumerate(groups):
                listed = ", ".join(differ[:6]) + (" …" if len(differ) > 6 else "")
                tables.append((digest, rows, "the newest config" if i == 0 else
                               f"differs from the newest in {listed or 'no setting shown'}"))
        for digest, rows, what in tables:
            table = report.across_runs(rows)
            print(f"\n{name} [{digest}]: {rows['parent_run_id'].nunique()} finished runs, {what} "
                  "(final error; AUC = mean test reconstruction error over rounds; ratios to "
                  "random paired by run and seed; a lane run twice counted once)\n")
            print(report.markdown(table[[c for c in cols if c in table]]))
        shown += 1
    if not shown:
        where = f"experiment '{args.experiment}'" if args.experiment else "any experiment"
        raise ConfigError(f"no finished pool-based runs in {where} of {uri}; run one "
                          "(geoal run configs/toy-quick.yaml) or name another experiment")
    return 0


def _flow_run_of(run_id: str) -> tuple[str, str]:
    """(Prefect flow run id, its API URL) of an MLflow parent run id (its tags) or of a Prefect
    flow run id given directly."""
    if "-" in run_id:  # a Prefect flow run id (a UUID); MLflow run ids are 32 hex digits
        return run_id, os.environ.get("PREFECT_API_URL") or prefect_api.DEFAULT_PREFECT_API
    from geoal.tracking import FLOW_RUN, PREFECT_API, run_tags

    uri = settings.mlflow_tracking_uri()
    check_store(uri)
    if (tags := run_tags(uri, run_id)) is None:
        raise ConfigError(f"demonstrate: no MLflow run {run_id} in {uri}; give the parent run id "
                          "`geoal run` printed (or the Prefect flow run id)")
    if FLOW_RUN not in tags:
        raise ConfigError(f"demonstrate: run {run_id} has no Prefect flow run (tag {FLOW_RUN}); "
                          "give the parent run id of a stream run")
    return tags[FLOW_RUN], (os.environ.get("PREFECT_API_URL") or tags.get(PREFECT_API)
                            or prefect_api.DEFAULT_PREFECT_API)


def _demonstrate(args: argparse.Namespace) -> int:
    """Answer a stream run that waits for a person's demonstration (`flows.human`), then say
    whether the flow accepted the file."""
    import time

    path = Path(args.file).absolute()
    if not path.is_file():
        raise ConfigError(f"demonstrate: {path}: no such file; give an .npz with 'observations' (F, D)")
    flow_run_id, api = _flow_run_of(args.run_id)
    prefect_api.check_server(api)
    os.environ["PREFECT_API_URL"] = api  # before prefect reads its settings
    human = _flows("human")

    asked = human.waiting_for(flow_run_id)
    if asked is None:
        raise ConfigError(f"demonstrate: run {args.run_id} is not waiting for a demonstration "
                          f"(its flow run {flow_run_id} on {api} is not paused)")
    if args.pair != asked.pair:
        raise ConfigError(f"demonstrate: --pair {args.pair}, but run {args.run_id} asks for "
                          f"{asked.pair}; answer with --pair {asked.pair}")
    human.answer(flow_run_id, str(path))
    deadline = time.monotonic() + 4 * human.POLL_SECONDS + 10
    while time.monotonic() < deadline:  # the flow reads the file as soon as it resumes
        time.sleep(0.5)
        now = human.waiting_for(flow_run_id)
        if now is not None and now.key != asked.key:
            if now.pair == asked.pair and now.refused:
                raise ConfigError(f"demonstrate: the flow refused {path}: {now.refused}")
            break
    print(f"sent {path} as the demonstration of {asked.pair} to flow run {flow_run_id}; the "
          "run records it and goes on")
    return 0


def _decide(args: argparse.Namespace) -> int:
    """One stream decision on a finished (or running) stream run's model (`geoal.stream.
    decide_in_run`): between two anchors (``--pair``) or two observations (``--file``)."""
    from geoal import runs
    from geoal.config import ExperimentConfig
    from geoal.data import read_arrays
    from geoal.store import RunStore
    from geoal.stream import decide_in_run
    from geoal.tracking import run_config

    if (args.pair is None) == (args.file is None):
        raise ConfigError("decide: give --pair A<i>A<j> (two of the run's anchors) or --file "
                          "X.npz (two observations), not both")
    uri = settings.mlflow_tracking_uri()
    check_store(uri)
    folder = runs.folder_of(settings.OUTPUTS_DIR, args.run_id)
    config = run_config(uri, args.run_id)
    if folder is None or config is None:
        raise ConfigError(f"decide: no stream run {args.run_id} in {uri} with its folder under "
                          f"{settings.OUTPUTS_DIR}; give the parent run id `geoal run` printed")
    cfg = ExperimentConfig.model_validate(config)
    if experiment(cfg).loop != "stream":
        raise ConfigError(f"decide: run {args.run_id} is a pool run; decisions are made in "
                          "stream runs (pendulum, panda, demos)")
    observations = None
    if args.file is not None:
        how = "save it with np.savez(path, observations=np.stack([start, end]))"
        arrays = read_arrays(Path(args.file), f"no such file; {how}", how)
        if "observations" not in arrays:
            raise ConfigError(f"decide: {args.file} has no array 'observations'; {how}")
        observations = arrays["observations"]
    d = decide_in_run(RunStore(folder), cfg.stream, cfg.seed, args.round, args.pair,
                      observations, label=Path(args.file).name if args.file else "observations")
    verdict = "ask for a demonstration" if d.exceeds else "no demonstration"
    print(f"{d.name} on round {d.round}: {verdict} (rule {d.rule}); geodesic length "
          f"{d.geodesic.length:.4g}")
    for name, ratio in d.ratios.items():  # every rule, so a user sees why a pair was flagged
        unit = f"max MF / τ, τ = {d.tau:.4g}" if name == "mf" else "statistic / threshold"
        mark = "  ← decides" if name == d.rule else ""
        print(f"  {name:<12} {ratio:8.3g}  ({unit}; {'above' if ratio > 1 else 'below'}){mark}")
    print(f"decision {1e3 * d.seconds:.0f} ms; the round's latent graph (built once per model, "
          f"shared by its decisions) {1e3 * d.graph_seconds:.0f} ms")
    return 0


def _ui(args: argparse.Namespace) -> int:
    from geoal.tracking import experiment_url, experiments

    uri = settings.mlflow_tracking_uri()
    print(f"MLflow UI for {uri} on http://127.0.0.1:{args.port} (Ctrl-C to stop)")
    if uri.startswith("sqlite:///") and Path(uri.removeprefix("sqlite:///")).exists():
        for name, eid in experiments(uri).items():  # each one's runs, model-training view
            print(f"  {name}: {experiment_url(uri, eid, args.port)}")
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(args.port)]
    if uri.startswith("sqlite:///") and "MLFLOW_TRACKING_URI" not in os.environ:
        settings.MLRUNS_DIR.mkdir(exist_ok=True)
        cmd += ["--default-artifact-root", settings.mlflow_artifact_root()]
    return subprocess.call(cmd)


def _config_arguments(parser: argparse.ArgumentParser, example: str) -> None:
    parser.add_argument("config", help="experiment YAML, e.g. configs/toy-quick.yaml")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override a config value, e.g. --set {example} (repeatable)")


def _runner_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runner", choices=("sequential", "dask"),
                        help="where the lanes run (default: the config's runner.kind)")
    parser.add_argument("--workers", type=int, help="dask LocalCluster worker processes")
    parser.add_argument("--dask-address", metavar="tcp://HOST:PORT",
                        help="run the lanes on an existing Dask cluster")


def _port(value: str) -> int:
    """A TCP port to listen on, 1–65535 (argparse refuses anything else in one line)."""
    port = int(value) if value.strip().isdigit() else 0
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{value!r} is not a TCP port: give 1–65535")
    return port


def build_parser() -> argparse.ArgumentParser:
    """The ``geoal`` command line: ``run`` and the tool commands (`_tool_commands`)."""
    parser = argparse.ArgumentParser(prog="geoal", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the flow a config names (e.g. the toy comparison)")
    _config_arguments(run, "acquisition.k=5")
    _runner_arguments(run)
    run.add_argument("--resume-other-version", action="store_true",
                     help="continue an unfinished run even if other code made it (its finished "
                          "rounds keep that code's numbers)")
    run.add_argument("--register", metavar="NAME",
                     help="register the best lane's final model (stream: the last round's) in "
                          "the MLflow model registry as NAME, alias 'best'")
    run.add_argument("--fresh", action="store_true",
                     help="start a new run even if an unfinished run of this config exists "
                          "(by default a rerun continues it)")
    run.set_defaults(func=_run)
    _tool_commands(sub)
    return parser


def _tool_commands(sub) -> None:
    """The commands besides ``run``: demo, server, serve, compare, demonstrate, decide, ui."""
    demo = sub.add_parser("demo", help="train the toy model and write its figures")
    _config_arguments(demo, "train.lr=1e-3")
    demo.add_argument("--out", help="output folder (default: outputs/<config name>)")
    demo.set_defaults(func=_demo)
    server = sub.add_parser("server", help="a Prefect server on 127.0.0.1 (needed by schedules)")
    server.add_argument("--port", type=_port, default=4200)
    server.add_argument("--host", default="127.0.0.1",
                        help="address to bind (0.0.0.0 for workers on other hosts)")
    server.set_defaults(func=_server)
    serve = sub.add_parser("serve", help="rerun a config on a schedule (a Prefect deployment)")
    _config_arguments(serve, "acquisition.seeds=[0,1,2]")
    serve.add_argument("--cron", help="cron schedule, e.g. '0 3 * * *' (03:00 every day, UTC)")
    serve.add_argument("--interval", type=float, help="seconds between runs")
    serve.add_argument("--name", help="deployment name (default: the config's name)")
    serve.add_argument("--seeds-per-run", type=int, metavar="N",
                       help="each scheduled run runs the next N seeds no finished run of the "
                            "config has run, so `geoal compare` gains N lanes per strategy a run "
                            "(without it, a run that would repeat a finished one is skipped)")
    _runner_arguments(serve)
    serve.set_defaults(func=_serve)
    compare = sub.add_parser("compare", help="per-strategy table over every finished run of an "
                             "experiment, read from MLflow")
    compare.add_argument("experiment", nargs="?",
                         help="MLflow experiment (= config name); default: every experiment")
    compare.add_argument("--all", action="store_true",
                         help="pool the runs of different configs into one table (by default "
                              "each distinct config gets its own)")
    compare.set_defaults(func=_compare)
    demo_ = sub.add_parser("demonstrate", help="answer a stream run that waits for a person's "
                           "demonstration (stream.oracle: human)")
    demo_.add_argument("run_id", help="the MLflow parent run id `geoal run` printed (or the "
                       "Prefect flow run id)")
    demo_.add_argument("--pair", required=True, help="the movement asked for, e.g. A2A3")
    demo_.add_argument("--file", required=True,
                       help="an .npz with 'observations' (F, D): the movement's frames in order")
    demo_.set_defaults(func=_demonstrate)
    decide_ = sub.add_parser("decide", help="one stream decision on a stream run's model: does "
                             "the geodesic between two states exceed τ?")
    decide_.add_argument("run_id", help="the MLflow parent run id of a stream run")
    decide_.add_argument("--pair", help="two of the run's anchors, e.g. A2A3")
    decide_.add_argument("--file", help=".npz with 'observations' (2, D): a start and an end")
    decide_.add_argument("--round", type=int, help="the round whose model decides (default: "
                         "the last trained)")
    decide_.set_defaults(func=_decide)
    ui = sub.add_parser("ui", help="open the MLflow UI on the project's store")
    ui.add_argument("--port", type=_port, default=5000)
    ui.set_defaults(func=_ui)


def _logging() -> None:
    """geoal's progress lines on stderr; other libraries' INFO chatter stays off."""
    settings.configure_logging()
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")  # before prefect is imported


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt."""


def _on_signal(signum, frame) -> None:
    """SIGTERM and Ctrl-C: request the stop here, in the handler, not only when the
    KeyboardInterrupt reaches `geoal.stop.on_interrupt`: a KeyboardInterrupt raised while
    Prefect or a library swallows exceptions may never surface in the flow, which would then
    train on and exit 0."""
    global _signal
    _signal = signum
    stop.request()
    raise _Terminated if signum == signal.SIGTERM else KeyboardInterrupt


_signal: int | None = None
"""The last signal `_on_signal` received (names a stop that surfaced as `stop.Interrupted`)."""


def main(argv: list[str] | None = None) -> int:
    _logging()
    args = build_parser().parse_args(argv)
    # Prefect's flow engine swaps in its own SIGTERM handler while a flow runs and, after the
    # flow's cleanup, re-sends the signal to this one: the command then exits here, not by
    # SIG_DFL (which would skip the cleanup that stops the temporary Prefect API).
    handlers = {}
    if threading.current_thread() is threading.main_thread():  # signals reach the main thread
        handlers = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return args.func(args)
    except GeoalError as err:
        print(f"geoal: error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, stop.Interrupted) as err:  # Interrupted: the stop surfaced in a task
        term = isinstance(err, _Terminated) or (
            isinstance(err, stop.Interrupted) and _signal == signal.SIGTERM)
        print(f"geoal: interrupted by {'SIGTERM' if term else 'Ctrl-C'}: a run's MLflow runs end as "
              "KILLED and its files are kept; the same command continues it", file=sys.stderr)
        return 143 if term else 130
    finally:
        for sig, handler in handlers.items():  # an in-process caller (the tests) gets its own back
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
