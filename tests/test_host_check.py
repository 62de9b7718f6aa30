"""`spinal doctor --host`: the parsers of /proc and /sys fed the kernel's own text, whole fixture hosts
(a lab PC set up as docs/host-setup.md says, and a default desktop), and one real run on this machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from spinal.tools.host_check import (
    Check,
    HostFiles,
    Wanted,
    allowed_cpus,
    format_cpus,
    host_checks,
    parse_capabilities,
    parse_cpu_list,
    parse_isolcpus,
    parse_limits,
    preempt_model,
)

ROOT = Path(__file__).resolve().parents[1]

# /proc/self/limits as Linux writes it (the two lines the check reads, among the others).
LIMITS_DEFAULT = """Limit                     Soft Limit           Hard Limit           Units
Max cpu time              unlimited            unlimited            seconds
Max stack size            8388608              unlimited            bytes
Max locked memory         8388608              8388608              bytes
Max nice priority         0                    0
Max realtime priority     0                    0
Max realtime timeout      unlimited            unlimited            us
"""
LIMITS_REALTIME = LIMITS_DEFAULT.replace(
    "Max locked memory         8388608              8388608 ",
    "Max locked memory         unlimited            unlimited",
).replace(
    "Max realtime priority     0                    0", "Max realtime priority     98                   98"
)


def status(cap_eff: str, cpus: str) -> str:
    return f"Name:\tpython3\nUid:\t1000\t1000\t1000\t1000\nCapEff:\t{cap_eff}\nCpus_allowed_list:\t{cpus}\n"


def tree(root: Path, files: dict[str, str]) -> HostFiles:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")
    return HostFiles(root)


def lab_pc(root: Path, **override: str) -> HostFiles:
    """Eight CPUs, SMT off, CPUs 2-3 isolated, PREEMPT_RT, performance governors, the realtime group's
    limits, an FTDI adapter at 1 ms: docs/host-setup.md followed."""
    files = {
        "proc/sys/kernel/version": "#1 SMP PREEMPT_RT Debian 6.12.12-1 (2025-02-02)",
        "sys/kernel/realtime": "1",
        "proc/cmdline": "root=/dev/sda1 isolcpus=nohz,domain,2-3 nohz_full=2-3 rcu_nocbs=2-3",
        "sys/devices/system/cpu/online": "0-7",
        "sys/devices/system/cpu/isolated": "2-3",
        "sys/devices/system/cpu/nohz_full": "2-3",
        "sys/devices/system/cpu/smt/control": "off",
        "proc/self/status": status("0000000000000000", "0-7"),
        "proc/self/limits": LIMITS_REALTIME,
        "proc/self/timerslack_ns": "50000",
        "proc/sys/kernel/sched_rt_runtime_us": "950000",
        "sys/bus/usb-serial/devices/ttyUSB0/latency_timer": "1",
    }
    for cpu in range(8):
        files[f"sys/devices/system/cpu/cpu{cpu}/cpufreq/scaling_governor"] = "performance"
        files[f"sys/devices/system/cpu/cpu{cpu}/topology/thread_siblings_list"] = str(cpu)
    files.update(override)
    return tree(root, files)


def desktop(root: Path) -> HostFiles:
    """A distribution's defaults: PREEMPT_DYNAMIC booted preempt=none, nothing isolated, powersave, no
    real-time limits, an FTDI adapter at its factory 16 ms."""
    files = {
        "proc/sys/kernel/version": "#1 SMP PREEMPT_DYNAMIC Tue Jan  1 00:00:00 UTC 1980",
        "proc/cmdline": "quiet preempt=none -- init-args preempt=full",
        "sys/devices/system/cpu/online": "0-1",
        "sys/devices/system/cpu/isolated": "",
        "proc/self/status": status("0000000000000000", "0-1"),
        "proc/self/limits": LIMITS_DEFAULT,
        "proc/self/timerslack_ns": "50000",
        "proc/sys/kernel/sched_rt_runtime_us": "950000",
        "sys/bus/usb-serial/devices/ttyUSB0/latency_timer": "16",
    }
    for cpu in range(2):
        files[f"sys/devices/system/cpu/cpu{cpu}/cpufreq/scaling_governor"] = "powersave"
    return tree(root, files)


def by_name(checks: list[Check]) -> dict[str, Check]:
    return {c.name: c for c in checks}


# --- parsers ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "cpus"),
    [
        ("0-3,8", {0, 1, 2, 3, 8}),
        ("", set()),
        (None, set()),
        ("5", {5}),
        ("2-7:2/4", {2, 3, 6, 7}),  # the kernel's group syntax: the first 2 of every 4
        ("x,1,3-2", {1}),  # bad items skipped, never raised
    ],
)
def test_parse_cpu_list(text: str | None, cpus: set[int]) -> None:
    assert parse_cpu_list(text) == cpus


@given(st.sets(st.integers(0, 300), max_size=40))
@example(set())
@example({0, 1, 2, 5, 7, 8})
def test_cpu_lists_round_trip(cpus: set[int]) -> None:
    assert parse_cpu_list(format_cpus(cpus)) == cpus


@pytest.mark.parametrize(
    ("cmdline", "cpus"),
    [
        ("quiet isolcpus=nohz,domain,2-3 splash", {2, 3}),
        ("isolcpus=managed_irq,1", {1}),
        ("isolcpus=1,3", {1, 3}),
        ("quiet", set()),
        ("quiet -- isolcpus=1", set()),  # after "--" the words are init's, not the kernel's
    ],
)
def test_parse_isolcpus(cmdline: str, cpus: set[int]) -> None:
    assert parse_isolcpus(cmdline) == cpus


@pytest.mark.parametrize(
    ("version", "realtime", "debug", "cmdline", "model"),
    [
        ("#1 SMP PREEMPT_RT Debian 6.12.12-1", None, None, "", "PREEMPT_RT"),
        ("#1 SMP PREEMPT Mon", "1", None, "", "PREEMPT_RT"),  # the RT patch's /sys/kernel/realtime
        ("#1 SMP PREEMPT_DYNAMIC Tue", None, "none voluntary (full) lazy", "preempt=none", "full"),
        ("#1 SMP PREEMPT_DYNAMIC Tue", None, None, "quiet preempt=none", "none"),
        ("#1 SMP PREEMPT_DYNAMIC Tue", None, None, "quiet", "unknown"),
        ("#1 SMP PREEMPT Mon Jan 1", None, None, "", "full"),
        ("#1 SMP Mon Jan 1", None, None, "", "voluntary or none"),
    ],
)
def test_preempt_model(
    version: str, realtime: str | None, debug: str | None, cmdline: str, model: str
) -> None:
    assert preempt_model(version, realtime, debug, cmdline)[0] == model


def test_limits_capabilities_and_allowed_cpus_from_proc_text() -> None:
    assert parse_limits(LIMITS_DEFAULT) == {"memlock": 8388608, "rtprio": 0}
    assert parse_limits(LIMITS_REALTIME) == {"memlock": None, "rtprio": 98}
    caps = parse_capabilities(status("000001fffeffffff", "0-1"))
    assert caps >> 23 & 1 and caps >> 14 & 1 and not caps >> 24 & 1  # SYS_NICE, IPC_LOCK; no SYS_RESOURCE
    assert parse_capabilities("Name:\tx\n") == 0
    assert allowed_cpus(status("0", "0,2-3")) == {0, 2, 3}


# --- whole hosts -----------------------------------------------------------------------------------------


def test_a_lab_pc_set_up_as_the_page_says_passes_every_check(tmp_path: Path) -> None:
    wanted = Wanted(
        loop_cpus=(2,),
        emulator_cpus=(0,),
        control_cpus=(1,),
        emulator=True,
        control=True,
        serial_ports=("/dev/ttyUSB0",),
    )
    checks = host_checks(lab_pc(tmp_path), wanted)
    assert [c for c in checks if c.status != "ok"] == []
    names = by_name(checks)
    assert names["kernel"].found.startswith("preemption model PREEMPT_RT")
    assert names["isolated CPUs"].found.startswith("isolated CPUs 2-3")
    assert names["SCHED_FIFO"].found.endswith("allowed") and "RLIMIT_RTPRIO 98" in names["SCHED_FIFO"].found
    assert "ttyUSB0 1 ms" in names["USB latency timer"].found


def test_a_default_desktop_warns_with_the_fix_for_each(tmp_path: Path) -> None:
    wanted = Wanted(emulator=True, control=True, serial_ports=("/dev/ttyUSB0",))
    names = by_name(host_checks(desktop(tmp_path), wanted))
    warned = {n for n, c in names.items() if c.status == "warn"}
    assert warned == {
        "kernel",
        "isolated CPUs",
        "CPUs",
        "loop CPUs",
        "emulator CPUs",
        "control CPUs",
        "CPU governor",
        "SCHED_FIFO",
        "memory lock",
        "USB latency timer",
    }
    assert "preempt=none" in names["kernel"].found  # the kernel's own, not the one after "--"
    assert "PREEMPT_RT" in names["kernel"].fix
    assert "isolcpus=1" in names["isolated CPUs"].fix
    assert names["loop CPUs"].fix == "set [process] cpu_affinity = [1]"
    assert names["emulator CPUs"].fix == "set [process] emulator_cpu_affinity = [0]"
    assert "cpu0 powersave" in names["CPU governor"].found and "cpupower" in names["CPU governor"].fix
    assert "rtprio" in names["SCHED_FIFO"].fix and "limits.d" in names["SCHED_FIFO"].fix
    assert (
        "RLIMIT_MEMLOCK 8 MiB" in names["memory lock"].found
        and "memlock unlimited" in names["memory lock"].fix
    )
    assert "16 ms" in names["USB latency timer"].found
    assert "ttyUSB0/latency_timer" in names["USB latency timer"].fix
    assert names["timer slack"].status == "ok"


@pytest.mark.parametrize(
    ("override", "wanted", "name", "says"),
    [
        # The loop on a CPU that is not isolated, on a host that isolates others.
        ({}, Wanted(loop_cpus=(1,)), "isolated CPUs", "the loop's CPU 1 is not one of them"),
        # The loop's hyperthread sibling left to other work.
        (
            {
                "sys/devices/system/cpu/cpu2/topology/thread_siblings_list": "2,6",
                "sys/devices/system/cpu/smt/control": "on",
            },
            Wanted(loop_cpus=(2,)),
            "SMT siblings",
            "share a core with 6",
        ),
        # A CPU the machine does not have (or a cpuset withholds).
        ({}, Wanted(loop_cpus=(9,)), "loop CPUs", "CPU 9 is not online or not allowed"),
        # Real-time tasks given no runtime.
        ({"proc/sys/kernel/sched_rt_runtime_us": "0"}, Wanted(), "SCHED_FIFO", "get no CPU time"),
        # A priority above RLIMIT_RTPRIO.
        ({}, Wanted(fifo_priority=99), "SCHED_FIFO", "refused"),
        # The config asks for no memory lock.
        ({}, Wanted(mlockall=False), "memory lock", "mlockall = false"),
        # A spin margin shorter than the timer slack.
        ({}, Wanted(spin_margin_us=40.0), "timer slack", "eats the whole spin margin"),
        # No cpufreq (a VM).
        (
            {f"sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor": "" for c in range(8)},
            Wanted(),
            "CPU governor",
            "no cpufreq governor",
        ),
    ],
)
def test_each_misconfiguration_is_named(
    tmp_path: Path, override: dict[str, str], wanted: Wanted, name: str, says: str
) -> None:
    check = by_name(host_checks(lab_pc(tmp_path, **override), wanted))[name]
    assert check.status == "warn" and says in check.found and check.fix, check


def test_capabilities_stand_in_for_the_limits(tmp_path: Path) -> None:
    """Root with CAP_SYS_NICE and CAP_IPC_LOCK needs neither RLIMIT_RTPRIO nor RLIMIT_MEMLOCK."""
    host = desktop(tmp_path)
    (tmp_path / "proc/self/status").write_text(status("000001fffeffffff", "0-1"))
    names = by_name(host_checks(host, Wanted()))
    assert names["SCHED_FIFO"].status == "ok" and "CAP_SYS_NICE" in names["SCHED_FIFO"].found
    assert names["memory lock"].status == "ok" and "CAP_IPC_LOCK" in names["memory lock"].found


# --- this machine ----------------------------------------------------------------------------------------


def spinal(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "spinal", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_doctor_host_on_this_machine() -> None:
    """A real run: exit 0 with warnings, JSON with every check, what the kernel says quoted."""
    out = spinal("doctor", "--host", "configs/fes.toml", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    names = {c["name"]: c for c in doc["checks"]}
    assert {
        "kernel",
        "isolated CPUs",
        "CPUs",
        "loop CPUs",
        "emulator CPUs",
        "control CPUs",
        "CPU governor",
        "SCHED_FIFO",
        "memory lock",
        "timer slack",
        "USB latency timer",
    } <= set(names)
    assert all(c["status"] in ("ok", "warn") for c in doc["checks"])
    assert all(c["fix"] for c in doc["checks"] if c["status"] == "warn")
    assert doc["warnings"] == sum(c["status"] == "warn" for c in doc["checks"])
    version = Path("/proc/sys/kernel/version").read_text().strip()
    assert version in names["kernel"]["found"]
    assert f"this process may use {format_cpus(os.sched_getaffinity(0))}" in names["CPUs"]["found"]
    assert doc["config"].endswith("configs/fes.toml")
    text = spinal("doctor", "--host")
    assert text.returncode == 0 and text.stdout.startswith("spinal doctor --host: this machine")
    assert "docs/host-setup.md" in text.stdout.splitlines()[-1]


def test_doctor_without_a_config_or_host_is_refused_in_one_line() -> None:
    out = spinal("doctor")
    assert out.returncode == 2
    assert (
        out.stderr.strip() == "spinal doctor: give a CONFIG (the boards to check), or --host (this machine)"
    )
