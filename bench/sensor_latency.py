"""Sensor-to-command latency in-process, real time: the tick's encoder estimates taken off the bus by
the loop's receive phase → the torque commands handed to the bus, p50/p99. Also reported: the
sample's age, from the emulated boards putting the estimates on the bus to the torque commands leaving
(it includes waiting for the next tick, up to one period, by design of a fixed-rate loop).

The emulator runs on a thread of the daemon's process (`EmulatorThread`); both ends are stamped with
`perf_counter_ns` around the batch calls. Target (issue 2): p99 ≤ 300 µs in-process.

The FES case (issue 14): the daemon against the emulated FES bench (its thread stepping at 200 Hz), the
default PID stimulating, and after a quiet stretch one fault from the emulator: the stimulator silent,
the exoskeleton board silent, an EMCY, a stuck goniometer. Reported per fault, from the last good message
the device sent (the stimulator's last reply, the board's last frame, the EMCY itself, the first stuck
reading) to every brake commanded on and to the Ll_Stop, both as handed to the bus; the pulses between the
fault and the stop; the SAFE cause. Against the quiet stretch of the same runs: the board's reading →
the daemon's next brake command, and the loop's lateness and execution. Target: brakes on and
stimulation off within two 40 ms periods of the last good message (an EMCY: one).
    .venv/bin/python -m bench.sensor_latency [--seconds 20] [--repetitions 5] [--quick]
"""

from __future__ import annotations

import argparse
import itertools
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bench.common import ROOT, emit, finger_config, machine
from spinal.device_sim.inprocess import EmulatorThread
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.daemon import Daemon, RunOptions
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.protocols.cansimple import Cmd
from spinal.firmware_host.transports.frames import Batch


def instrument(emulator: EmulatorThread, daemon: Daemon) -> tuple[list[int], list[int]]:
    """Stamp the emulator's encoder batches as they are sent, the daemon's drain that takes them, and
    the torque batch the same tick sends."""
    latency: list[int] = []
    age: list[int] = []
    sent: list[int] = []  # when the emulator put the latest encoder batch on the bus
    drained: list[tuple[int, int]] = []  # (drained at, sent at) of the latest one the loop took
    rig = emulator.emulators[0]
    groups = rig._encoder_groups  # type: ignore[attr-defined]
    for k, (members, ids, packer, send_batch) in enumerate(groups):

        def stamped(batch: Batch, send_batch: Any = send_batch) -> None:
            sent.append(time.perf_counter_ns())
            send_batch(batch)

        groups[k] = (members, ids, packer, stamped)
    port = daemon.can_ports["can0"]
    drain, send_batch = port.drain, port.send_batch

    def timed_drain(out: list[Any], limit: int) -> int:
        n = drain(out, limit)
        for item in out:
            if type(item) is Batch and item.ids[0] & 0x1F == Cmd.GET_ENCODER_ESTIMATES and sent:
                drained.append((time.perf_counter_ns(), sent[-1]))
        return n

    def timed_send(batch: Batch) -> bool:
        ok = send_batch(batch)
        if batch.ids[0] & 0x1F == Cmd.SET_INPUT_TORQUE and drained:
            now = time.perf_counter_ns()
            at, born = drained.pop()
            drained.clear()
            latency.append(now - at)
            age.append(now - born)
        return ok

    port.drain = timed_drain  # type: ignore[method-assign]
    port.send_batch = timed_send  # type: ignore[method-assign]
    return latency, age


# -- the FES case ---------------------------------------------------------------------------------------

FES_PERIOD_MS = 40.0
FES_FAULTS: dict[str, dict[str, Any]] = {
    "stimulator silent": {"board": "stimulator", "fault": "silent"},
    "exoskeleton silent": {"board": "exoskeleton", "fault": "silent"},
    "EMCY": {"board": "exoskeleton", "fault": "emcy", "code": 0x5000},
    "stuck goniometer": {"board": "exoskeleton", "fault": "stuck"},
}
_fes_channels = itertools.count()


def fes_config() -> DaemonConfig:
    """The shipped FES config without store or control channel, on in-process buses of its own."""
    cfg = replace(
        load_config(ROOT / "configs" / "fes.toml"), store_dir=None, control=ControlConfig(enabled=False)
    )
    n = next(_fes_channels)
    return cfg.with_bus_addresses(
        {"stimulator": f"inproc://bench-stim-{n}", "exoskeleton": f"inproc:bench-exo-{n}"}
    )


