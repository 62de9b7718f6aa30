"""docs/results-fes.md is what `spinal evaluate fes --from docs/data/fes` writes from the committed run
records, to the byte: nothing on the page was typed in by hand, and a changed record or generator that
was not rerun shows here."""

from __future__ import annotations

import json
from pathlib import Path

from spinal.tools.fes import page

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "fes"
DOC = ROOT / "docs" / "results-fes.md"


def test_the_committed_page_is_the_generators_output_from_the_committed_records() -> None:
    runs = page.load_runs(DATA)
    assert len(runs) >= 3 and len({r.seed for r in runs}) == len(runs)  # at least three training seeds
    repro = DATA / "reproducibility.json"
    text = page.page(runs, "img", json.loads(repro.read_text()) if repro.is_file() else None)
    assert DOC.read_text() == text, (
        "docs/results-fes.md is stale: run `spinal evaluate fes --from docs/data/fes --doc "
        "docs/results-fes.md --images docs/img`"
    )
    for name, (png, _) in page.FIGURES.items():
        if any(name in r.record["trajectories"] for r in runs[:1]):
            assert f"(img/{png})" in text and (DOC.parent / "img" / png).is_file()


def test_the_records_are_at_the_papers_budget() -> None:
    for run in page.load_runs(DATA):
        rec = run.record
        assert {v["samples"] for v in rec["surrogates"].values()} == {35_000}
        assert {v["iterations"] for v in rec["ppo"].values()} == {150} and len(rec["ppo"]) == 14
        assert len(rec["pid"]) == 14 and rec["protocol"]["repetitions"] == 10
        assert len(rec["trials"]) == 14 * 2 * 10
