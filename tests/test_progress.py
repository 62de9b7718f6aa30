"""Long work says how far it is (issue 17): stage, points done, rate and time left, on stderr when it is
not a terminal (a log, a pipe) and in a log file; `identify soft` is quick by default, --full is the
paper's grid."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from spinal.tools import progress as progress_module
from spinal.tools.cli import build_parser
from spinal.tools.progress import Progress


def test_progress_lines_say_stage_done_rate_and_time_left(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(progress_module, "LINE_EVERY_S", 0.0)
    stream = io.StringIO()  # not a terminal: plain lines, no bar
    log = tmp_path / "run" / "progress.log"
    with Progress(log, stream=stream) as p:
        task = p.add_task("workspace (daemon)", 40)
        for _ in range(4):
            p.advance(task, 10)
    lines = stream.getvalue().splitlines()
    assert re.fullmatch(
        r"workspace \(daemon\): 10/40 points, [0-9.e+]+ points/s, \d+ s so far, .+ left", lines[0]
    )
    assert lines[-1].startswith("workspace (daemon): 40/40 points,") and lines[-1].endswith("done")
    logged = log.read_text().splitlines()
    assert [line.split(" ", 1)[1] for line in logged] == lines  # timestamped, the same text


def test_progress_is_quiet_on_stderr_but_still_logs(tmp_path: Path) -> None:
    stream = io.StringIO()
    with Progress(tmp_path / "p.log", quiet=True, stream=stream) as p:
        p.update(p.add_task("memory (daemon)", 2), completed=2, note="last entry 3")
    assert stream.getvalue() == ""
    assert "memory (daemon): 2/2 points" in (tmp_path / "p.log").read_text()
    assert "; last entry 3" in (tmp_path / "p.log").read_text()


def test_an_interrupted_stage_says_where_it_stopped(tmp_path: Path) -> None:
    stream = io.StringIO()
    with pytest.raises(KeyboardInterrupt), Progress(stream=stream) as p:
        p.advance(p.add_task("stiffness (plant)", 10), 3)
        raise KeyboardInterrupt
    assert stream.getvalue().splitlines()[-1].endswith("(stopped)")


def test_identify_soft_says_which_is_quick_and_which_is_full() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    identify = next(
        a for a in sub.choices["identify"]._actions if a.__class__.__name__ == "_SubParsersAction"
    )
    text = " ".join(identify.choices["soft"].format_help().split())
    assert "By default the quick version" in text and "--full" in text and "46,656" in text, text
    args = parser.parse_args(["identify", "soft"])
    assert args.full is False and args.levels is None


def test_identify_soft_by_default_walks_the_quick_grid_with_progress(tmp_path: Path) -> None:
    """From a folder with no configs/ (the shipped config found from the package), stderr a pipe."""
    out = subprocess.run(
        [sys.executable, "-m", "spinal", "identify", "soft", "workspace", "--source", "plant"],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    doc = json.loads((tmp_path / "out" / "soft" / "workspace.json").read_text())
    assert doc["points"] == 3**6
    assert re.search(r"workspace \(plant\): 729/729 points, [0-9.e+]+ points/s, .*done", out.stderr), (
        out.stderr
    )
    assert "729/729 points" in (tmp_path / "out" / "soft" / "progress.log").read_text()
