"""The emulated bench in its own process (`spinal sim serve --config CONFIG --pty`), for real-time runs.

A board is not the daemon's thread: on a busy machine an in-process emulator thread that publishes
late looks to the daemon like a late board. Here it is a separate process behind USB-adapter ptys,
exactly as a bench is behind its adapters; the daemon opens the addresses it announces.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from spinal.rt.process import start_pinned


class EmulatorProcessError(RuntimeError):
    """The emulator process did not come up; the message carries what it said."""


class EmulatorProcess:
    """A running `spinal sim serve`; `addresses` maps each bus name to the address to open. With `cpus`
    it runs on those CPUs only (`affinity` says whether the OS granted them)."""

    def __init__(
        self,
        config: Path,
        *,
        seed: int | None = None,
        timeout_s: float = 30.0,
        cpus: tuple[int, ...] | None = None,
    ) -> None:
        cmd = [sys.executable, "-m", "spinal", "sim", "serve", "--config", str(config), "--pty"]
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
        self.announcement = self._first_line(timeout_s)
        self.addresses: dict[str, str] = {
            name: where["address"] for name, where in self.announcement["buses"].items()
        }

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

    def request(self, request: dict[str, Any]) -> None:
        """Send a fault or reset request (the process logs what it did on its stderr)."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
