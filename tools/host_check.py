"""`spinal doctor --host [CONFIG]`: is this machine set up so a real-time run keeps its deadlines?

It reads what the kernel says about itself (the preemption model, isolated CPUs, each CPU's frequency
governor, this user's real-time and memory-lock limits and capabilities, the timer slack, USB-serial
latency timers) and, given a config, which CPUs its loop, emulator and control process would use and
whether those are set apart. Each finding is `ok` or `warn` with the fix; warnings never fail the
command (exit 0), because a laptop can still run the emulator, only not keep real-time promises.

Every file is read under a root (`/` on a live machine), so the parsers are tested on fixture trees;
the one live probe is a SCHED_FIFO attempt on a throw-away thread, to catch what limits cannot show
(a container whose cgroup gives real-time tasks no runtime refuses even root).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import threading
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from spinal.firmware_host.config import ConfigError, DaemonConfig, load_config
from spinal.rt import strict_json

__all__ = ["Check", "HostFiles", "host_checks", "parse_cpu_list", "run_host_check"]

Status = Literal["ok", "warn"]
CAP_IPC_LOCK = 14
CAP_SYS_NICE = 23
DEFAULT_FIFO_PRIORITY = 50  # what the shipped configs ask for
DEFAULT_SPIN_MARGIN_US = 200.0  # [loop] spin_margin_us's default
MAX_LATENCY_TIMER_MS = 1
_LIMITS = {"Max realtime priority": "rtprio", "Max locked memory": "memlock"}
LIMITS_CONF = "/etc/security/limits.d/99-realtime.conf"


@dataclass(frozen=True)
class Check:
    """One finding: what was looked at, ok or warn, what was found and (on warn) what to do."""

    name: str
    status: Status
    found: str
    fix: str = ""


@dataclass(frozen=True)
class HostFiles:
    """The kernel's files under `root`: "/" on a live machine, a fixture tree in tests."""

    root: Path = Path("/")

    @property
    def live(self) -> bool:
        return self.root == Path("/")

    def read(self, path: str) -> str | None:
        """The file's text, stripped; None when it is missing or unreadable (debugfs without root)."""
        try:
            return (self.root / path.lstrip("/")).read_text(errors="replace").strip()
        except OSError:
            return None

    def cpu_files(self, name: str) -> dict[int, str | None]:
        """`name` under /sys/devices/system/cpu/cpuN/ for every CPU that has a cpuN folder."""
        base = self.root / "sys/devices/system/cpu"
        out: dict[int, str | None] = {}
        for folder in sorted(base.glob("cpu[0-9]*")):
            cpu = int(folder.name[3:])
            out[cpu] = self.read(f"sys/devices/system/cpu/{folder.name}/{name}")
        return out

    def usb_serial_latency(self) -> dict[str, str | None]:
        """Every USB-serial adapter's latency timer (ms), by tty name."""
        base = self.root / "sys/bus/usb-serial/devices"
        return {
            p.name: self.read(f"sys/bus/usb-serial/devices/{p.name}/latency_timer")
            for p in sorted(base.glob("*"))
        }


# --- parsers of the kernel's text ------------------------------------------------------------------------


def parse_cpu_list(text: str | None) -> frozenset[int]:
    """A kernel CPU list ("0-3,8", "2-7:2/4" = the first 2 of every 4); bad items are skipped."""
    cpus: set[int] = set()
    for item in (text or "").replace(" ", "").split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+)(?::(\d+)/(\d+))?)?", item)
        if not m:
            continue
        lo = int(m[1])
        hi = int(m[2]) if m[2] else lo
        used, group = (int(m[3]), int(m[4])) if m[3] else (1, 1)
        if hi < lo or group == 0:
            continue
        cpus.update(c for c in range(lo, hi + 1) if (c - lo) % group < used)
    return frozenset(cpus)


def format_cpus(cpus: Iterable[int]) -> str:
    """CPUs as the kernel writes them: 0-3,8."""
    out: list[str] = []
    run: list[int] = []
    for c in sorted(set(cpus)):
        if run and c != run[-1] + 1:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
            run = []
        run.append(c)
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(out) or "none"


def cmdline_value(cmdline: str | None, key: str) -> str | None:
    """The value of `key=` on the kernel command line (the last one counts, as for the kernel)."""
    value = None
    for token in (cmdline or "").split():
        if token == "--":
            break
        if token.startswith(key + "="):
            value = token[len(key) + 1 :]
    return value


