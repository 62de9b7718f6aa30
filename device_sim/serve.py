"""`spinal sim serve`: the emulated bench as its own real-time process, as the boards are on a bench.

Each CAN bus of the rig becomes a USB SLCAN adapter on a new pty (or joins a python-can address with
`--can`), each serial bus a pty the host opens like a USB port. One JSON line on stdout names them
(`{"rig": ..., "buses": {"can0": {"kind": "can", "pty": ..., "address": "slcan:..."}}, ...}`), then it
serves until killed. Requests arrive as JSON lines on stdin: fault requests as each rig documents them,
and `{"request": "reset"}` to put the bench back home with its boards rebooted.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from spinal.device_sim.faults import FaultError
from spinal.device_sim.process import watch_parent
from spinal.device_sim.rigs import Emulator, Endpoints, build_emulator
from spinal.device_sim.serial_endpoint import PtyEndpoint
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.transports.can_transport import TransportError, open_bus
from spinal.rt.clock import MonotonicClock
from spinal.rt.process import ProcessConfig, apply_process_setup, gc_paused
from spinal.rt.scheduler import LoopConfig, Phase, Scheduler

log = logging.getLogger(__name__)

IDLE_AFTER_S = 0.5  # no host traffic for this long: step the bench at its idle rate ...
IDLE_HZ = 20.0  # ... this, or the fastest rate a bench's boards broadcast unasked (`broadcast_hz`)


class ServeError(ValueError):
    """Serve options that cannot work, said in one line."""


@dataclass(frozen=True)
class ServeOptions:
    """Where to serve and how fast to step the bench."""

    can: str | None = None
    pty: bool = False
    rate_hz: float = 1000.0
    duration_s: float | None = None
    seed: int | None = None
    parent_pid: int | None = None  # end when this process does (the daemon that started the emulator)
    # Like the boards it stands in for, the emulator must not stall: real-time priority just below
    # the daemon's, and a short GIL switch interval for its adapter threads.
    process: ProcessConfig = field(
        default_factory=lambda: ProcessConfig(sched_fifo_priority=40, gil_switch_interval_us=250.0)
    )

    def check(self) -> None:
        if not self.pty and not self.can:
            raise ServeError("give --pty (USB adapters on new ptys) or --can ADDRESS")
        if not (
            isinstance(self.rate_hz, int | float)
            and math.isfinite(self.rate_hz)
            and 1 <= self.rate_hz <= 20_000
        ):
            raise ServeError(f"--rate {self.rate_hz}: must be a tick rate in [1, 20000] Hz")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ServeError(f"--duration {self.duration_s}: must be a positive number of seconds")


class Bench:
    """Every emulated rig of a config, its buses' far ends, and the adapters in front of them."""

    def __init__(self, config: DaemonConfig, options: ServeOptions) -> None:
        self.adapters: dict[str, Any] = {}
        self._inner: list[Any] = []
        self.serial: dict[str, PtyEndpoint] = {}
        self.where: dict[str, dict[str, Any]] = {}
        self.emulators: dict[str, Emulator] = {}
        try:
            endpoints = Endpoints(
                can=lambda name: self._can_end(config, name, options), serial=self._serial_end
            )
            for spec in config.rigs:
                self.emulators[spec.name] = build_emulator(spec, endpoints, options.seed)
        except BaseException:
            self.close()
            raise

    def _can_end(self, config: DaemonConfig, name: str, options: ServeOptions) -> Any:
        if options.can:
            try:
                bus = open_bus(options.can, config.bus(name).bitrate)
            except TransportError as exc:
                raise ServeError(str(exc)) from None
            self.where[name] = {"kind": "can", "address": options.can}
            return bus
        from spinal.device_sim.slcan_adapter import SlcanPtyAdapter

        channel = f"sim-serve-{os.getpid()}-{name}"
        bus = open_bus(f"inproc:{channel}")
        adapter_bus = open_bus(f"inproc:{channel}")
        adapter = SlcanPtyAdapter(adapter_bus)
        adapter.start()
        self.adapters[name] = adapter
        self._inner.append(adapter_bus)
        self.where[name] = {
            "kind": "can",
            "pty": adapter.slave_path,
            "address": f"slcan:{adapter.slave_path}",
        }
        return bus

    def _serial_end(self, name: str) -> Any:
        end = PtyEndpoint()
        self.serial[name] = end
        self.where[name] = {"kind": "serial", "pty": end.path, "address": end.path}
        return end

    def traffic(self) -> int:
        """Bytes and frames hosts have sent so far (idle detection)."""
        n = sum(e.link.bytes_in for e in self.serial.values())
        return n + sum(a.rx_frames for a in self.adapters.values())  # no snapshot: it waits on writes

    def handle(self, request: dict[str, Any]) -> str:
        """One request from stdin: a reset, or a fault for a rig, a board or an adapter."""
        if request.get("request") == "reset":
            for emu in self.emulators.values():
                emu.reset()
            return "reset: every rig home, boards rebooted"
        target = request.get("board")
        if target == "adapter":
            return self._adapter_fault(request)
        rig = request.get("rig")
        if rig is None:
            if len(self.emulators) != 1:
                raise FaultError(f"name the rig: {sorted(self.emulators)}")
            rig = next(iter(self.emulators))
        if rig not in self.emulators:
            raise FaultError(f"unknown rig {rig!r}; rigs are {sorted(self.emulators)}")
        return f"{rig}: {self.emulators[rig].fault(request)}"

    def _adapter_fault(self, request: dict[str, Any]) -> str:
        from spinal.device_sim.slcan_adapter import Corruption

        if not self.adapters or request.get("fault") != "corrupt":
            raise FaultError(
                'the adapter takes only {"board": "adapter", "fault": "corrupt", "n": N, "kind": K}'
            )
        bus = request.get("bus") or next(iter(self.adapters))
        if bus not in self.adapters:
            raise FaultError(f"no adapter on bus {bus!r}; adapters: {sorted(self.adapters)}")
        n = request.get("n", 1)
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 10_000:
            raise FaultError(f"n = {n!r}: must be a whole number of lines in [1, 10000]")
        try:
            kind = Corruption(request.get("kind", "bad_hex"))
        except ValueError:
            raise FaultError(f"kind must be one of {[c.value for c in Corruption]}") from None
        self.adapters[bus].corrupt_next_tx(n, kind=kind)
        return f"adapter {bus}"

    def close(self) -> None:
        for adapter in self.adapters.values():
            adapter.stop()
        for bus in self._inner:
            bus.shutdown()
        for emu in self.emulators.values():
            emu.close()
        for end in self.serial.values():
            end.close()


