"""Process setup for the real-time loop: CPU affinity, SCHED_FIFO, mlockall, and a GC pause.

The loop thread, the emulator process and the control process can each be kept to CPUs of their
own (`cpu_affinity`, `emulator_cpu_affinity`, `control_cpu_affinity`); a child process is started
with its CPUs (`start_pinned`), so not even its first thread runs on the loop's.

Every request is best effort: an unprivileged run (a laptop, CI, a container without
``CAP_SYS_NICE`` / ``CAP_IPC_LOCK``) must still start, so refusals are reported with the OS's own
error text, never raised. The daemon logs ``ProcessReport.describe()`` at start-up.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, TypeVar

__all__ = [
    "ProcessConfig",
    "ProcessReport",
    "SetupItem",
    "apply_process_setup",
    "gc_paused",
    "start_pinned",
]

log = logging.getLogger(__name__)

# Linux values on x86, arm and riscv (alpha, powerpc and sparc use other numbers).
MCL_CURRENT = 1
MCL_FUTURE = 2

Status = Literal["granted", "refused", "not requested"]


@dataclass(frozen=True)
class ProcessConfig:
    """What to ask the OS for; ``None`` / ``False`` leaves the item untouched."""

    cpu_affinity: tuple[int, ...] | None = None
    sched_fifo_priority: int | None = None
    mlockall: bool = False
    gc_freeze: bool = True
    # CPython hands the GIL to a waiting thread only every switch interval (5 ms by default): a
    # loop thread woken while another thread runs Python would wait that long for its deadline.
    gil_switch_interval_us: float | None = None
    emulator_cpu_affinity: tuple[int, ...] | None = None
    control_cpu_affinity: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        """Each CPU list non-empty, no CPU twice, and none of the loop's CPUs given to another process."""
        named = {
            "cpu_affinity": self.cpu_affinity,
            "emulator_cpu_affinity": self.emulator_cpu_affinity,
            "control_cpu_affinity": self.control_cpu_affinity,
        }
        for key, cpus in named.items():
            if cpus is None:
                continue
            if not cpus:
                raise ValueError(f"{key} = []: list at least one CPU, or leave the key out")
            bad = [c for c in cpus if c < 0]
            if bad:
                # A CPU this machine lacks is the OS's to refuse at start (reported, as every item is).
                raise ValueError(f"{key} = {list(cpus)}: CPU {bad[0]} is not a CPU number (0 or more)")
            if len(set(cpus)) != len(cpus):
                raise ValueError(f"{key} = {list(cpus)}: a CPU is listed twice")
        loop = set(self.cpu_affinity or ())
        for key in ("emulator_cpu_affinity", "control_cpu_affinity"):
            shared = sorted(loop & set(named[key] or ()))
            if shared:
                raise ValueError(
                    f"{key} = {list(named[key] or ())} shares CPU {shared[0]} with cpu_affinity = "
                    f"{list(self.cpu_affinity or ())}: the loop's CPUs are its own"
                )


@dataclass(frozen=True)
class SetupItem:
    """Outcome of one request; ``detail`` holds the value granted or the OS error text."""

    status: Status = "not requested"
    detail: str = ""

    def describe(self) -> str:
        """Compact ``status (detail)`` for the one-line report."""
        return f"{self.status} ({self.detail})" if self.detail else self.status


