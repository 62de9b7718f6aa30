"""A disk that fills under a run: the loop and the safety state go on untouched, the summary and the exit
code (7) still come, and each record that lost something says which file and how much.

The disk is filled for real: a file-size limit (RLIMIT_FSIZE, as `ulimit -f`: writes past it fail with
EFBIG) on a `spinal run` subprocess, and a 96 KiB tmpfs (ENOSPC) mounted in a user namespace where the
machine allows one.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest

from spinal.tools.cli import EXIT_RECORD_LOST, EXIT_REFUSED, EXIT_SAFE, run_exit_code
from spinal.tools.report import format_summary
from spinal.tools.telemetry import read

ROOT = Path(__file__).resolve().parents[1]
FINGER = ROOT / "configs" / "finger.toml"
LIMIT = 64 * 1024  # bytes a file may grow to: a 2 s finger run writes ~110 KB of rows, ~200 KB of frames

# Real time only: lenient timing, so that on a busy machine nothing but a real fault latches SAFE.
LENIENT = (
    ("encoder_max_age_periods = 2.0", "encoder_max_age_periods = 100.0"),
    ("heartbeat_timeout_s = 0.1", "heartbeat_timeout_s = 10.0"),
    ("max_consecutive_misses = 3", "max_consecutive_misses = 1000"),
    ("frozen_encoder_frames = 40", "frozen_encoder_frames = 100000"),
    ("watchdog_timeout_s = 0.05", "watchdog_timeout_s = 5.0"),
)


def limited(limit: int | None, *args: str) -> list[str]:
    """`spinal ARGS` in a process whose files may not grow past `limit` bytes."""
    spinal = [sys.executable, "-m", "spinal", *args]
    if limit is None:
        return spinal
    code = (
        "import os, resource, sys; "
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); "
        "os.execv(sys.executable, sys.argv[1:])"
    )
    return [sys.executable, "-c", code, *spinal]


def spinal_run(cmd: list[str], timeout: float = 180) -> tuple[int, dict[str, Any] | None, str]:
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    lines = proc.stdout.strip().splitlines()
    summary = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else None
    return proc.returncode, summary, proc.stderr


def run_args(out: Path, store: Path, *extra: str, config: Path = FINGER) -> list[str]:
    return [
        "run", str(config), "--duration", "2", "--json", "--no-control", "--store", str(store),
        "--telemetry", str(out / "t.tlm"), "--can-log", str(out / "can.log"), *extra,
    ]  # fmt: skip


def failures(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {f["record"]: f for f in summary["write_failures"]}


def check_records(summary: dict[str, Any], out: Path, error: str) -> None:
    """Each record says what it lost, and what it says it holds is what the file holds."""
    lost = failures(summary)
    tele = summary["rigs"]["finger"]["telemetry"]
    assert lost["telemetry"]["file"] == str(out / "t.tlm") and error in lost["telemetry"]["error"]
    assert lost["telemetry"]["rows_not_written"] == tele["not_written"] > 0
    assert len(read(out / "t.tlm").rows) == tele["rows"] > 0, "the file holds the rows it says it holds"
    assert tele["rows"] + tele["not_written"] + tele["dropped"] == summary["ticks"], "every row accounted"
    frames = summary["frames"]["ports"]["can0"]
    log = summary["can_log"]
    assert lost["CAN log"]["file"] == str(out / "can.log") and error in log["error"]
    assert lost["CAN log"]["frames_not_written"] == log["not_written"] > 0
    assert log["frames"] + log["not_written"] == frames["rx_frames"] + frames["tx_frames"]
    assert (out / "can.log").read_bytes().endswith(b"\n"), "a cut last line is cut off"
    assert len(list(can.CanutilsLogReader(str(out / "can.log")))) == log["frames"] > 0


def test_lockstep_on_a_full_disk_runs_as_on_an_empty_one(tmp_path: Path) -> None:
    """Same seed, with and without the limit: the same ticks and safety history, the limited telemetry a
    byte prefix of the full one; exit 7 with the summary instead of a traceback."""
    (tmp_path / "full").mkdir()
    (tmp_path / "free").mkdir()
    rc, summary, err = spinal_run(limited(LIMIT, *run_args(tmp_path / "full", tmp_path / "s1", "--lockstep")))
    rc_free, free, _ = spinal_run(limited(None, *run_args(tmp_path / "free", tmp_path / "s2", "--lockstep")))
    assert rc_free == 0 and free is not None
    assert rc == EXIT_RECORD_LOST, err
    assert summary is not None and "Traceback" not in err, err
    check_records(summary, tmp_path / "full", "EFBIG")
    finger, clean = summary["rigs"]["finger"], free["rigs"]["finger"]
    assert finger["safety_transitions"] == clean["safety_transitions"], "the safety state is untouched"
    assert [t["to"] for t in finger["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]
    assert summary["ticks"] == free["ticks"] and finger["task"] == clean["task"], "the loop is untouched"
    cut = (tmp_path / "full" / "t.tlm").read_bytes()
    assert len(cut) == LIMIT and (tmp_path / "free" / "t.tlm").read_bytes()[: len(cut)] == cut
    assert finger["telemetry_sha256"] != clean["telemetry_sha256"]
    assert (tmp_path / "full" / "t.tlm.stats.json").exists(), "the stats file is small enough to be written"
    text = format_summary(summary)
    lost = failures(summary)
    rows = lost["telemetry"]["rows_not_written"]
    assert f"NOT WRITTEN    telemetry {tmp_path / 'full' / 't.tlm'}: {rows} rows not written" in text
    assert f"{lost['CAN log']['frames_not_written']} frames not written, File too large (EFBIG)" in text


def test_real_time_on_a_full_disk_keeps_its_loop_and_its_rig(tmp_path: Path) -> None:
    """The CAN recorder and the telemetry writer hit the limit in their own threads; the run carries on."""
    text = FINGER.read_text()
    for old, new in LENIENT:
        assert old in text, old
        text = text.replace(old, new)
    (tmp_path / "policies").symlink_to(FINGER.parent / "policies")
    config = tmp_path / "finger.toml"
    config.write_text(text)
    (tmp_path / "out").mkdir()
    rc, summary, err = spinal_run(limited(LIMIT, *run_args(tmp_path / "out", tmp_path / "s", config=config)))
    assert summary is not None and "Traceback" not in err, err
    assert rc == EXIT_RECORD_LOST, (err, summary["rigs"]["finger"]["safety_transitions"])
    check_records(summary, tmp_path / "out", "EFBIG")
    finger = summary["rigs"]["finger"]
    assert [t["to"] for t in finger["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]
    assert finger["final_state"] == "IDLE"
    assert summary["ticks"] + summary["skipped"] >= 2 * 200, "the loop ran the whole duration"


def test_no_room_for_the_telemetry_header_refuses_the_run(tmp_path: Path) -> None:
    """A disk already full before the loop starts: refused (exit 2) in one line, nothing armed."""
    rc, summary, err = spinal_run(limited(200, *run_args(tmp_path, tmp_path / "s", "--lockstep")))
    assert rc == EXIT_REFUSED and summary is None
    assert err.strip().splitlines() == [
        f"spinal run: telemetry file {tmp_path / 't.tlm'}: cannot write its header (File too large (EFBIG))"
    ]


def _tmpfs_works(where: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(
        ["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {where}"],
        capture_output=True,
        timeout=30,
    )
    return probe.returncode == 0


def test_lockstep_on_a_tmpfs_that_fills_up(tmp_path: Path) -> None:
    """ENOSPC, not a limit: every file on a 96 KiB tmpfs, so the stats file finds no room either."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _tmpfs_works(disk):
        pytest.skip("no user namespace with a tmpfs mount on this machine")
    args = " ".join(run_args(disk, tmp_path / "s", "--lockstep"))
    script = f"mount -t tmpfs -o size=96k tmpfs {disk} && exec {sys.executable} -m spinal {args}"
    rc, summary, err = spinal_run(["unshare", "-rm", "sh", "-c", script])
    assert rc == EXIT_RECORD_LOST, err
    assert summary is not None and "Traceback" not in err, err
    lost = failures(summary)
    assert all("ENOSPC" in f["error"] for f in lost.values()), lost
    assert set(lost) == {"telemetry", "CAN log", "stats"}, lost
    finger = summary["rigs"]["finger"]
    assert [t["to"] for t in finger["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]


def test_a_rig_that_latched_safe_outranks_a_lost_record() -> None:
    transitions = [{"to": "SAFE", "from": "RUNNING", "cause": "x", "t_s": 1.0, "tick": 1}]
    summary = {
        "rigs": {"finger": {"safety_transitions": transitions, "arming_timeouts": 0}},
        "frames": {"ports": {"can0": {"lost": False}}},
        "write_failures": [{"record": "telemetry", "file": "t.tlm", "error": "x", "rows_not_written": 1}],
    }
    assert run_exit_code(summary) == EXIT_SAFE
    summary["rigs"]["finger"]["safety_transitions"] = []
    assert run_exit_code(summary) == EXIT_RECORD_LOST


def test_the_exit_code_is_documented(capsys: pytest.CaptureFixture[str]) -> None:
    from spinal.tools import cli

    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "7 a record (telemetry, CAN log, stats or plot) could not be written in full" in text
    docs = " ".join((ROOT / "docs" / "telemetry.md").read_text().split())
    assert "exits 7" in docs and "write_failures" in docs
