"""The pendulum's tool-side parts as spinal's tools reach them through its plug-in: `spinal doctor` checks
its ODrive (in process, and against the emulator in its own process), `spinal status` draws its line,
`spinal policy pendulum-steps` writes the shipped policy byte for byte, `spinal sim serve pendulum`
serves its bench."""

from __future__ import annotations

import io
import json
import os
import select
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console
from spinal_pendulum.tools import steps_policy

from spinal.device_sim.inprocess import EmulatorThread
from spinal.firmware_host.config import load_config
from spinal.tools import cli
from spinal.tools.status_view import render

HERE = Path(__file__).resolve().parents[1]
ROOT = HERE.parents[1]
CONFIG = HERE / "pendulum.toml"


@pytest.fixture
def bench(tmp_path: Path):  # type: ignore[no-untyped-def]
    text = CONFIG.read_text().replace("inproc:pendulum0", "inproc:pendulum-doctor")
    (tmp_path / "pendulum_steps.spol").write_bytes((HERE / "pendulum_steps.spol").read_bytes())
    path = tmp_path / "pendulum.toml"
    path.write_text(text)
    emulator = EmulatorThread(load_config(path), rate_hz=1000.0).start()
    yield path, emulator.emulators[0]
    emulator.close()


def test_doctor_checks_its_odrive(bench, capsys) -> None:  # type: ignore[no-untyped-def]
    path, _ = bench
    rc = cli.main(["doctor", str(path), "--no-emulator", "--listen", "0.5", "--json"])
    report = json.loads(capsys.readouterr().out)
    bus = report["buses"]["can0"]
    (joint,) = bus["nodes"]
    assert joint["name"] == "joint" and joint["answered"] and joint["firmware"] == "0.6.10"
    assert joint["axis_state"] == "IDLE" and joint["rates"]["encoder"]["configured_hz"] == 100.0
    assert bus["unexpected_ids"] == [] and rc == (0 if report["ok"] else 1)


def test_doctor_names_a_silent_joint(bench, capsys) -> None:  # type: ignore[no-untyped-def]
    path, emu = bench
    emu.fault({"board": "joint", "fault": "silent"})
    assert cli.main(["doctor", str(path), "--no-emulator", "--listen", "0.3", "--json"]) == 1
    assert "bus can0: joint (node 1) is silent" in json.loads(capsys.readouterr().out)["problems"]


def test_doctor_against_its_emulator_process() -> None:
    """The emulator in its own process behind a pty, as `spinal run` starts it; a stalled machine may keep
    the board from answering within the listen, so up to three tries."""
    for _ in range(3):
        out = subprocess.run(
            [sys.executable, "-m", "spinal", "doctor", str(CONFIG), "--listen", "1.0", "--json"],
            cwd=ROOT, capture_output=True, text=True, timeout=180,
        )  # fmt: skip
        assert out.returncode in (0, 1), out.stderr
        bus = json.loads(out.stdout)["buses"]["can0"]
        assert bus["address"].startswith("slcan:/dev/pts/")
        if bus["nodes"][0]["answered"] and bus["nodes"][0]["firmware"]:
            break
    else:
        pytest.fail(f"the joint never answered: {bus}")
    assert bus["nodes"][0]["firmware"] == "0.6.10" and bus["unexpected_ids"] == []


def test_status_draws_its_line() -> None:
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(
        render({"rigs": {"p": {"kind": "pendulum"}}, "task": {"peak_swing_deg": 12.5, "angle_deg": 3}})
    )
    assert "peak swing 12.5 deg  angle 3.0" in console.export_text()


def test_the_shipped_policy_is_its_makers_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.spol"
    assert cli.main(["policy", "pendulum-steps", "--out", str(out)]) == 0
    assert out.read_bytes() == steps_policy() == (HERE / "pendulum_steps.spol").read_bytes()


def test_sim_serve_serves_its_bench() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "spinal", "sim", "serve", "pendulum", "--pty", "--duration", "30"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        assert ready, "no announcement within 120 s"
        where = json.loads(proc.stdout.readline())  # type: ignore[union-attr]
        assert where["kinds"] == {"pendulum": "pendulum"}
        assert where["buses"]["can0"]["address"].startswith("slcan:/dev/pts/")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