@dataclass
class FesTap:
    """perf_counter_ns stamps at both ends: what the emulated devices said, what the daemon sent."""

    fault_ns: int = -1
    replies: list[int] = field(default_factory=list)  # the stimulator's writes
    board: list[tuple[int, int]] = field(default_factory=list)  # (ns, COB-ID) of the board's frames
    stim_out: list[tuple[int, int]] = field(default_factory=list)  # (ns, command) of the daemon's packets
    brakes_out: list[tuple[int, int]] = field(default_factory=list)  # (ns, RPDO1 byte) of the daemon's


def _tap(emulator: EmulatorThread, daemon: Daemon, tap: FesTap) -> None:
    emu = emulator.emulators[0]
    reply, board_send, fault = emu.stimulator._write, emu.bus.send, emu.fault  # type: ignore[attr-defined]

    def said(data: bytes) -> None:
        tap.replies.append(time.perf_counter_ns())
        reply(data)

    def board_said(msg: Any, timeout: float | None = None) -> None:
        tap.board.append((time.perf_counter_ns(), msg.arbitration_id))
        board_send(msg, timeout)

    def faulted(request: dict[str, Any]) -> str:
        if "after_armed_s" not in request:  # applied now, not scheduled
            tap.fault_ns = time.perf_counter_ns()
        return str(fault(request))

    emu.stimulator._write = said  # type: ignore[attr-defined]
    emu.bus.send = board_said  # type: ignore[attr-defined]
    emu.fault = faulted  # type: ignore[method-assign]
    driver = daemon.rigs[0].rt.driver
    stim_port, exo_port = driver.stim.port, driver.exo.port  # type: ignore[attr-defined]
    write, send = stim_port.write, exo_port.send
    framer = sm.Framer()
    rpdo = co.cob_id(co.Function.RPDO1, int(daemon.config.rig().exoskeleton["node_id"]))

    def wrote(data: bytes) -> bool:
        now = time.perf_counter_ns()
        tap.stim_out.extend((now, p.command) for p in framer.feed(data))
        return bool(write(data))

    def sent(arb_id: int, data: bytes) -> bool:
        if arb_id == rpdo:
            tap.brakes_out.append((time.perf_counter_ns(), data[0]))
        return bool(send(arb_id, data))

    stim_port.write = wrote
    exo_port.send = sent


def fes_fault_run(name: str, quiet_s: float = 0.6, seconds: float = 2.6) -> dict[str, Any]:
    """One real-time run: `quiet_s` of running, then the fault; the figures of both stretches."""
    cfg = fes_config()
    node = int(cfg.rig().exoskeleton["node_id"])
    tpdo, emcy = co.cob_id(co.Function.TPDO1, node), co.cob_id(co.Function.SYNC_EMCY, node)
    emulator = EmulatorThread(cfg, rate_hz=200.0)
    daemon = Daemon(cfg, RunOptions(duration_s=seconds))
    tap = FesTap()
    _tap(emulator, daemon, tap)
    emulator.emulators[0].fault({**FES_FAULTS[name], "after_armed_s": quiet_s})
    emulator.start()
    try:
        summary = daemon.run()
    finally:
        emulator.close()
    rig = summary["rigs"]["fes"]
    causes = [t["cause"] for t in rig["safety_transitions"] if t["to"] == "SAFE"]
    out: dict[str, Any] = {
        "cause": causes[0] if causes else None,
        "fault_applied": tap.fault_ns
        >= 0,  # not when the rig went SAFE first (the trigger waits for running)
        "missed_deadlines": summary["missed_deadlines"],
    }
    all_on = 0b111
    on = [t for t, b in tap.brakes_out if t >= tap.fault_ns and b == all_on]
    stops = [t for t, c in tap.stim_out if t >= tap.fault_ns and c == sm.Cmd.LL_STOP]
    if tap.fault_ns < 0 or not on or not stops:
        return {**out, "stopped": False}
    brakes_ns, stop_ns = on[0], stops[0]
    readings = [t for t, c in tap.board if c == tpdo]
    if name == "stimulator silent":
        good = max(t for t in tap.replies if t < brakes_ns)
    elif name == "exoskeleton silent":
        good = max(t for t, _ in tap.board if t < brakes_ns)
    elif name == "EMCY":
        good = next(t for t, c in tap.board if c == emcy and t >= tap.fault_ns)
    else:
        good = next(t for t in readings if t >= tap.fault_ns)  # the first stuck reading
    pulses = [t for t, c in tap.stim_out if c == sm.Cmd.LL_CHANNEL_CONFIG]
    # The quiet stretch: each reading to the daemon's next brake command, from RUNNING to the fault.
    quiet = []
    for t in readings:
        if t < tap.fault_ns:
            nxt = next((b for b, _ in tap.brakes_out if b > t), None)
            if nxt is not None and nxt < tap.fault_ns:
                quiet.append((nxt - t) / 1e6)
    return {
        **out,
        "stopped": True,
        "brakes_on_ms": (brakes_ns - good) / 1e6,
        "ll_stop_ms": (stop_ns - good) / 1e6,
        "pulses_from_fault_to_stop": len([t for t in pulses if tap.fault_ns <= t < stop_ns]),
        "pulses_after_stop": len([t for t in pulses if t >= stop_ns]),
        "quiet_reading_to_command_ms": quiet[1:],  # the first may predate running
        "lateness_us_p99": summary["lateness_us"]["p99"],
        "exec_us_p99": summary["exec_us"]["p99"],
    }


