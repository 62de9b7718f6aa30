"""The daemon: wires a config into a running loop and reports what happened.

Each base tick: apply what the control side posted, drain every CAN bus into the drivers; then, for
each rig whose rate divides this tick, read → policy → supervise → write. The daemon knows no device
and builds no emulator: in lockstep a harness (`spinal.device_sim.lockstep`) steps the emulator on the
simulated clock; in real time the emulator is a separate process on the other end of the bus.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.daemon_errors import CommandRefused
from spinal.firmware_host.policy_loader import (
    LoadedPolicy,
    PolicyRejected,
    TrustPolicy,
    load_for_rig,
    rig_trust,
)
from spinal.firmware_host.policy_store import PolicyStore, StoreError
from spinal.firmware_host.rig import BuildContext, RigSpec
from spinal.firmware_host.rig_run import RigRun
from spinal.firmware_host.shadow import ShadowRun
from spinal.firmware_host.supervisor import SafetyState
from spinal.firmware_host.transports.bus_load import BusLoad, FrameFlow, SerialLoad, bus_load, serial_load
from spinal.firmware_host.transports.can_transport import CanPort, CanRecorder, TransportError, open_port
from spinal.firmware_host.transports.frame_router import FrameRouter
from spinal.firmware_host.transports.serial_transport import SerialError, SerialPort
from spinal.policies.base import Policy
from spinal.rt import strict_json
from spinal.rt.clock import Clock, MonotonicClock, SimClock
from spinal.rt.process import ProcessReport, apply_process_setup, gc_paused
from spinal.rt.scheduler import Phase, Scheduler, TickInfo
from spinal.rt.telemetry import WriteFailure

log = logging.getLogger(__name__)


class DaemonError(RuntimeError):
    """A config, policy or bus the daemon refuses to run with."""


@dataclass(frozen=True)
class RunOptions:
    """How to run: for how long, on which clock, where the records go, and whether the store counts."""

    duration_s: float | None = 10.0
    lockstep: bool = False
    telemetry_path: Path | None = None  # one rig: this file; several: NAME inserted before the suffix
    telemetry_in_memory: bool = False  # keep every row in memory (the episode API)
    can_log: Path | None = None
    use_store: bool | None = None  # None: real-time runs start on the store's active policy, lockstep not
    phase_timing: bool = True  # per-phase execution histograms in the summary (the total is always timed)


def compute_bus_loads(config: DaemonConfig) -> list[BusLoad | SerialLoad]:
    """Planned worst-case load of each bus, from every rig's traffic on it."""
    per_bus: dict[str, list[Any]] = {b.name: [] for b in config.buses}
    for rig in config.rigs:
        for bus, flows in rig.bus_usage(config.loop.base_hz).items():
            per_bus[bus].extend((flow, rig.rate_hz) for flow in flows)
    loads: list[BusLoad | SerialLoad] = []
    for b in config.buses:
        if b.kind == "can":
            loads.append(
                bus_load(b.name, b.bitrate, [f for f, _ in per_bus[b.name] if isinstance(f, FrameFlow)])
            )
        else:
            loads.append(
                serial_load(
                    b.name,
                    b.baud,
                    [
                        (f.bytes_per_tick, f.extra_s_per_tick, hz)
                        for f, hz in per_bus[b.name]
                        if not isinstance(f, FrameFlow)
                    ],
                )
            )
    return loads


def check_bus_loads(config: DaemonConfig) -> list[BusLoad | SerialLoad]:
    """Refuse a config whose buses would run above their allowed share, with the figure."""
    loads = compute_bus_loads(config)
    for load, b in zip(loads, config.buses, strict=True):
        if load.share <= b.max_load:
            continue
        if isinstance(load, BusLoad):
            raise DaemonError(
                f"bus {b.name}: {load.frames_per_s:.0f} frames/s = {load.bits_per_s / 1e6:.3f} Mbit/s "
                f"is {load.share:.0%} of {b.bitrate / 1e6:g} Mbit/s, above the allowed {b.max_load:.0%}; "
                f"spread the boards over more buses"
            )
        raise DaemonError(
            f"bus {b.name}: {load.bytes_per_s:.0f} bytes/s at {b.baud} baud uses {load.share:.0%} of the "
            f"line, above the allowed {b.max_load:.0%}; raise the baud rate or lower the rig's rate"
        )
    return loads


