"""The emulator process lives and dies with its daemon: kill -9 of `spinal run` ends it (no orphan left
stepping a bench for nobody), and an emulator that dies under a running daemon is logged at once, is in
the summary, and its rig goes SAFE on the bus it lost.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from spinal.tools.cli import EXIT_BUS_LOST

ROOT = Path(__file__).resolve().parents[1]
FINGER = ROOT / "configs" / "finger.toml"

# Lenient timing, so that on a busy machine nothing but the lost bus latches SAFE.
LENIENT = (
    ("encoder_max_age_periods = 2.0", "encoder_max_age_periods = 100.0"),
    ("heartbeat_timeout_s = 0.1", "heartbeat_timeout_s = 10.0"),
    ("max_consecutive_misses = 3", "max_consecutive_misses = 1000"),
    ("frozen_encoder_frames = 40", "frozen_encoder_frames = 100000"),
    ("watchdog_timeout_s = 0.05", "watchdog_timeout_s = 5.0"),
)


def lenient_config(tmp_path: Path) -> Path:
    text = FINGER.read_text()
    for old, new in LENIENT:
        assert old in text, old
        text = text.replace(old, new)
    (tmp_path / "policies").symlink_to(FINGER.parent / "policies")
    path = tmp_path / "finger.toml"
    path.write_text(text)
    return path


def ended(pid: int) -> bool:
    """Gone, or a zombie nobody has reaped yet (it runs no more)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def wait_until(what: str, check, timeout_s: float) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.05)


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def start_run(tmp_path: Path, config: Path) -> tuple[subprocess.Popen[str], int, Path]:
    """A real-time `spinal run` until its rig runs; returns it, its emulator's pid and its telemetry."""
    tlm = tmp_path / "t.tlm"
    proc = subprocess.Popen(
        [sys.executable, "-m", "spinal", "run", str(config), "--duration", "0", "--no-control", "--json",
         "--store", str(tmp_path / "s"), "--telemetry", str(tlm)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip

    def running() -> bool:
        assert proc.poll() is None, proc.communicate()
        return tlm.exists() and tlm.stat().st_size > 250 * 200  # about a second of rows written

    wait_until("the run is armed and running", running, 90)
    (emulator,) = children(proc.pid)
    assert "sim serve" in Path(f"/proc/{emulator}/cmdline").read_text().replace("\0", " ")
    return proc, emulator, tlm


def test_kill_9_of_spinal_run_ends_its_emulator(tmp_path: Path) -> None:
    proc, emulator, _ = start_run(tmp_path, lenient_config(tmp_path))
    try:
        proc.kill()
        proc.communicate(timeout=30)
        wait_until("the orphaned emulator ends", lambda: ended(emulator), 15.0)  # ~0.2 s unloaded
    finally:
        if not ended(emulator):
            os.kill(emulator, signal.SIGKILL)


def test_an_emulator_that_dies_under_a_run_is_logged_and_in_the_summary(tmp_path: Path) -> None:
    proc, emulator, _ = start_run(tmp_path, lenient_config(tmp_path))
    try:
        os.kill(emulator, signal.SIGKILL)
        time.sleep(1.5)
        assert proc.poll() is None, "the daemon survives its emulator"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == EXIT_BUS_LOST, err
    assert f"the emulator process (pid {emulator}) killed by SIGKILL while in use" in err
    summary = json.loads(out.strip().splitlines()[-1])
    died = summary["emulator"]["died"]
    assert died["pid"] == emulator and died["how"] == "killed by SIGKILL" and died["after_s"] > 1.0
    assert summary["frames"]["ports"]["can0"]["lost"], "its adapter's pty is gone: the bus is lost"
    causes = [t["cause"] for t in summary["rigs"]["finger"]["safety_transitions"] if t["to"] == "SAFE"]
    # On a loaded machine the encoder may go stale (0.5 s) before the 20 failed reads that lose the bus.
    assert causes and (causes[0] == "bus lost: ['can0']" or "encoder stale" in causes[0]), causes


def test_a_clean_run_reports_no_emulator_death(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "spinal", "run", str(lenient_config(tmp_path)), "--duration", "1",
         "--no-control", "--json", "--store", str(tmp_path / "s")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["emulator"]["died"] is None and "emulator process" not in proc.stderr


# -- each of the two ways the emulator notices its parent is gone, alone --------------------------------

WATCHED = textwrap.dedent(
    """
    import os, signal, sys, time
    from pathlib import Path
    from spinal.device_sim import process

    parent, mode, marks = int(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
    signal.signal(signal.SIGTERM, lambda *_: (marks.joinpath("sigterm").touch(), os._exit(0)))
    if mode != "prctl":
        process.sys.platform = "elsewhere"  # as on a system without prctl: the pid watch alone
    poll = 0.05 if mode != "prctl" else 3600.0  # prctl alone: the watch would wake in an hour
    # "stuck": a clean stop that never ends; the watch ends the process itself after its grace
    done = (lambda: None) if mode == "stuck" else (lambda: os._exit(0))
    how = process.watch_parent(parent, lambda: (marks.joinpath("poll").touch(), done()), poll)
    marks.joinpath("ready").write_text(how)
    time.sleep(60)
    """
)
PARENT = textwrap.dedent(
    """
    import os, subprocess, sys, time
    child = subprocess.Popen([sys.executable, "-c", sys.argv[1], str(os.getpid()), *sys.argv[2:]])
    print(child.pid, flush=True)
    time.sleep(60)
    """
)


@pytest.mark.parametrize(
    ("mode", "how"),
    [("prctl", "PR_SET_PDEATHSIG"), ("poll", "parent pid polled"), ("stuck", "parent pid polled")],
)
def test_the_emulator_notices_its_parent_died_either_way(tmp_path: Path, mode: str, how: str) -> None:
    if mode == "prctl" and not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, WATCHED, mode, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    try:
        wait_until("the child watches its parent", (tmp_path / "ready").exists, 30)
        assert how in (tmp_path / "ready").read_text()
        parent.kill()
        parent.wait()
        wait_until("the child ends with its parent", lambda: ended(child), 15.0)  # < 2.5 s unloaded
        assert (tmp_path / ("sigterm" if mode == "prctl" else "poll")).exists()
    finally:
        if not ended(child):
            os.kill(child, signal.SIGKILL)
