"""The tools ask each rig's plug-in for its part: `spinal doctor` runs the FES rig's CANopen check (its
exoskeleton board is a board, not an unknown CANSimple node), `spinal status` draws the rig's own task
line (or the task fields as they come for a rig this install lacks), `spinal policy NAME` lists each
rig's default-policy makers, and `spinal dbc` refuses a rig whose plug-in writes no table for its bus."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from rich.console import Console

from spinal.device_sim.inprocess import EmulatorThread
from spinal.firmware_host.config import load_config
from spinal.tools import cli
from spinal.tools.status_view import render

ROOT = Path(__file__).resolve().parents[1]
FES = ROOT / "configs" / "fes.toml"


@pytest.fixture
def fes_bench(tmp_path: Path):  # type: ignore[no-untyped-def]
    """The shipped FES config on private in-process buses, its emulated bench on a thread."""
    text = FES.read_text().replace("inproc://fes-stimulator", "inproc://doctor-fes-stim")
    text = text.replace("inproc:fes-exoskeleton", "inproc:doctor-fes-exo")
    folder = tmp_path / "configs"
    folder.mkdir()
    (folder / "policies").symlink_to(FES.parent / "policies")
    path = folder / "fes.toml"
    path.write_text(text)
    emulator = EmulatorThread(load_config(path), rate_hz=500.0).start()
    yield path, emulator.emulators[0]
    emulator.close()


def test_doctor_checks_the_fes_exoskeleton_as_its_canopen_board(fes_bench, capsys) -> None:  # type: ignore[no-untyped-def]
    path, _ = fes_bench
    rc = cli.main(["doctor", str(path), "--no-emulator", "--listen", "0.6", "--json"])
    report = json.loads(capsys.readouterr().out)
    bus = report["buses"]["exoskeleton"]
    assert bus["unexpected_ids"] == [], "every frame of the board is claimed by the rig's check"
    (exo,) = bus["nodes"]
    assert exo["name"] == "exoskeleton" and exo["node"] == 16 and exo["answered"]
    assert exo["nmt_state"] == "PRE_OPERATIONAL" and exo["error_register"] == 0
    assert exo["rates"]["heartbeat"]["configured_hz"] == 10.0
    assert report["buses"]["stimulator"]["skipped"]
    assert rc == (0 if report["ok"] else 1)
    assert report["ok"] or all("Hz, configured" in p for p in report["problems"]), report["problems"]


def test_doctor_names_a_silent_exoskeleton(fes_bench, capsys) -> None:  # type: ignore[no-untyped-def]
    path, emu = fes_bench
    emu.fault({"board": "exoskeleton", "fault": "silent"})
    rc = cli.main(["doctor", str(path), "--no-emulator", "--listen", "0.4", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1 and "bus exoskeleton: exoskeleton (node 16) is silent" in report["problems"]


def _text(status: dict) -> str:  # type: ignore[type-arg]
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(render(status))
    return console.export_text()


def test_status_draws_each_rigs_task_line_from_its_plug_in() -> None:
    finger = {"rigs": {"f": {"kind": "finger"}}, "task": {"switch_travel_cm": 0.5}}
    assert "switch travel 0.50 cm" in _text(finger)
    other = {"rigs": {"p": {"kind": "not_installed_here"}}, "task": {"angle_rad": 0.25}}
    text = _text(other)
    assert "task angle_rad 0.25" in text and "switch travel" not in text


def test_policy_lists_each_rigs_default_makers(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["policy", "--help"])
    out = capsys.readouterr().out
    assert "demo-playback" in out and "(finger)" in out and "fes-pid" in out and "(fes_elbow)" in out


def test_a_maker_refusal_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    finger = ROOT / "configs" / "finger.toml"
    assert cli.main(["policy", "fes-pid", "--config", str(finger), "--out", str(tmp_path / "p.spol")]) == 2
    err = capsys.readouterr().err
    assert err == f"spinal policy fes-pid: {finger} has no fes_elbow rig\n"


def test_dbc_refuses_a_rig_that_writes_no_table_for_its_bus(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["dbc", str(FES)]) == 2
    err = capsys.readouterr().err
    assert "rig fes: no DBC for rig kind 'fes_elbow'" in err and err.count("\n") == 1
