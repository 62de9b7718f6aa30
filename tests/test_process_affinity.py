"""`[process] cpu_affinity`, `emulator_cpu_affinity`, `control_cpu_affinity`: the loop, the emulator
process and the control process each on CPUs of their own, read back from the kernel (/proc) while a
real `spinal run` runs, not from what the daemon says it asked for."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from spinal.firmware_host.config import ConfigError, parse_config
from spinal.rt.process import ProcessReport, SetupItem, start_pinned

ROOT = Path(__file__).resolve().parents[1]
FES = ROOT / "configs" / "fes.toml"
ALLOWED = sorted(os.sched_getaffinity(0))
two_cpus = pytest.mark.skipif(len(ALLOWED) < 2, reason="needs two CPUs this process may use")


def fes_with(process: dict[str, object]) -> None:
    raw = tomllib.loads(FES.read_text())
    raw["process"] = {**raw["process"], **process}
    parse_config(raw, FES.parent, FES)


@pytest.mark.parametrize(
    ("process", "message"),
    [
        (
            {"cpu_affinity": [1], "emulator_cpu_affinity": [0, 1]},
            "[process] emulator_cpu_affinity = [0, 1] shares CPU 1 with cpu_affinity = [1]: the loop's CPUs "
            "are its own",
        ),
        (
            {"cpu_affinity": [2, 3], "control_cpu_affinity": [3]},
            "[process] control_cpu_affinity = [3] shares CPU 3 with cpu_affinity = [2, 3]: the loop's CPUs "
            "are its own",
        ),
        ({"cpu_affinity": []}, "[process] cpu_affinity = []: list at least one CPU, or leave the key out"),
        (
            {"emulator_cpu_affinity": [-1]},
            "[process] emulator_cpu_affinity = [-1]: CPU -1 is not a CPU number (0 or more)",
        ),
        ({"control_cpu_affinity": [0, 0]}, "[process] control_cpu_affinity = [0, 0]: a CPU is listed twice"),
        (
            {"emulator_cpu_affinity": 0},
            "[process] emulator_cpu_affinity = 0: must be a list of whole numbers",
        ),
    ],
)
def test_cpu_lists_that_make_no_sense_are_refused_in_one_line(
    process: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError) as err:
        fes_with(process)
    assert str(err.value) == message


def test_separate_cpus_load() -> None:
    fes_with({"cpu_affinity": [1], "emulator_cpu_affinity": [0], "control_cpu_affinity": [0]})


def _first_mask(cpus: tuple[int, ...] | None) -> tuple[set[int], SetupItem]:
    """What a child sees of its own CPUs as its very first act, started through `start_pinned`."""
    proc, item = start_pinned(
        cpus,
        lambda: subprocess.Popen(
            [sys.executable, "-S", "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
            stdout=subprocess.PIPE,
            text=True,
        ),
    )
    out, _ = proc.communicate(timeout=30)
    return set(json.loads(out)), item


@two_cpus
def test_a_child_starts_on_its_cpus_and_the_caller_gets_its_own_back() -> None:
    before = os.sched_getaffinity(0)
    seen, item = _first_mask((ALLOWED[0],))
    assert seen == {ALLOWED[0]}
    assert item == SetupItem("granted", str(ALLOWED[0]))
    assert os.sched_getaffinity(0) == before


def test_unrequested_and_refused_affinity() -> None:
    before = os.sched_getaffinity(0)
    seen, item = _first_mask(None)
    assert seen == before and item.status == "not requested"
    seen, item = _first_mask((8191,))  # no such CPU here: the OS refuses, the child still starts
    assert item.status == "refused" and item.detail == "Invalid argument"
    assert seen == before and os.sched_getaffinity(0) == before


def test_the_other_processes_cpus_show_in_the_process_line_only_when_asked_for() -> None:
    plain = ProcessReport()
    assert "emulator" not in plain.describe() and "control" not in plain.describe()
    pinned = ProcessReport(
        emulator_cpu_affinity=SetupItem("granted", "0"),
        control_cpu_affinity=SetupItem("refused", "Invalid argument"),
    )
    assert pinned.describe().endswith(
        "; emulator affinity: granted (0); control affinity: refused (Invalid argument)"
    )


# --- the real processes of a real-time run ---------------------------------------------------------


def _mask(pid: int, tid: int) -> set[int] | None:
    try:
        text = Path(f"/proc/{pid}/task/{tid}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("Cpus_allowed_list:"):
            cpus: set[int] = set()
            for part in line.split()[1].split(","):
                lo, _, hi = part.partition("-")
                cpus.update(range(int(lo), int(hi or lo) + 1))
            return cpus
    return None


def _children(pid: int) -> dict[int, str]:
    """pid -> command line of every process whose parent is `pid`."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rpartition(")")[2].split()[1]) == pid:
            out[int(entry.name)] = cmdline
    return out


