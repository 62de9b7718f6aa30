"""`spinal doctor CONFIG`: which boards answer on each bus, and whether they do as the config says.

It opens every CAN bus the way `spinal run` does (the emulator in its own process unless told
otherwise), asks each configured ODrive for Get_Version and Get_Error by RTR (five times a second,
which also keeps an idle emulated bench stepping at full rate), listens, and measures per node the
heartbeat, encoder and Iq rates against the `[boards]` settings, the axis state and errors, and per
bus the frames and load carried. It never arms an axis or sends a setpoint, so it is as safe on real
boards as odrivetool's inspection.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from spinal.firmware_host.config import ConfigError, DaemonConfig, load_config
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs.finger.task_board import SWITCH_POSITION_ID, decode_switch_position
from spinal.firmware_host.transports.bus_load import frame_bits
from spinal.firmware_host.transports.can_transport import TransportError, hold_bus, open_bus
from spinal.rt import strict_json

SETTLE_S = 0.2  # after the first requests, before measuring: an idle emulated bench wakes up
POLL_S = 0.2  # Get_Error requests this often to every node
RATE_TOLERANCE = 0.25  # a measured rate more than 25 % off the configured one is a problem
EXIT_OK, EXIT_PROBLEMS, EXIT_REFUSED = 0, 1, 2
_LABELS = {cs.Cmd.HEARTBEAT: "heartbeat", cs.Cmd.GET_ENCODER_ESTIMATES: "encoder", cs.Cmd.GET_IQ: "Iq"}


@dataclass
class NodeSeen:
    """What one CAN node said during the listen."""

    times: dict[int, list[float]] = field(default_factory=lambda: defaultdict(list))
    heartbeat: cs.Heartbeat | None = None
    error: cs.GetError | None = None
    version: cs.Version | None = None
    switch_m: float | None = None
    malformed: int = 0

    def rate(self, cmd: int) -> float | None:
        t = self.times.get(cmd, [])
        if len(t) < 2 or t[-1] <= t[0]:
            return None
        return (len(t) - 1) / (t[-1] - t[0])


@dataclass(frozen=True)
class Expected:
    """A board the config puts on a bus, and the rates it must broadcast at."""

    name: str
    node: int
    rates: dict[int, float]  # cmd -> Hz


def _expected(config: DaemonConfig, bus: str) -> list[Expected]:
    out = []
    for rig in config.rigs:
        if rig.kind != "finger":
            continue
        b = rig.boards  # type: ignore[attr-defined]
        for t in rig.tendons:  # type: ignore[attr-defined]
            if t.bus == bus:
                rates = {cs.Cmd.HEARTBEAT: b["heartbeat_hz"], cs.Cmd.GET_ENCODER_ESTIMATES: b["encoder_hz"]}
                if b["iq_hz"] > 0:
                    rates[cs.Cmd.GET_IQ] = b["iq_hz"]
                out.append(Expected(t.name, t.node_id, rates))
        if rig.task_board_bus == bus:  # type: ignore[attr-defined]
            out.append(Expected("task board", 63, {0: 200.0}))
    return out


def _request(bus: can.BusABC, node: int, cmd: int) -> None:
    arb = cs.version_request_id(node) if cmd == cs.GET_VERSION else cs.encode_request(node, cmd)
    bus.send(can.Message(arbitration_id=arb, is_remote_frame=True, dlc=8, is_extended_id=False), timeout=0.05)


def _take(seen: dict[int, NodeSeen], msg: can.Message, t: float | None) -> None:
    """Decode one frame into what its node said; `t` None while settling (not timed)."""
    if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
        return
    node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
    s = seen.setdefault(node, NodeSeen())
    if t is not None:
        s.times[cmd].append(t)
    data = bytes(msg.data)
    if msg.arbitration_id == SWITCH_POSITION_ID:
        result: Any = decode_switch_position(data)
        if isinstance(result, cs.DecodeError):
            s.malformed += 1
        else:
            s.switch_m = result.position_m
        return
    result = (
        cs.decode_version(msg.arbitration_id, data)
        if cmd == cs.GET_VERSION
        else cs.decode(msg.arbitration_id, data)
    )
    if not isinstance(result, cs.Decoded):
        s.malformed += 1
    elif isinstance(result.msg, cs.Heartbeat):
        s.heartbeat = result.msg
    elif isinstance(result.msg, cs.GetError):
        s.error = result.msg
    elif isinstance(result.msg, cs.Version):
        s.version = result.msg


def listen(
    bus: can.BusABC, expected: list[Expected], listen_s: float
) -> tuple[dict[int, NodeSeen], int, int, float]:
    """Ask and listen; (what each node said, frames counted, their bits, seconds measured)."""
    odrives = [e.node for e in expected if e.node != 63]
    for node in odrives:
        _request(bus, node, cs.GET_VERSION)
    seen: dict[int, NodeSeen] = {}
    start = time.monotonic()
    measure_from = start + SETTLE_S
    end = measure_from + listen_s
    next_poll = start
    frames = bits = 0
    while (now := time.monotonic()) < end:
        if now >= next_poll:
            for node in odrives:
                _request(bus, node, cs.Cmd.GET_ERROR)
            next_poll = now + POLL_S
        msg = bus.recv(timeout=min(0.05, max(0.0, end - now)))
        if msg is None:
            continue
        t = time.monotonic()
        timed = t >= measure_from
        _take(seen, msg, t if timed else None)
        if timed:
            frames += 1
            bits += frame_bits(min(8, len(msg.data)))
    return seen, frames, bits, end - measure_from


def _hz(x: float | None) -> str:
    return "none" if x is None else f"{x:.1f} Hz"


def _node_report(e: Expected, s: NodeSeen | None) -> tuple[dict[str, Any], list[str]]:
    problems: list[str] = []
    if s is None or (not any(s.times.values()) and s.version is None):
        return {"name": e.name, "node": e.node, "answered": False}, [f"{e.name} (node {e.node}) is silent"]
    rates: dict[str, Any] = {}
    for cmd, want in e.rates.items():
        got = s.rate(cmd)
        label = "switch" if e.node == 63 else _LABELS[cmd]
        rates[label] = {"measured_hz": None if got is None else round(got, 2), "configured_hz": want}
        if got is None or abs(got - want) > RATE_TOLERANCE * want:
            problems.append(f"{e.name} (node {e.node}) {label} at {_hz(got)}, configured {want:g} Hz")
    out: dict[str, Any] = {
        "name": e.name,
        "node": e.node,
        "answered": True,
        "rates": rates,
        "malformed": s.malformed,
    }
    if s.malformed:
        problems.append(f"{e.name} (node {e.node}) sent {s.malformed} malformed frames")
    if e.node == 63:
        out["switch_m"] = s.switch_m
        return out, problems
    hb = s.heartbeat
    if hb is not None:
        out["axis_state"] = cs.enum_name(cs.AxisState, hb.axis_state)
        out["axis_error"] = hb.axis_error
        out["axis_error_names"] = _flags(hb.axis_error)
        if hb.axis_error:
            problems.append(f"{e.name} (node {e.node}) axis error {' | '.join(_flags(hb.axis_error))}")
    if s.error is not None:
        out["active_errors"] = _flags(s.error.active_errors)
        out["disarm_reason"] = _flags(s.error.disarm_reason)
    out["firmware"] = s.version.firmware if s.version else None
    out["hardware"] = s.version.hardware if s.version else None
    return out, problems


def _flags(bits: int) -> list[str]:
    """AxisError bits by name (bits ODrive 0.6 does not name, in hex)."""
    known = [f for f in cs.AxisError if bits & f.value]
    rest = bits & ~sum(f.value for f in cs.AxisError)
    return [str(f.name) for f in known] + ([f"0x{rest:x}"] if rest else [])


def diagnose(config: DaemonConfig, listen_s: float) -> dict[str, Any]:
    """Every CAN bus of the config, listened to in turn; TransportError if one cannot be opened."""
    from spinal.firmware_host.daemon import compute_bus_loads

    planned = {load.bus: load for load in compute_bus_loads(config)}
    report: dict[str, Any] = {"config": str(config.source), "buses": {}, "problems": []}
    for b in config.buses:
        if b.kind != "can":
            report["buses"][b.name] = {"address": b.address, "skipped": "serial buses are not probed yet"}
            continue
        bus = open_bus(b.address, b.bitrate)
        try:
            hold = hold_bus(b.address, bus)
        except Exception as exc:  # another daemon holds these boards
            bus.shutdown()
            raise TransportError(str(exc)) from None
        try:
            expected = _expected(config, b.name)
            seen, frames, bits, seconds = listen(bus, expected, listen_s)
        finally:
            bus.shutdown()
            hold.release()
        nodes = []
        for e in expected:
            node, problems = _node_report(e, seen.get(e.node))
            nodes.append(node)
            report["problems"] += [f"bus {b.name}: {p}" for p in problems]
        unexpected = sorted(n for n in seen if n not in {e.node for e in expected})
        report["problems"] += [f"bus {b.name}: node {n} answers but is not in the config" for n in unexpected]
        report["buses"][b.name] = {
            "address": b.address,
            "bitrate": b.bitrate,
            "listened_s": round(seconds, 3),
            "frames": frames,
            "frames_per_s": round(frames / seconds, 1),
            "measured_share": round(bits / seconds / b.bitrate, 4),
            "planned_share": round(planned[b.name].share, 4),
            "nodes": nodes,
            "unexpected_nodes": unexpected,
        }
    report["ok"] = not report["problems"]
    return report


def format_report(r: dict[str, Any]) -> str:
    lines = [f"spinal doctor {r['config']}"]
    for name, b in r["buses"].items():
        if "skipped" in b:
            lines.append(f"  bus {name} ({b['address']}): {b['skipped']}")
            continue
        lines.append(
            f"  bus {name} ({b['address']}, {b['bitrate'] / 1e6:g} Mbit/s): "
            f"{b['frames_per_s']:.0f} frames/s, load {b['measured_share']:.1%} measured over "
            f"{b['listened_s']:g} s (planned with setpoints {b['planned_share']:.1%}; none are sent here)"
        )
        for n in b["nodes"]:
            head = f"    node {n['node']:>2} {n['name']:<10}"
            if not n["answered"]:
                lines.append(head + " SILENT")
                continue
            rates = ", ".join(
                f"{k} {_hz(v['measured_hz'])} (config {v['configured_hz']:g})" for k, v in n["rates"].items()
            )
            if n["node"] == 63:
                where = "no reading" if n["switch_m"] is None else f"{n['switch_m'] * 1000:.2f} mm"
                lines.append(f"{head} {rates}; switch at {where}")
                continue
            errors = " | ".join(n.get("axis_error_names") or []) or "no errors"
            fw = (
                f"firmware {n['firmware']} on hardware {n['hardware']}"
                if n["firmware"]
                else "no Get_Version answer"
            )
            lines.append(f"{head} {n.get('axis_state', 'no heartbeat')}, {errors}; {rates}; {fw}")
        for u in b["unexpected_nodes"]:
            lines.append(f"    node {u:>2} (not in the config) answers")
    lines.append("  OK: every board answered as configured" if r["ok"] else "  problems:")
    lines += [f"    {p}" for p in r["problems"]]
    return "\n".join(lines)


def run_doctor(args: argparse.Namespace) -> int:
    """The CLI entry: exit 0 all well, 1 problems found, 2 refused (config or bus)."""
    from spinal.tools.cli import _parse_can_overrides

    if args.host:
        from spinal.tools.host_check import run_host_check

        return run_host_check(args)
    if not args.config:
        print("spinal doctor: give a CONFIG (the boards to check), or --host (this machine)", file=sys.stderr)
        return EXIT_REFUSED
    emulator = None
    try:
        if not args.listen > 0 or args.listen > 600:
            raise ConfigError(f"--listen {args.listen}: must be above 0 and at most 600 seconds")
        config = load_config(args.config)
        overrides = _parse_can_overrides(args.can or [])
        if "" in overrides:
            if len(config.buses) != 1:
                raise ConfigError("--can ADDRESS needs a single-bus config; use --can NAME=ADDRESS")
            overrides[config.buses[0].name] = overrides.pop("")
        if overrides:
            config = config.with_bus_addresses(overrides)
        emulated = any(r.emulator_section().get("enabled") for r in config.rigs)
        if emulated and not args.no_emulator and not overrides:
            from spinal.device_sim.process import EmulatorProcess

            emulator = EmulatorProcess(Path(args.config))
            config = config.with_bus_addresses(
                {b: a for b, a in emulator.addresses.items() if b in {x.name for x in config.buses}}
            )
        report = diagnose(config, args.listen)
    except (ConfigError, TransportError, OSError, RuntimeError) as exc:
        print(f"spinal doctor: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    finally:
        if emulator is not None:
            emulator.close()
    print(strict_json.dumps(report) if args.json else format_report(report))
    return EXIT_OK if report["ok"] else EXIT_PROBLEMS
