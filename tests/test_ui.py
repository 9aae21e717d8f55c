"""The MLflow UI as a user sees it, in a real browser: `mlflow server` over a store a real pool
flow wrote, Debian's Chromium driven headless by Playwright (no browser download: the system
binary). The link the command line prints must land on the experiment's runs in the model-
training view, and the parent run's page must show the comparison.

    python -m tests.test_ui URL OUT.png    # a screenshot of any page (the README's)
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
"""Without the background-networking flags Chromium's calls home are refused by a closed
network, many at a time."""


@contextmanager
def browser_page(width: int = 1400, height: int = 900):
    """A headless Chromium page (Playwright on the system's chromium)."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        raise RuntimeError("no chromium: install Debian's package (apt-get install -y chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            yield browser.new_page(viewport={"width": width, "height": height})
        finally:
            browser.close()


@contextmanager
def mlflow_server(uri: str, port: int, log: Path):
    """`mlflow server` on 127.0.0.1:port over the store ``uri``, until the block ends."""
    cmd = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=open(log, "wb"), stderr=subprocess.STDOUT)  # noqa: SIM115
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=1)
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"mlflow server did not start: {log.read_text()[-2000:]}") from None
                time.sleep(0.3)
        yield f"http://127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _text_of(page, url: str, needle: str, timeout_ms: int = 60_000) -> str:
    page.goto(url)
    page.get_by_text(needle).first.wait_for(timeout=timeout_ms)
    return page.inner_text("body")


@pytest.mark.slow
def test_the_printed_link_opens_the_runs_and_the_parent_shows_the_comparison(prefect_api, tmp_path):
    from flows.pool import pool_active_learning
    from geoal.config import AcquisitionConfig
    from geoal.experiments.toy import Toy
    from geoal.prefect_api import free_port
    from geoal.tracking import experiment_url, run_url
    from tests.conftest import tiny_config

    cfg = tiny_config(warmup_steps=60, rbf_steps=60, max_retries=0).model_copy(update={
        "name": "ui-check", "data": Toy.Data(n_train=400, n_test=200, n_pool=200),
        "acquisition": AcquisitionConfig(strategies=("mf", "random"), seeds=(0,), k=4, rounds=1)})
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    result = pool_active_learning(cfg, uri=store, outputs=str(tmp_path / "out"))
    with mlflow_server(store, free_port(), tmp_path / "server.log") as base, browser_page() as page:
        printed = experiment_url(base, result.experiment_id)  # what `geoal run` prints for it
        assert printed.endswith("?workflowType=machine_learning")
        body = _text_of(page, printed, f"{cfg.name}-{cfg.digest()}")
        page.screenshot(path=str(tmp_path / "runs.png"))
        assert "Model training" in body and "Send your first trace" not in body
        assert "matching runs" in body and "train (" in body  # the runs table, its datasets
        body = _text_of(page, run_url(base, result.experiment_id, result.parent_run_id),
                        "lowest error AUC")
        page.screenshot(path=str(tmp_path / "parent.png"))
        assert result.headline.split(" (")[0] in body
        for cell in ("strategy", "auc_ratio_random", "mf", "random"):
            assert cell in body, cell
    assert (tmp_path / "runs.png").stat().st_size > 20_000


if __name__ == "__main__":
    with browser_page() as page:
        page.goto(sys.argv[1])
        page.wait_for_timeout(int(sys.argv[3]) if len(sys.argv) > 3 else 8000)
        page.screenshot(path=sys.argv[2])