def _task_masks(pid: int) -> list[set[int] | None]:
    try:
        tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    except OSError:
        return []
    return [_mask(pid, tid) for tid in tids]


@two_cpus
def test_spinal_run_pins_its_loop_emulator_and_control_process(tmp_path: Path) -> None:
    loop, other = ALLOWED[-1], ALLOWED[0]
    config = tmp_path / "fes_pinned.toml"
    config.write_text(
        f'[rigs.fes]\ninclude = "{FES}"\n\n[loop]\nbase_hz = 25.0\n\n'
        f"[process]\ncpu_affinity = [{loop}]\n"
        f"emulator_cpu_affinity = [{other}]\ncontrol_cpu_affinity = [{other}]\n"
        "sched_fifo_priority = 50\n\n"
        '[store]\ndir = "store"\n\n[control]\nlisten = "127.0.0.1:0"\ntoken_file = "control.token"\n'
    )
    # Files, not pipes: a run on a loaded machine logs enough to fill a pipe nobody reads while polling.
    stdout, stderr = (tmp_path / "stdout").open("w+"), (tmp_path / "stderr").open("w+")
    run = subprocess.Popen(
        [sys.executable, "-m", "spinal", "run", str(config), "--duration", "4", "--json"],
        cwd=ROOT,
        stdout=stdout,
        stderr=stderr,
        text=True,
    )
    loop_masks: list[set[int] | None] = []
    child_masks: dict[str, list[set[int] | None]] = {"emulator": [], "control": []}
    deadline = time.monotonic() + 300  # a loaded machine can take a minute to start a run
    try:
        while run.poll() is None and time.monotonic() < deadline:
            # The loop is the main thread (its thread id is the process id), pinned once the run starts.
            loop_masks.append(_mask(run.pid, run.pid))
            for pid, cmdline in _children(run.pid).items():
                kind = (
                    "emulator"
                    if " sim serve " in cmdline
                    else "control"
                    if "firmware_host.control" in cmdline
                    else None
                )
                if kind:
                    child_masks[kind].extend(_task_masks(pid))
            if loop_masks[-1] == {loop} and all(child_masks.values()):
                break
            time.sleep(0.05)
        run.wait(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    out, err = (tmp_path / "stdout").read_text(), (tmp_path / "stderr").read_text()
    stdout.close()
    stderr.close()
    assert run.returncode in (0, 3), err[-3000:]  # 3: SAFE on a stall of this shared machine, no matter here
    assert {loop} in loop_masks, f"the loop thread never ran on CPU {loop} alone: {loop_masks[-5:]}"
    for kind, masks in child_masks.items():
        seen = [m for m in masks if m is not None]
        assert seen, f"no {kind} process seen"
        assert all(m == {other} for m in seen), f"{kind} threads on {seen}"
    summary = json.loads(out)
    assert summary["process"]["cpu_affinity"] == {"status": "granted", "detail": str(loop)}
    assert summary["process"]["emulator_cpu_affinity"] == {"status": "granted", "detail": str(other)}
    assert summary["process"]["control_cpu_affinity"] == {"status": "granted", "detail": str(other)}
    assert (
        f"emulator affinity: granted ({other}); control affinity: granted ({other})"
        in summary["process_described"]
    )