@dataclass(frozen=True)
class ProcessReport:
    """What the OS granted, so a run's latency numbers can be read in context."""

    cpu_affinity: SetupItem = field(default_factory=SetupItem)
    sched_fifo: SetupItem = field(default_factory=SetupItem)
    mlockall: SetupItem = field(default_factory=SetupItem)
    gc_freeze: bool = False
    gil_switch_interval: SetupItem = field(default_factory=SetupItem)
    # Filled in by whoever started those processes (`start_pinned` says what each was granted).
    emulator_cpu_affinity: SetupItem = field(default_factory=SetupItem)
    control_cpu_affinity: SetupItem = field(default_factory=SetupItem)

    @property
    def all_granted(self) -> bool:
        """True when nothing that was requested was refused."""
        return all(item.status != "refused" for item in (self.cpu_affinity, self.sched_fifo, self.mlockall))

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for telemetry headers and the control channel."""
        return asdict(self)

    def describe(self) -> str:
        """One line for the start-up log (the other processes' CPUs only where they were asked for)."""
        line = (
            f"affinity: {self.cpu_affinity.describe()}; "
            f"sched_fifo: {self.sched_fifo.describe()}; "
            f"mlockall: {self.mlockall.describe()}; "
            f"gc_freeze: {'on' if self.gc_freeze else 'off'}; "
            f"GIL switch interval: {self.gil_switch_interval.describe()}"
        )
        for name, item in (("emulator", self.emulator_cpu_affinity), ("control", self.control_cpu_affinity)):
            if item.status != "not requested":
                line += f"; {name} affinity: {item.describe()}"
        return line


def _os_error_text(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.errno is not None:
        return os.strerror(exc.errno)
    return str(exc) or type(exc).__name__


def _set_affinity(cpus: tuple[int, ...]) -> SetupItem:
    if not hasattr(os, "sched_setaffinity"):
        return SetupItem("refused", "sched_setaffinity not supported on this platform")
    try:
        os.sched_setaffinity(0, cpus)
        granted = sorted(os.sched_getaffinity(0))
    except (OSError, ValueError, OverflowError) as exc:
        return SetupItem("refused", _os_error_text(exc))
    return SetupItem("granted", ",".join(str(c) for c in granted))


P = TypeVar("P")


def start_pinned(cpus: tuple[int, ...] | None, start: Callable[[], P]) -> tuple[P, SetupItem]:
    """Call `start` (which starts a process) with the calling thread kept to `cpus`, then give the thread
    its CPUs back. A child inherits the mask of the thread that forked it, so the new process runs on
    `cpus` from its first instruction: pinning it after it started would race its first threads."""
    if cpus is None:
        return start(), SetupItem()
    if not hasattr(os, "sched_setaffinity"):
        return start(), SetupItem("refused", "sched_setaffinity not supported on this platform")
    before = os.sched_getaffinity(0)
    granted = _set_affinity(tuple(cpus))
    try:
        return start(), granted
    finally:
        if granted.status == "granted":
            os.sched_setaffinity(0, before)


def _set_fifo(priority: int) -> SetupItem:
    if not hasattr(os, "sched_setscheduler"):
        return SetupItem("refused", "sched_setscheduler not supported on this platform")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError, OverflowError) as exc:
        return SetupItem("refused", _os_error_text(exc))
    return SetupItem("granted", f"priority {priority}")


def below_the_loop(loop_priority: int | None) -> None:
    """Run the calling thread SCHED_FIFO one step below the loop when the loop has a priority. A thread of
    the loop's process holds the GIL in stretches; preempted by another process mid-stretch, an ordinary
    thread would keep the loop waiting for the GIL until the scheduler came back to it."""
    if loop_priority is None or not hasattr(os, "sched_setscheduler"):
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, loop_priority - 1)))
    except (OSError, ValueError, OverflowError):
        log.debug("SCHED_FIFO below the loop not granted; the thread stays ordinary")


def _mlockall() -> SetupItem:
    libc_name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        fn = libc.mlockall
    except (OSError, AttributeError) as exc:
        return SetupItem("refused", f"mlockall unavailable: {exc}")
    fn.argtypes = [ctypes.c_int]
    fn.restype = ctypes.c_int
    if fn(MCL_CURRENT | MCL_FUTURE) != 0:
        return SetupItem("refused", os.strerror(ctypes.get_errno()))
    return SetupItem("granted", "MCL_CURRENT|MCL_FUTURE")


def apply_process_setup(cfg: ProcessConfig) -> ProcessReport:
    """Apply what ``cfg`` asks for, in order affinity → FIFO → mlockall; never raises on refusal.

    ``gc_freeze`` is only echoed here: the daemon applies it around the loop with ``gc_paused``.
    """
    affinity = SetupItem()
    fifo = SetupItem()
    lock = SetupItem()
    if cfg.cpu_affinity is not None:
        affinity = _set_affinity(tuple(cfg.cpu_affinity))
    if cfg.sched_fifo_priority is not None:
        fifo = _set_fifo(cfg.sched_fifo_priority)
    if cfg.mlockall:
        lock = _mlockall()
    switch = SetupItem()
    if cfg.gil_switch_interval_us is not None:
        sys.setswitchinterval(cfg.gil_switch_interval_us / 1e6)
        switch = SetupItem("granted", f"{sys.getswitchinterval() * 1e6:.0f} µs")
    report = ProcessReport(
        cpu_affinity=affinity,
        sched_fifo=fifo,
        mlockall=lock,
        gc_freeze=cfg.gc_freeze,
        gil_switch_interval=switch,
    )
    log.info("process setup: %s", report.describe())
    return report


@contextmanager
def gc_paused(enabled: bool = True, *, collect: bool = True) -> Iterator[None]:
    """Collect, freeze survivors and disable GC for the loop, so no collection pauses a tick.

    On exit, survivors are unfrozen and GC is re-enabled only if it was enabled before. Without
    `collect` (lockstep episodes, where a pause costs no deadline) GC is only disabled: no up-front
    collection and no freeze, since freezing each episode's predecessors' cyclic garbage into the oldest
    generation kept it from ever being collected (4 MB an episode of the FES rig, without bound).
    """
    if not enabled:
        yield
        return
    was_enabled = gc.isenabled()
    if collect:
        gc.collect()
        gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        if collect:
            gc.unfreeze()
        if was_enabled:
            gc.enable()
