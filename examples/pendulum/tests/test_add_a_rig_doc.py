"""docs/add-a-rig.md's commands, run as written from the repository root: each does what the page says."""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
DOC = ROOT / "docs" / "add-a-rig.md"
# Where the machine's load may decide: a real-time run may latch SAFE (3), doctor may see a slow rate (1).
LOAD_MAY = {("run", False): (0, 3), ("doctor", False): (0, 1)}


def commands() -> list[str]:
    blocks = re.findall(r"```sh\n(.*?)```", DOC.read_text(), re.S)
    return [line for block in blocks for line in block.splitlines() if line.strip()]


def test_the_page_names_the_install_the_makefile_runs() -> None:
    text = DOC.read_text()
    install = ".venv/bin/pip install -e examples/pendulum"
    assert (
        install in text
        and "$(BIN)/pip install --quiet -e examples/pendulum" in (ROOT / "Makefile").read_text()
    )
    assert len(commands()) == 5


@pytest.mark.parametrize("command", commands())
def test_each_command_runs_as_the_page_says(command: str, tmp_path: Path) -> None:
    argv = shlex.split(command)
    assert argv[0] == ".venv/bin/spinal"
    if "--out" in argv:  # into this test's folder, not the checkout's out/
        argv[argv.index("--out") + 1] = str(tmp_path / Path(argv[argv.index("--out") + 1]).name)
    out = subprocess.run(
        [str(ROOT / argv[0]), *argv[1:]], cwd=ROOT, capture_output=True, text=True, timeout=180
    )
    allowed = LOAD_MAY.get((argv[1], "--lockstep" in argv), (0,))
    assert out.returncode in allowed, out.stderr
    assert "Traceback" not in out.stderr
    expected = {
        "config": "rig pendulum (pendulum, 100 Hz) on can0",
        "policy": "payload sha256",
        "run": "rig pendulum (pendulum, 100 Hz)",
        "doctor": "joint",
    }[argv[1]]
    assert expected in out.stdout, out.stdout
    if argv[1] == "policy":
        written = tmp_path / "pendulum_steps.spol"
        assert written.read_bytes() == (ROOT / "examples" / "pendulum" / "pendulum_steps.spol").read_bytes()
