"""The command line as a process sees it: a bad config ends a real `python -m geoal.cli` process
with exit status 2 and one line, and flags argparse cannot check (a TCP port) are refused before
anything starts. The refusals of each config field, through `geoal.cli.main` in-process, are
tests/test_bad_input.py."""

from __future__ import annotations

import subprocess
import sys

import pytest

from geoal import cli
from tests.test_bad_input import _snapshot, store  # noqa: F401 — the fixture
from tests.test_config import _write


def test_cli_bad_config_one_line_no_traceback_nothing_written(tmp_path):
    out = tmp_path / "out"
    bad = _write(tmp_path, "name: x\nmodel: {zeta: 0}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "geoal.cli", "demo", str(bad), "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "model.zeta: Input should be greater than 0" in lines[0]
    assert "Traceback" not in proc.stderr and not out.exists()


@pytest.mark.parametrize("argv", [["ui", "--port", "99999"], ["server", "--port", "0"],
                                  ["server", "--port", "http"]])
def test_a_port_outside_1_to_65535_is_refused_in_one_line(store, capsys, argv):  # noqa: F811
    """A port the OS cannot bind would end the server it starts in a raw OverflowError."""
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and "is not a TCP port: give 1–65535" in err[-1], err
    assert _snapshot(tmp_path, tracker) == before
