"""`spinal report papers` regenerates every committed results page and its figures, to the byte, from
the committed run records alone: a page typed by hand, or a record or generator changed without
rerunning it, fails here."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import ROOT

from spinal.tools.cli import main
from spinal.tools.papers import PAPERS

DOCS = ROOT / "docs"


@pytest.mark.parametrize("paper", [p.name for p in PAPERS])
def test_the_committed_page_and_figures_are_what_the_command_writes(
    paper: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", "papers", paper, "--out", str(tmp_path)]) == 0
    page = next(p for p in PAPERS if p.name == paper).page
    assert (tmp_path / page).read_text() == (DOCS / page).read_text(), (
        f"docs/{page} is stale: run `spinal report papers {paper}`"
    )
    figures = sorted((tmp_path / "img").iterdir())
    assert figures, "every page has figures"
    for figure in figures:
        assert f"img/{figure.name}" in (DOCS / page).read_text(), f"{figure.name} is not on the page"
        assert figure.read_bytes() == (DOCS / "img" / figure.name).read_bytes(), f"docs/img/{figure.name}"
    assert f"{paper}: " in capsys.readouterr().out


def test_an_unknown_page_or_a_missing_record_folder_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", "papers", "nope", "--out", str(tmp_path)]) == 2
    assert "no page nope (there are: " in capsys.readouterr().err
    assert main(["report", "papers", "--data", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("spinal report papers: ") and len(err.strip().splitlines()) == 1
