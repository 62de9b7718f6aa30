"""The emulated bench in its own process (`spinal sim serve --config CONFIG --pty`), for real-time runs.

A board is not the daemon's thread: on a busy machine an in-process emulator thread that publishes
late looks to the daemon like a late board. Here it is a separate process behind USB-adapter ptys,
exactly as a bench is behind its adapters; the daemon opens the addresses it announces.

The two live and die together. The emulator is started with `--parent PID` and ends when that process
does, however it ends (kill -9 included): on Linux the kernel sends it SIGTERM when its parent dies
(`PR_SET_PDEATHSIG`), and everywhere a thread watches its parent pid (`watch_parent`). The other way
round, an emulator that dies under a running daemon is logged the moment it happens and reported
(`EmulatorProcess.death`), while the rigs go SAFE on their lost buses and stale sensors.
"""

from __future__ import annotations

import collections
import ctypes
import json
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from spinal.rt import strict_json
from spinal.rt.process import start_pinned

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_POLL_S = 0.2  # how often the portable watch looks at the parent pid
ORPHAN_GRACE_S = 2.0  # how long an orphaned emulator may take to stop cleanly before it exits outright
LAST_WORDS = 20  # lines of the emulator's stderr kept for the report of its death
# A bound on waiting for its announcement, not a timing claim: one that exits says so at once, and on
# a loaded machine the imports alone (MuJoCo, numpy) took over 30 s.
COME_UP_S = 120.0


def watch_parent(parent_pid: int, on_gone: Callable[[], None], poll_s: float = PARENT_POLL_S) -> str:
    """Call `on_gone` once `parent_pid` is no longer this process's parent (it died, or had died before
    this was called), and end the process outright if it is still there ORPHAN_GRACE_S later; returns
    how it is watched. On Linux the kernel also sends SIGTERM at the parent's death."""
    how = f"parent pid polled every {poll_s:g} s"
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0:
            how = "PR_SET_PDEATHSIG (SIGTERM) and the " + how
        else:
            log.warning(
                "prctl(PR_SET_PDEATHSIG) failed (errno %d): polling the parent only", ctypes.get_errno()
            )

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        log.warning("the daemon (pid %d) that started this emulator is gone: stopping", parent_pid)
        on_gone()
        time.sleep(ORPHAN_GRACE_S)  # a clean stop that takes longer is cut short: nobody reads the bench
        os._exit(1)

    # Started after prctl, so a parent that died before it is seen here, not missed.
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    return how


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:  # a real-time signal has no name of its own
        return f"signal {number}"


class EmulatorProcessError(RuntimeError):
    """The emulator process did not come up; the message carries what it said."""


class EmulatorProcess:
    """A running `spinal sim serve`; `addresses` maps each bus name to the address to open. With `cpus`
    it runs on those CPUs only (`affinity` says whether the OS granted them).

    It ends with this process (`--parent`); Linux ties that to the thread that starts it, so start it
    on one that outlives it (the main thread does)."""

    def __init__(
        self,
        config: Path,
        *,
        seed: int | None = None,
        timeout_s: float = COME_UP_S,
        cpus: tuple[int, ...] | None = None,
        overrides: Sequence[str] | None = None,
    ) -> None:
        cmd = [sys.executable, "-m", "spinal", "sim", "serve", "--config", str(config), "--pty"]
        cmd += [f"--set={text}" for text in overrides or ()]  # the bench wired as the daemon's own config
        cmd += ["--parent", str(os.getpid())]
        if seed is not None:
            cmd += ["--seed", str(seed)]
        self.proc, self.affinity = start_pinned(
            cpus,
            lambda: subprocess.Popen(
                cmd,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            ),
        )
        self.pid = self.proc.pid
        self.death: dict[str, Any] | None = None  # set if it dies before close(): how, and its last words
        self._closing = False
        self._reader: threading.Thread | None = None
        self._last_words: collections.deque[str] = collections.deque(maxlen=LAST_WORDS)
        self._started = time.monotonic()
        self.announcement = self._first_line(timeout_s)
        self.addresses: dict[str, str] = {
            name: where["address"] for name, where in self.announcement["buses"].items()
        }
        # Its stderr is read all along (a full pipe would stall it) and the process waited on, so a
        # death under the run is logged when it happens.
        self._reader = threading.Thread(target=self._read_stderr, name="emulator-stderr", daemon=True)
        self._reader.start()
        self._watcher = threading.Thread(target=self._watch, name="emulator-watch", daemon=True)
        self._watcher.start()

    def _first_line(self, timeout_s: float) -> dict[str, Any]:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise EmulatorProcessError(
                    f"the emulator process exited ({self.proc.returncode}): {err.strip()}"
                )
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if ready:
                line = self.proc.stdout.readline()
                if line:
                    return dict(json.loads(line))
        self.close()
        raise EmulatorProcessError(f"the emulator process did not announce its buses within {timeout_s:g} s")

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._last_words.append(line.rstrip())

    def _watch(self) -> None:
        code = self.proc.wait()
        if self._closing:
            return
        if self._reader is not None:
            self._reader.join(timeout=1.0)
        how = f"killed by {_signal_name(-code)}" if code < 0 else f"exited with status {code}"
        self.death = {
            "pid": self.pid,
            "how": how,
            "after_s": round(time.monotonic() - self._started, 3),
            "last_words": list(self._last_words)[-3:],
        }
        log.error(
            "the emulator process (pid %d) %s while in use: its boards are gone, so the rigs go SAFE on "
            "lost buses and stale sensors%s",
            self.pid,
            how,
            f"; it said: {self._last_words[-1]}" if self._last_words else "",
        )

    def request(self, request: dict[str, Any]) -> None:
        """Send a fault or reset request (the process logs what it did on its stderr)."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(strict_json.dumps(request) + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self._closing = True
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=2.0)  # at the dead process's end of file
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
