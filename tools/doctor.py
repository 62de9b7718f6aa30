"""`spinal doctor CONFIG`: which boards answer on each bus, and whether they do as the config says.

It opens every CAN bus the way `spinal run` does (the emulator in its own process unless told
otherwise), asks each rig's plug-in for the checks of the boards it puts on that bus, sends what they
ask (an ODrive's Get_Version and Get_Error by RTR, five times a second, which also keeps an idle
emulated bench stepping at full rate), listens, hands every frame to the check that claims it, and
reports per board what its check found (rates against the config, states, errors, firmware) and per
bus the frames and load carried. A frame no check claims is named. No check arms a board or sends a
setpoint, so it is as safe on real boards as odrivetool's inspection.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import can

from spinal.firmware_host.config import ConfigError, DaemonConfig, load_config
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs import plugin
from spinal.firmware_host.transports.bus_load import frame_bits
from spinal.firmware_host.transports.can_transport import TransportError, hold_bus, open_bus
from spinal.rt import strict_json
from spinal.tools.bus_overrides import bus_overrides

SETTLE_S = 0.2  # after the first requests, before measuring: an idle emulated bench wakes up
POLL_S = 0.2  # Get_Error requests this often to every node
RATE_TOLERANCE = 0.25  # a measured rate more than 25 % off the configured one is a problem
EXIT_OK, EXIT_PROBLEMS, EXIT_REFUSED = 0, 1, 2
_LABELS = {cs.Cmd.HEARTBEAT: "heartbeat", cs.Cmd.GET_ENCODER_ESTIMATES: "encoder", cs.Cmd.GET_IQ: "Iq"}


class BusCheck(Protocol):
    """One rig's boards on one bus, as doctor asks and listens (a rig's plug-in builds these)."""

    def requests(self, first: bool) -> list[can.Message]:
        """What to send now: at the start (`first`) and every POLL_S after (requests, never setpoints)."""

    def take(self, arb_id: int, data: bytes, t: float | None) -> bool:
        """Whether this frame is one of its boards' (and decode it); `t` is None while settling."""

    def report(self) -> tuple[list[dict[str, Any]], list[str]]:
        """Per board a JSON-able record (with "name", "node", "answered"), and the problems found."""

    def describe(self, node: dict[str, Any]) -> str:
        """One board's record as the rest of its line after `node N NAME`."""


def rate(times: list[float]) -> float | None:
    """Frames per second over the times they arrived."""
    if len(times) < 2 or times[-1] <= times[0]:
        return None
    return (len(times) - 1) / (times[-1] - times[0])


def rate_record(label: str, times: list[float], want: float, who: str) -> tuple[dict[str, Any], list[str]]:
    """A measured rate against the configured one, and the problem if it is off by more than the tolerance."""
    got = rate(times)
    record = {"measured_hz": None if got is None else round(got, 2), "configured_hz": want}
    if got is None or abs(got - want) > RATE_TOLERANCE * want:
        return record, [f"{who} {label} at {hz(got)}, configured {want:g} Hz"]
    return record, []


def rates_text(rates: dict[str, Any]) -> str:
    return ", ".join(f"{k} {hz(v['measured_hz'])} (config {v['configured_hz']:g})" for k, v in rates.items())


@dataclass(frozen=True)
class Expected:
    """An ODrive axis the config puts on a bus, and the rates it must broadcast at."""

    name: str
    node: int
    rates: dict[int, float]  # cmd -> Hz


@dataclass
class AxisSeen:
    """What one ODrive axis said during the listen."""

    times: dict[int, list[float]] = field(default_factory=lambda: defaultdict(list))
    heartbeat: cs.Heartbeat | None = None
    error: cs.GetError | None = None
    version: cs.Version | None = None
    malformed: int = 0


