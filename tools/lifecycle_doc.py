"""The lifecycle table in docs/architecture.md, written from `firmware_host/lifecycle.py` itself:
`python -m spinal.tools.lifecycle_doc docs/architecture.md` (`make docs`); a test keeps it current."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spinal.firmware_host.lifecycle import markdown

BEGIN = "<!-- lifecycle table: written by `make docs` from firmware_host/lifecycle.py, a test keeps it so -->"
END = "<!-- end of the lifecycle table -->"


def render(doc: str) -> str:
    """`doc` with the text between the markers replaced by the table as the code has it."""
    start, end = doc.find(BEGIN), doc.find(END)
    if start < 0 or end < start:
        raise ValueError(f"the lifecycle table's markers are missing: {BEGIN!r} … {END!r}")
    return doc[: start + len(BEGIN)] + "\n\n" + markdown() + "\n" + doc[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="rewrite the lifecycle table in docs/architecture.md")
    ap.add_argument("doc", type=Path, help="the architecture page (docs/architecture.md)")
    args = ap.parse_args(argv)
    try:
        text = args.doc.read_text()
        new = render(text)
    except (OSError, ValueError) as exc:
        print(f"lifecycle_doc: {args.doc}: {exc}", file=sys.stderr)
        return 2
    if new != text:
        args.doc.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
