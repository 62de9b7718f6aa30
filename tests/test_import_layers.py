"""The import contracts of pyproject `[tool.importlinter]` hold (layers import only downward, the daemon's
layers never import the training stack, no rig imports another, no import circle between siblings),
checked by import-linter itself on the installed layout, with nothing let through."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_contracts_let_nothing_through() -> None:
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert len(contracts) >= 7
    for contract in contracts:
        assert not contract.get("ignore_imports") and not contract.get("ignored_imports"), contract["id"]


def test_the_import_contracts_hold() -> None:
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run(
        [str(lint), "--no-cache", "--no-logo"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "BROKEN" not in done.stdout and " KEPT" in done.stdout
