"""Where the files spinal ships live (configs, docs): found from the package, not the working folder,
so every command's defaults work from any folder."""

from __future__ import annotations

from pathlib import Path

# tools/ is the repository's layer folder (spinal/tools links to it), so its parent is the checkout.
REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
DOCS = REPO / "docs"
