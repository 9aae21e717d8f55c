"""Reading an experiment back: metric histories, the finished parents and their lanes' curves
as one table (what `geoal.report`'s comparisons are computed from), the seeds and params used."""

from __future__ import annotations

import json
from pathlib import Path
from urllib.parse import urlparse

import pandas as pd
from mlflow.tracking import MlflowClient

from geoal.tracking.store import (
    COMPARE_DIGEST,
    CONFIG_DIGEST,
    CURVES,
    PARENT_RUN,
    SEARCH_PAGE,
    SEEDS,
    _finished,
    _retry,
)


class Queries:
    """The reads of a `geoal.tracking.Tracker` (its ``client`` and ``experiment_id``)."""

    client: MlflowClient
    experiment_id: str

    @_retry
    def metric_history(self, run_id: str, key: str) -> list[tuple[int, float]]:
        """(step, value) pairs of a metric, by step."""
        return sorted((m.step, m.value) for m in self.client.get_metric_history(run_id, key))

    @_retry
    def steps(self, run_id: str, key: str) -> set[int]:
        """The steps at which a metric was logged."""
        return {m.step for m in self.client.get_metric_history(run_id, key)}

    def _curves(self, run, prefix: str) -> dict[str, list]:
        """A child run's curves as columns (``step`` and each key starting with ``prefix``):
        its `CURVES` tag if present, else its metric histories."""
        text = run.data.tags.get(CURVES)
        if text is not None:
            return {k: v for k, v in json.loads(text).items()
                    if k == "step" or k.startswith(prefix)}
        keys = [k for k in run.data.metrics if k.startswith(prefix)]
        frame = (pd.DataFrame({k: dict(self.metric_history(run.info.run_id, k)) for k in keys})
                 .rename_axis("step").reset_index())
        return {k: frame[k].tolist() for k in frame.columns}

    @_retry
    def _search(self, filter_string: str) -> list:
        """Every run of the experiment matching ``filter_string`` (all pages)."""
        out, token = [], None
        while True:
            page = self.client.search_runs([self.experiment_id], filter_string=filter_string,
                                           max_results=SEARCH_PAGE, page_token=token)
            out += list(page)
            token = page.token
            if not token:
                return out

    def child_histories(self, prefix: str, tags: tuple[str, ...] = (), role: str = "lane"
                        ) -> pd.DataFrame:
        """The metric histories of every finished child run (``geoal.role`` = ``role``) of every
        finished parent run of the experiment, as one table: a row per (parent run, child run,
        step) with parent_run_id, config_digest, compare_digest and start_time of the parent, the child's
        ``tags`` (as strings), ``step`` and every metric whose key starts with ``prefix``.
        Empty when there is none. Two searches (parents, children) when the children carry
        their `CURVES` tag (`log_curves`)."""
        parents = {p.info.run_id: p for p in self._search(
            _finished("parent"))}
        records = []  # one per (lane, round); a key a lane lacks becomes NaN
        for child in self._search(_finished(role)):
            parent = parents.get(child.data.tags.get(PARENT_RUN, ""))
            if parent is None:
                continue
            digest = parent.data.tags.get(CONFIG_DIGEST, "")
            head = {"parent_run_id": parent.info.run_id, CONFIG_DIGEST: digest,
                    COMPARE_DIGEST: parent.data.tags.get(COMPARE_DIGEST, digest),
                    "start_time": parent.info.start_time,
                    **{t: child.data.tags.get(t, "") for t in tags}}
            curves = self._curves(child, prefix)
            records += [{**head, **{k: v[i] for k, v in curves.items()}}
                        for i in range(len(curves["step"]))]
        if not records:
            return pd.DataFrame()
        out = pd.DataFrame.from_records(records)
        order = {rid: i for i, rid in enumerate(parents)}  # newest parent first, as searched
        return out.sort_values("parent_run_id", key=lambda c: c.map(order), kind="stable",
                               ignore_index=True)

    def seeds_used(self, compare_digest: str) -> set[int]:
        """The seeds of every finished parent run tagged with this ``compare_digest``."""
        runs = self._search(f"{_finished('parent')} and tags.{COMPARE_DIGEST} = '{compare_digest}'")
        return {int(s) for r in runs for s in r.data.tags.get(SEEDS, "").split()}

    def parent_params(self) -> dict[str, dict[str, str]]:
        """Every finished parent run's params (the flattened config): run id → {key: value}."""
        return {p.info.run_id: dict(p.data.params) for p in self._search(
            _finished("parent"))}

    def children(self, parent_id: str) -> list:
        """The child runs of a parent run."""
        flt = f"tags.{PARENT_RUN} = '{parent_id}'"
        return list(self.client.search_runs([self.experiment_id], filter_string=flt))

    def artifact_dir(self, run_id: str) -> Path | None:
        """The local folder of a run's artifacts (None for a remote store)."""
        uri = self.client.get_run(run_id).info.artifact_uri
        return Path(urlparse(uri).path) if uri.startswith("file:") else None