class OdriveAxes:
    """ODrive axes on CANSimple: asks Get_Version and Get_Error, measures their broadcasts' rates and
    reads their axis state and errors. Any rig on ODrive boards builds its doctor check from this."""

    def __init__(self, axes: Sequence[Expected]) -> None:
        self.axes = list(axes)
        self._by_node = {e.node: e for e in self.axes}
        self.seen: dict[int, AxisSeen] = {}

    def requests(self, first: bool) -> list[can.Message]:
        cmds = [cs.GET_VERSION, cs.Cmd.GET_ERROR] if first else [cs.Cmd.GET_ERROR]
        out = []
        for e in self.axes:
            for cmd in cmds:
                arb = (
                    cs.version_request_id(e.node) if cmd == cs.GET_VERSION else cs.encode_request(e.node, cmd)
                )
                out.append(can.Message(arbitration_id=arb, is_remote_frame=True, dlc=8, is_extended_id=False))
        return out

    def take(self, arb_id: int, data: bytes, t: float | None) -> bool:
        node, cmd = arb_id >> 5, arb_id & 0x1F
        if node not in self._by_node:
            return False
        s = self.seen.setdefault(node, AxisSeen())
        if t is not None:
            s.times[cmd].append(t)
        result = cs.decode_version(arb_id, data) if cmd == cs.GET_VERSION else cs.decode(arb_id, data)
        if not isinstance(result, cs.Decoded):
            s.malformed += 1
        elif isinstance(result.msg, cs.Heartbeat):
            s.heartbeat = result.msg
        elif isinstance(result.msg, cs.GetError):
            s.error = result.msg
        elif isinstance(result.msg, cs.Version):
            s.version = result.msg
        return True

    def report(self) -> tuple[list[dict[str, Any]], list[str]]:
        nodes: list[dict[str, Any]] = []
        problems: list[str] = []
        for e in self.axes:
            node, found = self._axis_report(e, self.seen.get(e.node))
            nodes.append(node)
            problems += found
        return nodes, problems

    def _axis_report(self, e: Expected, s: AxisSeen | None) -> tuple[dict[str, Any], list[str]]:
        who = f"{e.name} (node {e.node})"
        if s is None or (not any(s.times.values()) and s.version is None):
            return {"name": e.name, "node": e.node, "answered": False}, [f"{who} is silent"]
        rates: dict[str, Any] = {}
        problems: list[str] = []
        for cmd, want in e.rates.items():
            rates[_LABELS[cmd]], found = rate_record(_LABELS[cmd], s.times.get(cmd, []), want, who)
            problems += found
        out: dict[str, Any] = {
            "name": e.name,
            "node": e.node,
            "answered": True,
            "rates": rates,
            "malformed": s.malformed,
        }
        if s.malformed:
            problems.append(f"{who} sent {s.malformed} malformed frames")
        hb = s.heartbeat
        if hb is not None:
            out["axis_state"] = cs.enum_name(cs.AxisState, hb.axis_state)
            out["axis_error"] = hb.axis_error
            out["axis_error_names"] = _flags(hb.axis_error)
            if hb.axis_error:
                problems.append(f"{who} axis error {' | '.join(_flags(hb.axis_error))}")
        if s.error is not None:
            out["active_errors"] = _flags(s.error.active_errors)
            out["disarm_reason"] = _flags(s.error.disarm_reason)
        out["firmware"] = s.version.firmware if s.version else None
        out["hardware"] = s.version.hardware if s.version else None
        return out, problems

    def describe(self, node: dict[str, Any]) -> str:
        errors = " | ".join(node.get("axis_error_names") or []) or "no errors"
        fw = (
            f"firmware {node['firmware']} on hardware {node['hardware']}"
            if node["firmware"]
            else "no Get_Version answer"
        )
        return f"{node.get('axis_state', 'no heartbeat')}, {errors}; {rates_text(node['rates'])}; {fw}"


def listen(
    bus: can.BusABC, checks: Sequence[BusCheck], listen_s: float
) -> tuple[dict[int, int], int, int, float]:
    """Ask and listen; (frames no check claimed by id, frames counted, their bits, seconds measured)."""
    unclaimed: dict[int, int] = defaultdict(int)
    first = True
    start = time.monotonic()
    measure_from = start + SETTLE_S
    end = measure_from + listen_s
    next_poll = start
    frames = bits = 0
    while (now := time.monotonic()) < end:
        if now >= next_poll:
            for check in checks:
                for msg in check.requests(first):
                    bus.send(msg, timeout=0.05)
            first = False
            next_poll = now + POLL_S
        msg = bus.recv(timeout=min(0.05, max(0.0, end - now)))
        if msg is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            continue
        t = time.monotonic()
        timed = t >= measure_from
        data = bytes(msg.data)
        if not any(check.take(msg.arbitration_id, data, t if timed else None) for check in checks):
            unclaimed[msg.arbitration_id] += 1
        if timed:
            frames += 1
            bits += frame_bits(min(8, len(msg.data)))
    return unclaimed, frames, bits, end - measure_from


