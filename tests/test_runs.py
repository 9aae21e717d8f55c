"""Which folder a run owns (`geoal.runs`), and nothing escapes the outputs root: names from a
config follow one rule (`geoal.config.NAME_RULE`) checked before anything is written, every
derived folder is resolved inside the root, run.json records the code that made the run, and no
run is continued by other code."""

from __future__ import annotations

import json

import pytest

from geoal import runs, settings
from geoal.config_loader import load_config
from geoal.errors import RunError
from geoal.store import contained
from tests.test_bad_input import _fails, _snapshot, store  # noqa: F401 — the fixture

BAD_NAMES = {
    "parent": "../../../escape",
    "absolute": "/tmp/escape",
    "separator": "a/b",
    "backslash": "a\\b",
    "hidden": ".hidden",
    "dot-dot": "..",
    "NUL": "a\x00b",
    "too long": "x" * 101,
    "empty": "",
}


@pytest.mark.parametrize("case", list(BAD_NAMES))
def test_a_name_that_would_leave_the_outputs_root_is_refused(store, capsys, case):  # noqa: F811
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    _fails(capsys, ["run", "configs/toy-quick.yaml", "--set", f"name={BAD_NAMES[case]}"],
           "name: must be 1 to 100 letters, digits or '-_.:', not starting with '.'")
    assert _snapshot(tmp_path, tracker) == before
    assert not settings.OUTPUTS_DIR.exists() and not (tmp_path.parent / "escape").exists()


def test_a_strategy_name_with_a_separator_is_refused(store, capsys):  # noqa: F811
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    _fails(capsys, ["run", "configs/toy-quick.yaml", "--set", "acquisition.strategies=[mf, ../x]"],
           "acquisition.strategies: must be 1 to 100 letters")
    assert _snapshot(tmp_path, tracker) == before and not settings.OUTPUTS_DIR.exists()


def test_a_link_out_of_the_root_is_refused(tmp_path):
    root, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    root.mkdir()
    elsewhere.mkdir()
    (root / "exp").symlink_to(elsewhere)
    assert contained(root, "fine", "seed-0") == (root / "fine" / "seed-0").resolve()
    with pytest.raises(RunError, match="outside the outputs root"):
        contained(root, "exp")
    with pytest.raises(RunError, match="outside the outputs root"):
        contained(root, "..", "x")


def _unfinished_run(tracker, code, runtime=None):
    cfg = load_config("configs/toy-quick.yaml")
    parent = tracker.start_parent("crashed", {"a": 1})
    run = runs.create(settings.OUTPUTS_DIR / cfg.name, runs.run_key(cfg), tracker.uri, parent,
                      runtime=runtime)
    run.record["code"] = code
    run.write()
    run.release()  # the crashed process is gone
    return cfg, run


def test_run_json_records_the_code_that_made_it(store):  # noqa: F811
    _, tracker = store
    _, run = _unfinished_run(tracker, runs.code_version())
    code = json.loads((run.path / "run.json").read_text())["code"]
    assert code["geoal"] == __import__("geoal").__version__
    if (settings.PROJECT_ROOT / ".git").exists():  # a checkout: the commit, and the changes
        assert len(code["commit"]) == 40 and {"tree", "changes"} <= set(code)


def test_a_run_made_by_other_code_is_not_continued_unless_asked(store, capsys):  # noqa: F811
    tmp_path, tracker = store
    cfg, run = _unfinished_run(tracker, {"geoal": "0.0.9", "commit": "f" * 40, "changes": None})
    before = _snapshot(tmp_path, tracker)
    line = _fails(capsys, ["run", "configs/toy-quick.yaml"],
                  "was made by geoal 0.0.9 (commit ffffffffff), this is geoal")
    assert "--fresh" in line and "--resume-other-version" in line
    assert _snapshot(tmp_path, tracker) == before
    root, key = run.path.parent, runs.run_key(cfg)
    with pytest.raises(RunError, match="made by geoal 0.0.9"):
        runs.claim(root, key, tracker.uri)
    again = runs.claim(root, key, tracker.uri, other_version="continue")  # the refusal freed the lock
    assert again is not None and again.path == run.path
    again.release()
    assert runs.claim(root, key, tracker.uri, other_version="new") is None  # left, as schedules do
    assert _snapshot(tmp_path, tracker) == before
    _fails(capsys, ["run", "configs/toy-quick.yaml", "--fresh", "--resume-other-version"],
           "give one of them")


def test_a_second_run_of_a_live_run_says_who_holds_it(store, capsys):  # noqa: F811
    """Two `geoal run` of one config at once: the second refuses, naming the first's pid, and
    computes nothing (the first holds the lock; here this test process does)."""
    import os

    tmp_path, tracker = store
    cfg = load_config("configs/toy-quick.yaml")
    parent = tracker.start_parent("running", {"a": 1})
    live = runs.create(settings.OUTPUTS_DIR / cfg.name, runs.run_key(cfg), tracker.uri, parent)
    try:
        before = _snapshot(tmp_path, tracker)
        line = _fails(capsys, ["run", "configs/toy-quick.yaml"],
                      f"another geoal run (pid {os.getpid()}) is running this config now")
        assert "--fresh" in line and _snapshot(tmp_path, tracker) == before
        with pytest.raises(RunError, match="is running this config now"):
            runs.claim(live.path.parent, runs.run_key(cfg), tracker.uri)
    finally:
        live.release()
    assert runs.claim(live.path.parent, runs.run_key(cfg), tracker.uri) is not None  # once it ended