def parse_isolcpus(cmdline: str | None) -> frozenset[int]:
    """The CPUs of `isolcpus=[flags,]LIST`: its flags (nohz, domain, managed_irq) are no CPU items."""
    return parse_cpu_list(cmdline_value(cmdline, "isolcpus"))


def preempt_model(
    version: str | None, realtime: str | None, debug_preempt: str | None, cmdline: str | None
) -> tuple[str, str]:
    """The kernel's preemption model (PREEMPT_RT, full, lazy, voluntary, none or unknown), and how it
    was told: from /sys/kernel/realtime, the version string, debugfs or the boot command line."""
    tokens = (version or "").split()
    if realtime == "1":
        return "PREEMPT_RT", "/sys/kernel/realtime is 1"
    if "PREEMPT_RT" in tokens:
        return "PREEMPT_RT", "a PREEMPT_RT kernel"
    if "PREEMPT_DYNAMIC" in tokens:
        active = re.search(r"\((\w+)\)", debug_preempt or "")
        if active:
            return active[1], "a PREEMPT_DYNAMIC kernel, as /sys/kernel/debug/sched/preempt says"
        chosen = cmdline_value(cmdline, "preempt")
        if chosen:
            return chosen, f"a PREEMPT_DYNAMIC kernel booted with preempt={chosen}"
        return "unknown", "a PREEMPT_DYNAMIC kernel; its mode is in /sys/kernel/debug/sched/preempt (root)"
    if "PREEMPT" in tokens:
        return "full", "a PREEMPT kernel"
    return "voluntary or none", "a kernel built without preemption of kernel code"


def parse_capabilities(status: str | None) -> int:
    """The effective capability bits (CapEff) of /proc/self/status; 0 when absent."""
    m = re.search(r"^CapEff:\s*([0-9a-fA-F]+)", status or "", re.M)
    return int(m[1], 16) if m else 0


def parse_limits(limits: str | None) -> dict[str, int | None]:
    """RLIMIT_RTPRIO and RLIMIT_MEMLOCK soft values from /proc/self/limits; None is unlimited."""
    out: dict[str, int | None] = {}
    for line in (limits or "").splitlines():
        for label, key in _LIMITS.items():
            if line.startswith(label):
                soft = line[len(label) :].split()[0]
                out[key] = None if soft == "unlimited" else int(soft)
    return out


def allowed_cpus(status: str | None) -> frozenset[int]:
    """Cpus_allowed_list of /proc/self/status: the CPUs this process may use (affinity and cpuset)."""
    m = re.search(r"^Cpus_allowed_list:\s*(\S+)", status or "", re.M)
    return parse_cpu_list(m[1]) if m else frozenset()


# --- the checks ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Wanted:
    """What a config asks of the host (or the defaults, without one)."""

    fifo_priority: int = DEFAULT_FIFO_PRIORITY
    mlockall: bool = True
    spin_margin_us: float = DEFAULT_SPIN_MARGIN_US
    loop_cpus: tuple[int, ...] | None = None
    emulator_cpus: tuple[int, ...] | None = None
    control_cpus: tuple[int, ...] | None = None
    emulator: bool = False  # a rig's emulator runs in its own process
    control: bool = False
    serial_ports: tuple[str, ...] = ()
    config: str | None = None

    @classmethod
    def from_config(cls, config: DaemonConfig) -> Wanted:
        p = config.process
        return cls(
            fifo_priority=p.sched_fifo_priority or DEFAULT_FIFO_PRIORITY,
            mlockall=p.mlockall,
            spin_margin_us=config.spin_margin_us,
            loop_cpus=p.cpu_affinity,
            emulator_cpus=p.emulator_cpu_affinity,
            control_cpus=p.control_cpu_affinity,
            emulator=any(r.emulator_section().get("enabled") for r in config.rigs),
            control=config.control.enabled,
            serial_ports=tuple(b.address for b in config.buses if b.kind == "serial"),
            config=str(config.source) if config.source else None,
        )


def _kernel(files: HostFiles) -> Check:
    version = files.read("proc/sys/kernel/version")
    model, how = preempt_model(
        version,
        files.read("sys/kernel/realtime"),
        files.read("sys/kernel/debug/sched/preempt"),
        files.read("proc/cmdline"),
    )
    found = f"preemption model {model}: {how} ({version or 'version unreadable'})"
    if model == "PREEMPT_RT":
        return Check("kernel", "ok", found)
    return Check(
        "kernel",
        "warn",
        found,
        "boot a PREEMPT_RT kernel (Debian: apt install linux-image-rt-amd64; Ubuntu: the Ubuntu Pro "
        "real-time kernel, or Linux 6.12+ built with CONFIG_PREEMPT_RT); until then at least boot with "
        "preempt=full on a PREEMPT_DYNAMIC kernel",
    )