def hz(x: float | None) -> str:
    return "none" if x is None else f"{x:.1f} Hz"


def _flags(bits: int) -> list[str]:
    """AxisError bits by name (bits ODrive 0.6 does not name, in hex)."""
    known = [f for f in cs.AxisError if bits & f.value]
    rest = bits & ~sum(f.value for f in cs.AxisError)
    return [str(f.name) for f in known] + ([f"0x{rest:x}"] if rest else [])


def bus_checks(config: DaemonConfig, bus: str) -> list[BusCheck]:
    """Every rig's checks for the boards it puts on this bus, from its plug-in."""
    checks: list[BusCheck] = []
    for spec in config.rigs:
        ref = plugin(spec.kind).doctor
        if ref is not None:
            checks += ref.load()(spec, bus)
    return checks


def diagnose(config: DaemonConfig, listen_s: float) -> dict[str, Any]:
    """Every CAN bus of the config, listened to in turn; TransportError if one cannot be opened."""
    from spinal.firmware_host.daemon import compute_bus_loads

    planned = {load.bus: load for load in compute_bus_loads(config)}
    report: dict[str, Any] = {"config": str(config.source), "buses": {}, "problems": []}
    for b in config.buses:
        if b.kind != "can":
            report["buses"][b.name] = {"address": b.address, "skipped": "serial buses are not probed yet"}
            continue
        checks = bus_checks(config, b.name)
        bus = open_bus(b.address, b.bitrate)
        try:
            hold = hold_bus(b.address, bus)
        except Exception as exc:  # another daemon holds these boards
            bus.shutdown()
            raise TransportError(str(exc)) from None
        try:
            unclaimed, frames, bits, seconds = listen(bus, checks, listen_s)
        finally:
            bus.shutdown()
            hold.release()
        nodes = []
        for check in checks:
            found, problems = check.report()
            nodes += [{**n, "text": check.describe(n) if n["answered"] else "SILENT"} for n in found]
            report["problems"] += [f"bus {b.name}: {p}" for p in problems]
        unexpected = [f"0x{i:03x}" for i in sorted(unclaimed)]
        report["problems"] += [
            f"bus {b.name}: frames with id {i} arrive but no board of the config sends them"
            for i in unexpected
        ]
        report["buses"][b.name] = {
            "address": b.address,
            "bitrate": b.bitrate,
            "listened_s": round(seconds, 3),
            "frames": frames,
            "frames_per_s": round(frames / seconds, 1),
            "measured_share": round(bits / seconds / b.bitrate, 4),
            "planned_share": round(planned[b.name].share, 4),
            "nodes": nodes,
            "unexpected_ids": unexpected,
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
            lines.append(f"    node {n['node']:>3} {n['name']:<10} {n['text']}")
        for u in b["unexpected_ids"]:
            lines.append(f"    id {u} (no board of the config) arrives")
    lines.append("  OK: every board answered as configured" if r["ok"] else "  problems:")
    lines += [f"    {p}" for p in r["problems"]]
    return "\n".join(lines)


def run_doctor(args: argparse.Namespace) -> int:
    """The CLI entry: exit 0 all well, 1 problems found, 2 refused (config or bus)."""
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
        config = load_config(args.config, args.set)
        overrides = bus_overrides(config, args.can or [])
        if overrides:
            config = config.with_bus_addresses(overrides)
        emulated = any(r.emulator_section().get("enabled") for r in config.rigs)
        if emulated and not args.no_emulator and not overrides:
            from spinal.device_sim.process import EmulatorProcess

            emulator = EmulatorProcess(Path(args.config), overrides=args.set)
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
