"""`spinal report papers`: every results page and its figures regenerated from the committed run records
alone (`docs/data/<paper>/`), so that no results page is typed by hand and a stale one shows in a test."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from spinal.tools.paths import DOCS
from spinal.tools.subcommands import group


@dataclass(frozen=True)
class Paper:
    """One results page: the records it is made from and the function that writes it (and its figures)."""

    name: str
    data: str  # under the data folder
    page: str  # under the docs folder
    write: Callable[[Path, Path, Path], list[Path]]  # (records, page file, figures folder) -> files written


def _fes(data: Path, doc: Path, img: Path) -> list[Path]:
    from spinal.tools.fes import page

    runs = page.load_runs(data)
    repro = data / "reproducibility.json"
    written = page.figures(runs[0], img)
    doc.parent.mkdir(parents=True, exist_ok=True)
    text = page.page(
        runs, os.path.relpath(img, doc.parent), json.loads(repro.read_text()) if repro.is_file() else None
    )
    doc.write_text(text)
    return [doc, *written]


def _soft(data: Path, doc: Path, img: Path) -> list[Path]:
    from spinal.tools.evaluate import soft_page

    records = soft_page.load(data)
    return [soft_page.write_page(records, doc), *soft_page.write_figures(records, img)]


def _pi2(data: Path, doc: Path, img: Path) -> list[Path]:
    from spinal.tools import train_report

    records = train_report.Data.load(data)
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(train_report.page(records))
    return [doc, *train_report.figures(records, img)]


PAPERS = (
    Paper("fes", "fes", "results-fes.md", _fes),
    Paper("pi2", "pi2", "results-pi2.md", _pi2),
    Paper("soft", "soft", "results-soft.md", _soft),
)


def regenerate(
    names: list[str] | None, data: Path, out: Path, log: Callable[[str], None] = lambda line: None
) -> list[Path]:
    """Write the pages named (all by default) into `out` (figures in `out/img`) from `data`'s records."""
    chosen = [p for p in PAPERS if not names or p.name in names]
    written: list[Path] = []
    for paper in chosen:
        files = paper.write(data / paper.data, out / paper.page, out / "img")
        log(f"{paper.name}: {files[0]} and {len(files) - 1} figures from {data / paper.data}")
        written += files
    return written


def cmd_report_papers(args: argparse.Namespace) -> int:
    unknown = sorted(set(args.paper) - {p.name for p in PAPERS})
    if unknown:
        known = ", ".join(p.name for p in PAPERS)
        print(f"spinal report papers: no page {', '.join(unknown)} (there are: {known})", file=sys.stderr)
        return 2
    try:
        regenerate(args.paper, Path(args.data), Path(args.out), log=print)
    except (OSError, ValueError, KeyError) as exc:
        print(f"spinal report papers: {exc}", file=sys.stderr)
        return 2
    return 0


def add_report_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = group(sub, "report", "pages made from recorded results").add_parser(
        "papers",
        help="regenerate the results pages from the committed run records",
        description="Write docs/results-*.md and their figures from the run records in docs/data/ alone "
        "(no training or evaluation is run). The tests check that the committed pages are what this writes.",
    )
    p.add_argument(
        "paper",
        nargs="*",
        default=[],
        help=f"pages to write (default all: {', '.join(x.name for x in PAPERS)})",
    )
    p.add_argument("--data", default=str(DOCS / "data"), help="the run records, one folder per paper")
    p.add_argument("--out", default=str(DOCS), help="where the pages go (figures under OUT/img)")
    p.set_defaults(func=cmd_report_papers)