def _isolated(files: HostFiles) -> frozenset[int]:
    cmdline = files.read("proc/cmdline")
    return (
        parse_cpu_list(files.read("sys/devices/system/cpu/isolated"))
        | parse_isolcpus(cmdline)
        | parse_cpu_list(files.read("sys/fs/cgroup/cpuset.cpus.isolated"))
    )


def suggest_cpus(wanted: Wanted, allowed: frozenset[int], isolated: frozenset[int]) -> tuple[int, list[int]]:
    """A CPU for the loop (the config's, else an isolated one, else the last) and the CPUs for the rest."""
    loop = wanted.loop_cpus[0] if wanted.loop_cpus else max(isolated & allowed or allowed or {0})
    rest = sorted(allowed - {loop} - isolated) or sorted(allowed - {loop})
    return loop, rest


def _isolation(files: HostFiles, wanted: Wanted, allowed: frozenset[int]) -> Check:
    isolated = _isolated(files)
    nohz = parse_cpu_list(files.read("sys/devices/system/cpu/nohz_full"))
    found = f"isolated CPUs {format_cpus(isolated)}; nohz_full {format_cpus(nohz)}"
    spare, _ = suggest_cpus(wanted, allowed, frozenset())
    fix = (
        f"boot with isolcpus={spare} nohz_full={spare} rcu_nocbs={spare} (or give CPU {spare} a cgroup v2 "
        f"cpuset partition of type isolated) and set [process] cpu_affinity = [{spare}]"
    )
    if not isolated:
        return Check(
            "isolated CPUs", "warn", found + ": every job on this machine may run on the loop's CPU", fix
        )
    if wanted.loop_cpus is not None and not set(wanted.loop_cpus) <= isolated:
        outside = format_cpus(set(wanted.loop_cpus) - isolated)
        return Check("isolated CPUs", "warn", found + f"; the loop's CPU {outside} is not one of them", fix)
    return Check("isolated CPUs", "ok", found)


def _governors(files: HostFiles) -> Check:
    governors = files.cpu_files("cpufreq/scaling_governor")
    known = {cpu: g for cpu, g in governors.items() if g}
    if not known:
        return Check(
            "CPU governor",
            "warn",
            "no cpufreq governor here (a VM, or the firmware sets the clock)",
            "on a lab PC set the firmware (BIOS) to maximum performance: no deep C-states, no power "
            "saving clock changes",
        )
    slow = {cpu: g for cpu, g in known.items() if g != "performance"}
    found = ", ".join(f"cpu{cpu} {g}" for cpu, g in sorted(known.items()))
    if slow:
        return Check(
            "CPU governor",
            "warn",
            found,
            "sudo cpupower frequency-set -g performance (Debian: linux-cpupower; Ubuntu: "
            "linux-tools-generic; Fedora: kernel-tools), or write performance to "
            "/sys/devices/system/cpu/cpu*/cpufreq/scaling_governor",
        )
    return Check("CPU governor", "ok", found)


def _try_fifo(priority: int) -> str | None:
    """None when this process may switch a thread to SCHED_FIFO `priority`, else the OS's refusal."""
    refusal: list[str] = []

    def attempt() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            refusal.append(os.strerror(exc.errno or 0))

    thread = threading.Thread(target=attempt, name="fifo-probe")
    thread.start()
    thread.join()
    return refusal[0] if refusal else None


def _fifo(files: HostFiles, wanted: Wanted, caps: int, limits: dict[str, int | None]) -> Check:
    priority = wanted.fifo_priority
    rtprio = limits.get("rtprio", 0)
    has_cap = bool(caps >> CAP_SYS_NICE & 1)
    runtime = files.read("proc/sys/kernel/sched_rt_runtime_us")
    how = "CAP_SYS_NICE" if has_cap else f"RLIMIT_RTPRIO {'unlimited' if rtprio is None else rtprio}"
    found = f"priority {priority} asked; {how}; sched_rt_runtime_us {runtime or 'unreadable'}"
    fix = (
        f"let this user's group have real-time priority: `@realtime - rtprio 98` in {LIMITS_CONF}, "
        "then `sudo groupadd -f realtime && sudo usermod -aG realtime $USER` and log in again "
        "(a systemd service: LimitRTPRIO=98)"
    )
    permitted = has_cap or rtprio is None or rtprio >= priority
    if not permitted:
        return Check("SCHED_FIFO", "warn", found + ": refused", fix)
    if runtime == "0":
        return Check(
            "SCHED_FIFO",
            "warn",
            found + ": real-time tasks get no CPU time",
            "sudo sysctl kernel.sched_rt_runtime_us=950000",
        )
    if files.live:
        refusal = _try_fifo(priority)
        if refusal:
            return Check(
                "SCHED_FIFO",
                "warn",
                found + f": the limits allow it but the kernel refused ({refusal})",
                "in a container, give its cgroup real-time runtime (cpu.rt_runtime_us) or run it with "
                "--cap-add SYS_NICE; else " + fix,
            )
    return Check("SCHED_FIFO", "ok", found + ": allowed")


