"""The import contracts of pyproject `[tool.importlinter]` hold (layers import only downward, the daemon's
layers never import the training stack, no rig imports another, no import circle between siblings), run
by import-linter itself; the circles the plug-in work removes are the only ones let through, by name."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

# The import circles still in the tree, each in a file the plug-in work rewrites; a listed import that is
# gone is an error (import-linter's unmatched-ignore alert), so each entry leaves with its import.
STILL_CIRCULAR = {
    "no-circles": [
        # removed by the plug-in work (issue 16): spec.build imports runtime, which imports spec
        "spinal.firmware_host.rigs.finger.spec -> spinal.firmware_host.rigs.finger.runtime",
        # removed by the plug-in work (issue 16): spec.build imports runtime, which imports spec
        "spinal.firmware_host.rigs.soft_arm.spec -> spinal.firmware_host.rigs.soft_arm.runtime",
        # removed by the plug-in work (issue 16): spec.build imports runtime, which imports spec
        "spinal.firmware_host.rigs.fes_elbow.spec -> spinal.firmware_host.rigs.fes_elbow.runtime",
        # removed by the plug-in work (issue 16): doctor uses the CLI's private _parse_can_overrides
        "spinal.tools.doctor -> spinal.tools.cli",
    ],
}


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string for these ASCII names
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def _config_with_ignores() -> str:
    """pyproject's import-linter section, with STILL_CIRCULAR added to the contracts they belong to."""
    section = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    ids = {c["id"] for c in section["contracts"]}
    assert set(STILL_CIRCULAR) <= ids, f"contracts {sorted(set(STILL_CIRCULAR) - ids)} not in pyproject"
    lines = ["[tool.importlinter]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in section.items() if k != "contracts"]
    for contract in section["contracts"]:
        contract = dict(contract)
        extra = STILL_CIRCULAR.get(contract["id"], [])
        if extra:
            key = "ignored_imports" if contract["type"] == "acyclic_siblings" else "ignore_imports"
            contract[key] = [*contract.get(key, []), *extra]
        lines += ["", "[[tool.importlinter.contracts]]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in contract.items()]
    return "\n".join(lines) + "\n"


def test_the_import_contracts_hold(tmp_path: Path) -> None:
    config = tmp_path / "importlinter.toml"
    config.write_text(_config_with_ignores())
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run(
        [str(lint), "--no-cache", "--no-logo", str(config)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "BROKEN" not in done.stdout and " KEPT" in done.stdout