def _read_requests(out: queue.SimpleQueue[dict[str, Any]]) -> None:
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("a request is a JSON object")
        except ValueError as exc:
            log.error("bad request %r: %s", line, exc)
            continue
        out.put(request)


def serve(config: DaemonConfig, options: ServeOptions, announce: Callable[[dict[str, Any]], None]) -> int:
    """Serve until stopped; `announce` gets where (the CLI prints it as one JSON line)."""
    options.check()
    stop = threading.Event()
    if options.parent_pid is not None:
        log.info(
            "ends with its daemon (pid %d): %s",
            options.parent_pid,
            watch_parent(options.parent_pid, stop.set),
        )
    # First, so the adapters' pty threads inherit the real-time priority: a starved adapter lets the
    # pty fill and delays every frame.
    log.info("emulator process setup: %s", apply_process_setup(options.process).describe())
    bench = Bench(config, options)
    requests: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
    threading.Thread(target=_read_requests, args=(requests,), name="requests", daemon=True).start()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    clock = MonotonicClock(spin_margin_ns=0)  # sleep only: spinning would starve the pty threads
    start = [clock.now_ns()]
    end_ns = start[0] + round(options.duration_s * 1e9) if options.duration_s else None
    emulators = list(bench.emulators.values())
    idle_hz = max([IDLE_HZ, *(getattr(emu, "broadcast_hz", IDLE_HZ) for emu in emulators)])
    idle_every = max(1, int(options.rate_hz // idle_hz))
    activity = {"seen": -1, "at": clock.now_ns()}

    def step(tick: int) -> None:
        while not requests.empty():
            request = requests.get()
            try:
                done = bench.handle(request)
                if request.get("request") == "reset":
                    start[0] = clock.now_ns()
                log.warning("%s: %s", done, request)
            except (FaultError, ValueError, TypeError) as exc:
                log.error("request refused: %s", exc)
        now = clock.now_ns()
        seen = bench.traffic()
        if seen != activity["seen"]:
            activity["seen"], activity["at"] = seen, now
        idle = now - activity["at"] > IDLE_AFTER_S * 1e9
        if not idle or tick % idle_every == 0:
            for emu in emulators:
                emu.advance_to(now - start[0])
        if end_ns is not None and now >= end_ns:
            stop.set()

    announce(
        {
            "rig": ",".join(bench.emulators),
            "kinds": {r.name: r.kind for r in config.rigs},
            "buses": bench.where,
            "pty": next((w["pty"] for w in bench.where.values() if "pty" in w), None),
            "can": options.can,
            "pid": os.getpid(),
        }
    )
    loop = LoopConfig(base_hz=options.rate_hz, miss_threshold_us=2000.0, max_consecutive_misses=1 << 30)
    try:
        with gc_paused(options.process.gc_freeze):
            stats = Scheduler(clock, loop, [Phase("emulate", step)]).run(stop=stop)
        log.info("emulator stopped after %d ticks, %d missed", stats.ticks, stats.missed_deadlines)
    finally:
        bench.close()
    return 0