def _memlock(wanted: Wanted, caps: int, limits: dict[str, int | None]) -> Check:
    memlock = limits.get("memlock", 0)
    has_cap = bool(caps >> CAP_IPC_LOCK & 1)
    shown = "unlimited" if memlock is None else f"{memlock / 2**20:g} MiB"
    found = f"RLIMIT_MEMLOCK {shown}" + ("; CAP_IPC_LOCK" if has_cap else "")
    fix = (
        f"`@realtime - memlock unlimited` in {LIMITS_CONF} (and the group as for SCHED_FIFO; a systemd "
        "service: LimitMEMLOCK=infinity)"
    )
    if not wanted.mlockall:
        return Check(
            "memory lock",
            "warn",
            found + "; the config does not ask for it ([process] mlockall = false)",
            "set [process] mlockall = true so no page fault delays a tick",
        )
    if has_cap or memlock is None:
        return Check("memory lock", "ok", found + ": mlockall allowed")
    return Check(
        "memory lock",
        "warn",
        found + ": mlockall locks the whole process (hundreds of MiB for a rig's daemon) and is refused",
        fix,
    )


def _timer_slack(files: HostFiles, wanted: Wanted) -> Check:
    slack = files.read("proc/self/timerslack_ns")
    if slack is None or not slack.isdigit():
        return Check(
            "timer slack", "warn", "unreadable (/proc/self/timerslack_ns)", "a Linux kernel of 4.6 or later"
        )
    slack_us = int(slack) / 1000
    found = (
        f"{slack_us:g} µs for ordinary threads (SCHED_FIFO threads sleep without slack); "
        f"[loop] spin_margin_us {wanted.spin_margin_us:g}"
    )
    if slack_us >= wanted.spin_margin_us:
        return Check(
            "timer slack",
            "warn",
            found + ": a late wake-up eats the whole spin margin",
            "raise [loop] spin_margin_us above the slack, or get SCHED_FIFO for the loop",
        )
    return Check("timer slack", "ok", found)


def _cores(files: HostFiles, wanted: Wanted, online: frozenset[int], allowed: frozenset[int]) -> list[Check]:
    checks: list[Check] = []
    needed = 2 + (1 if wanted.emulator else 0)
    found = f"{len(online)} online ({format_cpus(online)}), this process may use {format_cpus(allowed)}"
    if len(allowed) < needed:
        why = "one for the loop alone, one for the rest" + (
            ", one for the emulator" if wanted.emulator else ""
        )
        checks.append(
            Check(
                "CPUs",
                "warn",
                found + f": fewer than {needed} ({why})",
                "run real-time on a machine with more cores, or keep other jobs off it while it runs",
            )
        )
    else:
        checks.append(Check("CPUs", "ok", found))
    isolated = _isolated(files)
    for name, cpus, used, key in (
        ("loop CPUs", wanted.loop_cpus, True, "cpu_affinity"),
        ("emulator CPUs", wanted.emulator_cpus, wanted.emulator, "emulator_cpu_affinity"),
        ("control CPUs", wanted.control_cpus, wanted.control, "control_cpu_affinity"),
    ):
        if not used:
            continue
        if cpus is None:
            loop, rest = suggest_cpus(wanted, allowed, isolated)
            suggestion = [loop] if key == "cpu_affinity" else rest
            where = "any CPU, beside other jobs" if key == "cpu_affinity" else "any CPU, the loop's included"
            checks.append(
                Check(
                    name,
                    "warn",
                    f"[process] {key} unset: runs on {where}",
                    f"set [process] {key} = {suggestion}",
                )
            )
            continue
        missing = set(cpus) - allowed
        if missing:
            checks.append(
                Check(
                    name,
                    "warn",
                    f"{key} = {list(cpus)}: CPU {format_cpus(missing)} is not "
                    f"online or not allowed to this process",
                    f"pick from {format_cpus(allowed)}",
                )
            )
            continue
        checks.append(Check(name, "ok", f"{key} = {list(cpus)}"))
    if wanted.loop_cpus is not None:
        checks.append(_siblings(files, wanted.loop_cpus, isolated))
    return checks


