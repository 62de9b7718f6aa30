"""The daemon's end of the link: two small threads that answer the control process through the handle.

Everything here is bounded and rare: a request is a few hundred bytes, a status snapshot is made at
most every STATUS_MIN_INTERVAL_S and a telemetry row every TELEMETRY_MIN_INTERVAL_S, and an executor
is built at most every BUILD_MIN_INTERVAL_S, from a store file the control process has verified and
capped in size, starting right after a tick so its work falls in the loop's idle time. The loop itself
only swaps references (`handle.activate` posts to its mailbox).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from spinal.firmware_host.control.handle import DaemonHandle
from spinal.firmware_host.control.link import Link, LinkClosed
from spinal.firmware_host.daemon_errors import CommandRefused
from spinal.firmware_host.policy_loader import LoadedPolicy, PolicyRejected, load_policy
from spinal.firmware_host.policy_store import StoreError, check_sha
from spinal.rt.process import below_the_loop

log = logging.getLogger(__name__)

STATUS_MIN_INTERVAL_S = 0.05
TELEMETRY_MIN_INTERVAL_S = 0.01
BUILD_MIN_INTERVAL_S = 1.0
STOP_REPEAT_S = 0.1  # the same stop again within this, the rigs still as it left them: not posted again
MAX_CAUSE_CHARS = 200
THREAD_STACK_BYTES = 512 * 1024  # mlockall locks every thread's stack: keep these two small
_REFUSALS = (CommandRefused, PolicyRejected, StoreError, TimeoutError, ValueError)


class _Snapshot:
    """A value remade at most every `min_interval_s`, and once after each change to what it shows."""

    def __init__(self, make: Callable[[], dict[str, Any]], min_interval_s: float) -> None:
        self._make = make
        self._min = min_interval_s
        self._at = -math.inf
        self._value: dict[str, Any] = {}
        self._generation = 0
        self._made = -1

    def changed(self) -> None:
        """What it shows changed (any thread): the next `get` remakes it; changes come a tick apart."""
        self._generation += 1

    def get(self) -> dict[str, Any]:
        now = time.monotonic()
        generation = self._generation
        if generation != self._made or now - self._at >= self._min:
            self._value = self._make()
            self._at, self._made = now, generation
        return self._value


class DaemonBridge:
    """Reads the control process's requests; stops, arming and reads answered at once, builds queued."""

    def __init__(self, handle: DaemonHandle, link: Link, on_lost: Callable[[], None] | None = None) -> None:
        """`on_lost` runs on the reader's thread when the link closes (the caller knows whether it
        asked for that)."""
        self.handle = handle
        self.link = link
        self._on_lost = on_lost
        self._status = _Snapshot(handle.status, STATUS_MIN_INTERVAL_S)
        self._telemetry = {
            spec.name: _Snapshot(
                lambda name=spec.name: handle.latest_telemetry(name), TELEMETRY_MIN_INTERVAL_S
            )
            for spec in handle.config.rigs
        }
        self._builds: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._last_build = -math.inf
        self._last_stop: tuple[str, Any, float, str] | None = None  # op, rig, when, the state it left
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        previous = threading.stack_size(THREAD_STACK_BYTES)
        try:
            for name, target in (("control-bridge", self._read_loop), ("control-build", self._build_loop)):
                t = threading.Thread(target=target, name=name, daemon=True)
                t.start()
                self._threads.append(t)
        finally:
            threading.stack_size(previous)

    def join(self, timeout_s: float = 5.0) -> None:
        self._builds.put(None)
        for t in self._threads:
            t.join(timeout=timeout_s)

    # -- the reader -----------------------------------------------------------------------------

    def _read_loop(self) -> None:
        self._below_the_loop()
        try:
            while True:
                message = self.link.recv()
                if message.get("op") in ("activate", "shadow"):
                    self._builds.put(message)
                else:
                    self._answer(message, self._handle_now)
        except LinkClosed:
            if self._on_lost is not None:  # the control process stopped or died: nothing more will come
                self._on_lost()
        finally:
            self._builds.put(None)

    def _answer(self, message: dict[str, Any], handler: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
        op = message.get("op")
        try:
            reply = {"re": message.get("id"), "ok": True, **handler(message)}
        except _REFUSALS as exc:
            reply = {"re": message.get("id"), "ok": False, "error": str(exc) or type(exc).__name__}
        except Exception as exc:  # a bug must not end the bridge: report it and keep serving
            log.exception("control request %r failed in the daemon", op)
            reply = {
                "re": message.get("id"),
                "ok": False,
                "error": f"{op} failed: {type(exc).__name__}: {exc}",
            }
        with contextlib.suppress(LinkClosed):  # the control process is gone: nobody to tell
            try:
                self.link.send(reply)
            except ValueError as exc:  # larger than the link carries: say so instead
                self.link.send({"re": message.get("id"), "ok": False, "error": f"{op} reply refused: {exc}"})

    def _handle_now(self, message: dict[str, Any]) -> dict[str, Any]:
        op = message.get("op")
        h = self.handle
        if op == "status":
            return {"status": self._status.get(), "finished": h.finished}
        rig = message.get("rig")
        if rig is not None and (not isinstance(rig, str) or rig not in self._telemetry):
            raise CommandRefused(f"no rig {rig!r}; rigs are {list(self._telemetry)}")
        if op == "telemetry":
            if rig is None:
                raise CommandRefused(f"name a rig: {list(self._telemetry)}")
            return {"row": self._telemetry[rig].get(), "finished": h.finished}
        if op not in ("arm", "disarm", "estop"):
            raise ValueError(f"the daemon's bridge has no op {op!r}")
        self._status.changed()
        last = self._last_stop
        if (
            op != "arm"
            and last is not None
            and last[:2] == (op, rig)
            and time.monotonic() - last[2] < STOP_REPEAT_S
            and h.safety_state() == last[3]
        ):
            return {"state": last[3]}  # a flood of stops costs the loop one per STOP_REPEAT_S
        self._last_stop = None
        if op == "arm":
            return {"state": h.arm(rig)}
        if op == "disarm":
            state = h.disarm(rig)
        else:
            cause = message.get("cause")
            h.request_estop(
                cause[:MAX_CAUSE_CHARS]
                if isinstance(cause, str) and cause
                else "e-stop from the control channel"
            )
            h.post(lambda tick, now: None)  # the e-stop latches in the same tick, before the mailbox runs
            state = h.safety_state()
        self._last_stop = (op, rig, time.monotonic(), state)
        return {"state": state}

    # -- the builder ----------------------------------------------------------------------------

    def _build_loop(self) -> None:
        self._below_the_loop()
        while True:
            message = self._builds.get()
            if message is None:
                return
            wait = self._last_build + BUILD_MIN_INTERVAL_S - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self._answer(message, self._build_and_swap)
            self._last_build = time.monotonic()

    def _below_the_loop(self) -> None:
        """The bridge holds the GIL in stretches (a build's, a status snapshot's): see `below_the_loop`."""
        below_the_loop(self.handle.config.process.sched_fifo_priority)

    def _after_tick(self) -> None:
        """Return just after the loop ran a tick's commands: the longest stretch it will not need the GIL."""
        self.handle.post(lambda tick, now: None)

    def _build(self, sha256: str) -> LoadedPolicy:
        store = self.handle.store
        if store is None:
            raise StoreError("this daemon has no policy store")
        self._after_tick()
        data = store.get(check_sha(sha256))
        self._after_tick()
        loaded = load_policy(data, self.handle.config)
        if loaded.sha256 != sha256:
            raise StoreError(
                f"stored file {sha256[:12]}… hashes to {loaded.sha256[:12]}…: the store is damaged"
            )
        return loaded

    def _build_and_swap(self, message: dict[str, Any]) -> dict[str, Any]:
        sha = message.get("sha256")
        if message.get("op") == "shadow" and sha is None:
            rig = message.get("rig")
            tick = self.handle.set_shadow(None, rig if isinstance(rig, str) else None)
            self._status.changed()
            return {"tick": tick}
        if not isinstance(sha, str):
            raise ValueError(f"not a SHA-256 hex digest: {sha!r}")
        loaded = self._build(sha)
        if message.get("op") == "shadow":
            tick = self.handle.set_shadow(loaded)
        else:
            tick = self.handle.activate(loaded)
        self._status.changed()
        return {"tick": tick, **loaded.describe()}