def _stats(values: list[float]) -> dict[str, float]:
    a = np.array(values, dtype=float)
    return {"p50": round(float(np.median(a)), 2), "max": round(float(a.max()), 2), "n": int(a.size)}


def fes_case(repetitions: int) -> dict[str, Any]:
    """Every fault `repetitions` times, each on a fresh daemon and bench; the quiet stretches pooled."""
    per_fault: dict[str, Any] = {}
    quiet: list[float] = []
    lateness: list[float] = []
    execs: list[float] = []
    for name in FES_FAULTS:
        runs = [fes_fault_run(name) for _ in range(repetitions)]
        done = [r for r in runs if r["stopped"]]
        for r in done:
            quiet += r["quiet_reading_to_command_ms"]
            lateness.append(r["lateness_us_p99"])
            execs.append(r["exec_us_p99"])
        limit = FES_PERIOD_MS * (1 if name == "EMCY" else 2)
        per_fault[name] = {
            "causes": sorted({str(r["cause"]) for r in runs}),
            "safe_before_the_fault": len([r for r in runs if not r["fault_applied"]]),
            "stopped": f"{len(done)}/{len(runs)}",
            "brakes_on_ms": _stats([r["brakes_on_ms"] for r in done]) if done else None,
            "ll_stop_ms": _stats([r["ll_stop_ms"] for r in done]) if done else None,
            "pulses_from_fault_to_stop": sorted({r["pulses_from_fault_to_stop"] for r in done}),
            "pulses_after_stop": sum(r["pulses_after_stop"] for r in done),
            "target_ms": None if name == "stuck goniometer" else limit,
            "within_target": None
            if name == "stuck goniometer"
            else bool(done) and all(max(r["brakes_on_ms"], r["ll_stop_ms"]) <= limit for r in done),
            "missed_deadlines": sum(r["missed_deadlines"] for r in runs),
        }
    return {
        "repetitions": repetitions,
        "machine": machine(),
        "faults": per_fault,
        "quiet": {
            "reading_to_brake_command_ms": _stats(quiet) if quiet else None,
            "loop_lateness_us_p99_max": max(lateness) if lateness else None,
            "loop_exec_us_p99_max": max(execs) if execs else None,
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repetitions", type=int, default=5, help="FES: runs per fault")
    ap.add_argument("--quick", action="store_true", help="3 s; FES: one run per fault")
    args = ap.parse_args()
    seconds = 3.0 if args.quick else args.seconds
    cfg = finger_config()
    emulator = EmulatorThread(cfg)
    daemon = Daemon(cfg, RunOptions(duration_s=seconds))
    latency, age = instrument(emulator, daemon)
    emulator.start()
    try:
        summary = daemon.run()
    finally:
        emulator.close()
    lat = np.array(latency) / 1000.0
    ages = np.array(age) / 1000.0
    emit(
        "sensor_latency",
        {
            "seconds": seconds,
            "machine": machine(),
            "samples": len(lat),
            "drain_to_torque_us": {
                "p50": round(float(np.percentile(lat, 50)), 1),
                "p99": round(float(np.percentile(lat, 99)), 1),
                "max": round(float(lat.max()), 1),
            },
            "sample_age_us": {
                "p50": round(float(np.percentile(ages, 50)), 1),
                "p99": round(float(np.percentile(ages, 99)), 1),
            },
            "target_p99_us": 300,
            "p99_within_target": float(np.percentile(lat, 99)) <= 300,
            "missed_deadlines": summary["missed_deadlines"],
            "safety": [t["to"] for t in summary["rigs"]["finger"]["safety_transitions"]],
        },
    )
    emit("sensor_latency_fes", fes_case(1 if args.quick else args.repetitions))


if __name__ == "__main__":
    main()