def _siblings(files: HostFiles, loop: tuple[int, ...], isolated: frozenset[int]) -> Check:
    siblings = files.cpu_files("topology/thread_siblings_list")
    shared = set()
    for cpu in loop:
        shared |= parse_cpu_list(siblings.get(cpu)) - set(loop)
    busy = shared - isolated
    smt = files.read("sys/devices/system/cpu/smt/control")
    found = (
        f"the loop's CPUs {format_cpus(loop)} share a core with {format_cpus(shared)}; SMT {smt or 'unknown'}"
    )
    if busy:
        return Check(
            "SMT siblings",
            "warn",
            found,
            f"isolate {format_cpus(busy)} too, or turn SMT off "
            "(echo off | sudo tee /sys/devices/system/cpu/smt/control)",
        )
    return Check("SMT siblings", "ok", found)


def _latency_timers(files: HostFiles, wanted: Wanted) -> Check:
    timers = files.usb_serial_latency()
    names = [Path(os.path.realpath(p)).name if files.live else Path(p).name for p in wanted.serial_ports]
    relevant = {n: t for n, t in timers.items() if n in names} if names else timers
    if not relevant:
        where = "for the config's serial ports" if names else "on this machine"
        return Check("USB latency timer", "ok", f"no USB-serial adapter (ttyUSB*) {where}")
    found = ", ".join(f"{n} {t or '?'} ms" for n, t in sorted(relevant.items()))
    slow = [n for n, t in relevant.items() if not (t and t.isdigit() and int(t) <= MAX_LATENCY_TIMER_MS)]
    if slow:
        return Check(
            "USB latency timer",
            "warn",
            found + ": an FTDI adapter holds received bytes this long before passing them on",
            f"echo 1 | sudo tee /sys/bus/usb-serial/devices/{slow[0]}/latency_timer (for good: a udev rule, "
            "see docs/host-setup.md)",
        )
    return Check("USB latency timer", "ok", found)


def host_checks(files: HostFiles, wanted: Wanted) -> list[Check]:
    """Every check, in the order a lab fixes them: kernel, CPUs, clocks, permissions, adapters."""
    status = files.read("proc/self/status")
    online = parse_cpu_list(files.read("sys/devices/system/cpu/online"))
    allowed = allowed_cpus(status) or online
    caps = parse_capabilities(status)
    limits = parse_limits(files.read("proc/self/limits"))
    return [
        _kernel(files),
        _isolation(files, wanted, allowed),
        *_cores(files, wanted, online, allowed),
        _governors(files),
        _fifo(files, wanted, caps, limits),
        _memlock(wanted, caps, limits),
        _timer_slack(files, wanted),
        _latency_timers(files, wanted),
    ]


def report(checks: list[Check], wanted: Wanted) -> dict[str, Any]:
    """The JSON form: every check, and how many warned."""
    return {
        "config": wanted.config,
        "checks": [asdict(c) for c in checks],
        "warnings": sum(c.status == "warn" for c in checks),
    }


def format_checks(checks: list[Check], wanted: Wanted) -> str:
    """The text form: one line a check, its fix indented below a warning."""
    head = "spinal doctor --host: this machine for real-time runs"
    lines = [head + (f" (config {wanted.config})" if wanted.config else " (no config: the defaults)")]
    width = max(len(c.name) for c in checks)
    for c in checks:
        lines.append(f"  {c.status:<4}  {c.name:<{width}}  {c.found}")
        if c.status == "warn" and c.fix:
            lines.append(f"  {'':<4}  {'':<{width}}  fix: {c.fix}")
    warnings = sum(c.status == "warn" for c in checks)
    lines.append(f"  {warnings} warning{'s' if warnings != 1 else ''}; docs/host-setup.md explains each")
    return "\n".join(lines)


def run_host_check(args: argparse.Namespace) -> int:
    """The CLI entry: 0 whatever was found (warnings included), 2 when the config cannot be read."""
    wanted = Wanted()
    if args.config:
        try:
            wanted = Wanted.from_config(load_config(args.config))
        except (ConfigError, OSError) as exc:
            print(f"spinal doctor: {exc}", file=sys.stderr)
            return 2
    checks = host_checks(HostFiles(), wanted)
    print(strict_json.dumps(report(checks, wanted)) if args.json else format_checks(checks, wanted))
    return 0