def telemetry_path_for(path: Path | None, rig: str, n_rigs: int) -> Path | None:
    if path is None or n_rigs == 1:
        return path
    return path.with_name(f"{path.stem}.{rig}{path.suffix}")


class Daemon:
    """Every configured rig on one loop, each with its own policy and supervisor."""

    def __init__(
        self,
        config: DaemonConfig,
        options: RunOptions,
        *,
        clock: Clock | None = None,
        initial: Mapping[str, LoadedPolicy] | None = None,
        policies: Mapping[str, Policy] | None = None,
        store: PolicyStore | None = None,
    ) -> None:
        """`initial` overrides the store and the config's files per rig name; `policies` swaps in other
        executors (tests and benchmarks drive the supervisor with scripted ones); `store` is the
        policy store the control side keeps (the daemon reads which policy each rig kind starts on,
        records the config's file there on a first start, and reads the files the control side has
        verified before it builds them)."""
        self.config = config
        self.options = options
        self.bus_loads = check_bus_loads(config)
        self.store = store
        use_store = options.use_store if options.use_store is not None else not options.lockstep
        self.clock: Clock = clock or (
            SimClock()
            if options.lockstep
            else MonotonicClock(spin_margin_ns=round(config.spin_margin_us * 1000))
        )
        self.started_ns = 0
        self._tick = 0
        self._now_ns = 0
        self._mailbox: queue.SimpleQueue[tuple[Callable[[int, int], Any], Future[Any]]] = queue.SimpleQueue()
        self._estop_requests: list[str] = []
        self._control_lost: list[tuple[str, int]] = []  # cause, when it was heard (ns)
        self.control_faults: list[dict[str, Any]] = []
        self._stop_requested = threading.Event()
        self._done = threading.Event()
        self._end_tick = 1 << 62
        self._lost_checked = 0
        self.scheduler: Scheduler | None = None
        self.process_report: ProcessReport | None = None
        self.policy_notes: dict[str, str] = {}
        loaded = {}
        for spec in config.rigs:
            chosen = (initial or {}).get(spec.name) or self._initial_policy(spec, use_store)
            if policies and spec.name in policies:
                chosen = replace(chosen, policy=policies[spec.name])
            loaded[spec.name] = chosen
        loop_priority = None if options.lockstep else config.process.sched_fifo_priority
        self.recorder = CanRecorder(options.can_log, loop_priority) if options.can_log else None
        self.can_log: dict[str, Any] | None = None  # what the CAN log holds and lost, once closed
        self.can_ports: dict[str, CanPort] = {}
        self.serial_ports: dict[str, SerialPort] = {}
        try:
            for b in config.buses:
                if b.kind == "can":
                    self.can_ports[b.name] = open_port(
                        b.name, b.address, b.bitrate, self.recorder, self._log_time
                    )
                else:
                    self.serial_ports[b.name] = SerialPort(b.name, b.address, b.baud)
            self.router = FrameRouter(self.can_ports)
            ctx = BuildContext(config.loop.base_hz, self.can_ports, self.serial_ports, self.router)
            self.rigs: list[RigRun] = []
            for spec in config.rigs:
                runtime = spec.build(ctx)
                self.rigs.append(
                    RigRun(
                        spec,
                        runtime,
                        loaded[spec.name],
                        base_hz=config.loop.base_hz,
                        warmup_s=config.warmup_s,
                        hold_safe_s=config.hold_safe_s,
                        telemetry_path=telemetry_path_for(
                            options.telemetry_path, spec.name, len(config.rigs)
                        ),
                        telemetry_capacity=config.telemetry_capacity,
                        lockstep=options.lockstep,
                        header=self._telemetry_header(spec, runtime, loaded[spec.name]),
                        rigs_in_loop=len(config.rigs),
                        loop_priority=loop_priority,
                        loop_cpus=config.process.cpu_affinity,
                    )
                )
        except (TransportError, SerialError, OSError) as exc:
            self._close_ports()
            raise DaemonError(str(exc)) from None
        except BaseException:
            self._close_ports()
            raise
        self._by_name = {r.name: r for r in self.rigs}
        self._port_list = list(self.can_ports.values())

    def _log_time(self) -> float:
        """Frame times in the CAN log: wall-clock seconds, or in lockstep the simulated ones."""
        return self.clock.now_ns() / 1e9 if self.options.lockstep else time.time()

    # -- policies -------------------------------------------------------------------------------

    def _initial_policy(self, spec: RigSpec, use_store: bool) -> LoadedPolicy:
        """The store's active policy for this rig if asked and it verifies, else the config's file."""
        trust = rig_trust(spec)
        store = self.store
        base_hz = self.config.loop.base_hz
        n_rigs = len(self.config.rigs)
        if use_store and store is not None:
            sha = store.active(spec.kind)
            if sha is not None:
                try:  # under the rig's trust rules of today, whatever they were when it was activated
                    loaded = load_for_rig(store.get(sha), spec, base_hz, trust, rigs_in_loop=n_rigs)
                except (PolicyRejected, StoreError) as exc:  # refused, or its file is not what was stored
                    self.policy_notes[spec.name] = f"the store's active policy {sha[:12]} is refused ({exc})"
                    log.error(
                        "%s: stored active policy %s refused: %s; using the config's file",
                        spec.name,
                        sha,
                        exc,
                    )
                else:
                    named = spec.policy.path.name
                    self.policy_notes[spec.name] = (
                        f"the store's active policy {loaded.bundle.manifest.name} ({sha[:12]}); "
                        f"the config names {named}"
                    )
                    return loaded
        if spec.policy.path is None:
            raise DaemonError(f"rig {spec.name}: no [policy] file to start on")
        try:
            data = spec.policy.path.read_bytes()
        except OSError as exc:
            raise DaemonError(f"cannot read policy file {spec.policy.path}: {exc.strerror or exc}") from None
        try:
            loaded = load_for_rig(data, spec, base_hz, trust, rigs_in_loop=n_rigs)
        except PolicyRejected as exc:
            raise DaemonError(f"policy {spec.policy.path}: {exc}") from None
        self.policy_notes.setdefault(spec.name, f"the config's policy file {spec.policy.path.name}")
        if use_store and store is not None:  # the first start on this store: record it, so rollback works
            store.put(loaded.sha256, data)
            store.set_active(loaded.sha256)  # for this rig's kind, which its manifest names
        return loaded

    def trust(self, rig: str | None = None) -> TrustPolicy:
        return rig_trust(self.config.rig(rig))

    def rig(self, name: str | None = None) -> RigRun:
        if name is None:
            if len(self.rigs) != 1:
                raise CommandRefused(f"name a rig: {[r.name for r in self.rigs]}")
            return self.rigs[0]
        try:
            return self._by_name[name]
        except KeyError:
            raise CommandRefused(f"no rig {name!r}; rigs are {list(self._by_name)}") from None

    # -- the loop -------------------------------------------------------------------------------

    def _phases(self) -> list[Phase]:
        phases = [Phase("receive", self._receive)]
        for r in self.rigs:
            d = r.divisor
            if not self.options.phase_timing:  # nobody reads the split: one call for the rig's tick
                phases.append(Phase(r.name, lambda tick, r=r: r.tick(tick, self._now_ns), d))
                continue
            phases += [
                Phase(f"{r.name}.read", lambda tick, r=r: r.read(tick, self._now_ns), d),
                Phase(f"{r.name}.policy", lambda tick, r=r: r.policy(), d),
                Phase(f"{r.name}.supervise", lambda tick, r=r: r.supervise(), d),
                Phase(f"{r.name}.write", lambda tick, r=r: r.write(), d),
            ]
        phases.append(Phase("flush", self._flush))
        return phases

    def _flush(self, tick: int) -> None:
        """The tick's frames leave together (one write per SLCAN adapter), and a lost bus is a fault."""
        self.router.flush()
        lost_ports = 0
        for port in self._port_list:
            if port.lost:
                lost_ports += 1
        if self._lost_checked != lost_ports:
            self._lost_checked = lost_ports
            lost = {n for n, p in self.can_ports.items() if p.lost}
            for r in self.rigs:
                gone = lost & {ref.name for ref in r.spec.buses()}
                if gone:
                    r.supervisor.fault(f"bus lost: {sorted(gone)}", tick // r.divisor, self._now_ns)

    def _receive(self, tick: int) -> None:
        self._tick = tick
        now = self._now_ns = self.clock.now_ns()
        if self._estop_requests:
            causes, self._estop_requests = self._estop_requests, []
            for r in self.rigs:
                for cause in causes:
                    r.sequencer.estop(cause, tick // r.divisor, now)
        if self._control_lost:
            causes, self._control_lost = self._control_lost, []
            for cause, heard_ns in causes:
                self.control_faults.append({"tick": tick, "t_ns": now, "heard_ns": heard_ns, "cause": cause})
                for r in self.rigs:
                    r.supervisor.fault(cause, tick // r.divisor, now)
        if not self._mailbox.empty():
            self._run_commands(tick, now)
        if tick >= self._end_tick:
            self._stop_requested.set()
        if self._stop_requested.is_set():
            for r in self.rigs:
                r.sequencer.shutdown("shutdown: every rig back to its safe command", tick // r.divisor, now)
            if all(r.sequencer.done for r in self.rigs):
                self._done.set()
        self.router.drain(now)

    def _record(self, info: TickInfo) -> None:
        for r in self.rigs:
            if r.ran_this_tick:
                r.record(info)

    def _overrun(self, consecutive: int) -> None:
        warmup = round(self.config.warmup_s * self.config.loop.base_hz)
        if self._tick < warmup:
            return  # start-up stalls (page faults, cold caches) are counted, not faulted: nothing is armed
        for r in self.rigs:
            r.supervisor.fault(
                f"{consecutive} consecutive deadline misses", self._tick // r.divisor, self._now_ns
            )

    def _run_commands(self, tick: int, now: int) -> None:
        """Apply what the control side posted, at this tick boundary, on the loop thread."""
        while not self._mailbox.empty():
            fn, future = self._mailbox.get_nowait()
            if not future.set_running_or_notify_cancel():
                continue  # its caller gave up waiting: do not act on it behind their back
            try:
                future.set_result(fn(tick, now))
            except Exception as exc:  # a refused command is reported to its caller, not raised here
                future.set_exception(exc)

    # -- the handle the control side uses ---------------------------------------------------------

    def post(self, fn: Callable[[int, int], Any], timeout_s: float = 2.0) -> Any:
        """Run `fn(tick, now_ns)` on the loop thread at the next tick boundary and return its result."""
        future: Future[Any] = Future()
        self._mailbox.put((fn, future))
        try:
            return future.result(timeout=timeout_s)
        except TimeoutError:
            if future.cancel():
                raise TimeoutError(f"the loop did not take the command within {timeout_s} s") from None
            return future.result()  # it started just now: it will finish within the tick

    def activate(self, loaded: LoadedPolicy) -> int:
        """Swap a rig's running policy at a tick boundary: reference swaps only, nothing built on the loop."""
        run = self.rig(loaded.rig)
        slot = run.new_slot(loaded)
        record = loaded.describe()

        def swap(tick: int, now: int) -> int:
            run.swap(slot, record)
            return tick

        try:
            return int(self.post(swap))
        except TimeoutError:
            slot.call.close()
            raise

    def set_shadow(self, loaded: LoadedPolicy | None, rig: str | None = None) -> int:
        run = self.rig(loaded.rig if loaded is not None else rig)
        shadow = ShadowRun(loaded, run.signals.actuated_spec, run.timing) if loaded is not None else None
        return int(self.post(lambda tick, now: (run.set_shadow(shadow), tick)[1]))

    def arm(self, rig: str | None = None) -> str:
        targets = [self.rig(rig)] if rig else self.rigs

        def go(tick: int, now: int) -> str:
            states = [
                r.sequencer.arm("armed by the control channel", tick // r.divisor, now) for r in targets
            ]
            return ",".join(states) if len(states) > 1 else states[0]

        return str(self.post(go))

    def disarm(self, rig: str | None = None) -> str:
        targets = [self.rig(rig)] if rig else self.rigs

        def go(tick: int, now: int) -> str:
            for r in targets:
                r.sequencer.disarm("disarmed by the control channel", tick // r.divisor, now)
            states = [r.supervisor.state.name for r in targets]
            return ",".join(states) if len(states) > 1 else states[0]

        return str(self.post(go))

    def request_stop(self) -> None:
        """Finish: every rig to its safe command for `hold_safe_s`, disarm, stop (signal-safe)."""
        self._stop_requested.set()

    def request_estop(self, cause: str) -> None:
        """Latch an e-stop on every rig at the next tick boundary, and send it to every actuator."""
        self._estop_requests.append(cause)

    def control_lost(self, cause: str) -> None:
        """The control process died: nothing could stop or arm a rig now, so each latches SAFE at the
        next tick boundary (signal-safe; the cause goes in the summary)."""
        self._control_lost.append((cause, self.clock.now_ns()))

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    def safety_state(self) -> str:
        """Every rig's safety state, comma-separated: cheap, for the control side's stops."""
        return ",".join(r.supervisor.state.name for r in self.rigs)

    def status(self) -> dict[str, Any]:
        """A snapshot for `spinal status`, read from another thread (values may be a tick apart)."""
        loop = self.scheduler.stats.summary() if self.scheduler is not None else {}
        t0 = self.started_ns
        rigs = {r.name: r.status(t0) for r in self.rigs}
        first = rigs[self.rigs[0].name]
        return {
            # The first rig's view at top level (all of a one-rig daemon); every rig under "rigs".
            **{k: first[k] for k in ("active", "shadow", "transitions", "task")},
            "state": ",".join(r.supervisor.state.name for r in self.rigs),
            "mode": "lockstep" if self.options.lockstep else "realtime",
            "tick": self._tick,
            "uptime_s": round((self.clock.now_ns() - t0) / 1e9, 3) if t0 else 0.0,
            "loop": {k: loop.get(k) for k in ("ticks", "missed_deadlines", "lateness_us", "exec_us")},
            "rigs": rigs,
        }

    def latest_telemetry(self, rig: str | None = None) -> dict[str, Any]:
        """The last telemetry row of a rig, as plain values."""
        ring = self.rig(rig).ring
        n = ring.rows_committed
        if n == 0:
            return {}
        row = ring.buf[(n - 1) % ring.capacity]
        return {name: row[name].tolist() for name in ring.buf.dtype.names or ()}

    # -- running --------------------------------------------------------------------------------

    def _telemetry_header(self, spec: RigSpec, runtime: Any, loaded: LoadedPolicy) -> dict[str, Any]:
        m = loaded.bundle.manifest
        emulator = spec.emulator_section()
        return {
            "rig": spec.name,
            "kind": spec.kind,
            "rate_hz": spec.rate_hz,
            "base_hz": self.config.loop.base_hz,
            "signals": runtime.signals.as_meta(),
            "extras": [list(e) for e in runtime.metrics.extras],
            "states": [s.name for s in SafetyState],
            "policy": {
                "name": m.name,
                "version": m.version,
                "kind": m.kind,
                "sha256": loaded.bundle.payload_sha256,
            },
            "limits": runtime.describe_limits(loaded.limits),
            "plot": runtime.plot,
            "lockstep": self.options.lockstep,
            "seed": emulator.get("seed") if emulator.get("enabled") else None,
        }

    def run(self) -> dict[str, Any]:
        """Arm, run for the duration (or until stopped), return to the safe command, and summarise."""
        cfg = self.config
        max_ticks = None
        if self.options.duration_s:
            self._end_tick = round(self.options.duration_s * cfg.loop.base_hz)
            hold = max(r.sequencer.hold_ticks * r.divisor for r in self.rigs)
            max_ticks = self._end_tick + hold + 2 * max(r.divisor for r in self.rigs) + 4
        scheduler = Scheduler(
            self.clock,
            cfg.loop,
            self._phases(),
            on_tick_end=self._record,
            on_overrun=self._overrun,
            phase_timing=self.options.phase_timing,
        )
        self.scheduler = scheduler
        stats = None
        try:
            for r in self.rigs:
                r.ring.start(None if self.options.lockstep else cfg.process.sched_fifo_priority)
            if not self.options.lockstep:
                # Last, so only this thread (the loop) gets the CPU affinity and SCHED_FIFO.
                self.process_report = apply_process_setup(cfg.process)
            self.started_ns = self.clock.now_ns()
            self.router.drain(self.started_ns)  # frames from before the start are stale: read them now
            for port in self.serial_ports.values():
                port.read()
            # On the simulated clock no deadline can be missed: skip the up-front collection (0.1–0.2 s
            # in a process that imported torch) that would only slow the episode API down.
            with gc_paused(cfg.process.gc_freeze, collect=not self.options.lockstep):
                stats = scheduler.run(max_ticks=max_ticks, stop=self._done)
        finally:
            shas = {}
            try:
                for r in self.rigs:
                    r.close()
                    shas[r.name] = r.ring.close()
            finally:
                self._close_ports()
        summary = self._summary(stats.summary(), shas)
        if self.options.telemetry_path is not None:
            self._save_stats(self.options.telemetry_path, stats.to_dict(), summary)
        return summary

    @staticmethod
    def _save_stats(telemetry: Path, stats: dict[str, Any], summary: dict[str, Any]) -> None:
        """The loop's histograms and the summary beside the log (kept out of it: they are not
        deterministic, the log is); a disk that refuses it is reported in the summary."""
        path = telemetry.with_name(telemetry.name + ".stats.json")
        try:
            strict_json.write(path, {"summary": summary, "histograms": stats})
        except OSError as exc:
            failure = WriteFailure.of(path, exc)
            log.error("stats: writing %s failed (%s)", path, failure.error)
            summary["write_failures"].append({"record": "stats", "file": str(path), "error": failure.error})

    def _close_ports(self) -> None:
        self._done.set()
        for port in [*self.can_ports.values(), *self.serial_ports.values()]:
            port.close()
        if self.recorder is not None:
            self.recorder.close()
            self.can_log = self.recorder.report()
            self.recorder = None

    def telemetry(self, rig: str | None = None) -> tuple[dict[str, Any], Any]:
        """(header, rows) of a rig's telemetry after the run (file or memory)."""
        return self.rig(rig).ring.read()

    def _summary(self, loop: dict[str, Any], shas: dict[str, str]) -> dict[str, Any]:
        t0 = self.started_ns
        rigs = {}
        for r in self.rigs:
            rigs[r.name] = {
                **r.summary(t0),
                "telemetry_sha256": shas.get(r.name),
                "started_on": self.policy_notes.get(r.name),
            }
        return {
            "mode": "lockstep" if self.options.lockstep else "realtime",
            **loop,
            "rigs": rigs,
            "frames": {
                "ports": {name: p.counters() for name, p in {**self.can_ports, **self.serial_ports}.items()},
                "router": self.router.counters(),
            },
            "bus_load": {
                load.bus: {"share": round(load.share, 4), "frames_per_s": round(load.frames_per_s, 1)}
                for load in self.bus_loads
            },
            "control_lost": [
                {
                    "tick": f["tick"],
                    "t_s": round((f["t_ns"] - t0) / 1e9, 6),
                    "heard_t_s": round((f["heard_ns"] - t0) / 1e9, 6),
                    "cause": f["cause"],
                }
                for f in self.control_faults
            ],
            "process": self.process_report.as_dict() if self.process_report else None,
            "process_described": self.process_report.describe() if self.process_report else None,
            "can_log": self.can_log,
            "write_failures": self._write_failures(rigs),
        }

    def _write_failures(self, rigs: dict[str, Any]) -> list[dict[str, Any]]:
        """Every record the disk stopped taking (disk full, a file-size limit): which, why, what was lost."""
        out = [
            {
                "record": "telemetry",
                "rig": name,
                "file": t["path"],
                "error": t["error"],
                "rows_not_written": t["not_written"],
            }
            for name, r in rigs.items()
            if (t := r["telemetry"])["error"]
        ]
        log_ = self.can_log
        if log_ is not None and log_["error"]:
            out.append(
                {
                    "record": "CAN log",
                    "file": log_["path"],
                    "error": log_["error"],
                    "frames_not_written": log_["not_written"],
                }
            )
        return out
