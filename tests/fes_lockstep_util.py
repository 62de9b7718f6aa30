"""Helpers for the FES rig's daemon-against-emulator tests: the config on private buses, a wire tap on
both buses that decodes what the daemon sent, scripted policies and runs."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from lockstep_util import Scripted

from spinal.device_sim.lockstep import Lockstep
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex
from spinal.firmware_host.transports.can_transport import open_bus
from spinal.policies.bundle import read_bundle

ROOT = Path(__file__).resolve().parents[1]
FES_CONFIG = ROOT / "configs" / "fes.toml"
PERIOD_NS = 40_000_000
_channels = itertools.count()


def private(config: DaemonConfig, tag: str = "fes") -> DaemonConfig:
    """The same config on in-process buses no other test uses."""
    n = next(_channels)
    addresses = {
        b.name: (f"inproc://{tag}-{n}-{b.name}" if b.kind == "serial" else f"inproc:{tag}-{n}-{b.name}")
        for b in config.buses
    }
    return config.with_bus_addresses(addresses)


def fes_config(path: Path = FES_CONFIG) -> DaemonConfig:
    """A shipped config without store and control channel, on private buses."""
    cfg = replace(load_config(path), store_dir=None, control=ControlConfig(enabled=False))
    return private(cfg)


def with_section(config: DaemonConfig, section: str, rig: str = "fes", **changes: Any) -> DaemonConfig:
    spec = config.rig(rig)
    return config.with_rig(replace(spec, **{section: {**getattr(spec, section), **changes}}))


def with_rate(config: DaemonConfig, rate_hz: float, rig: str = "fes") -> DaemonConfig:
    return config.with_rig(replace(config.rig(rig), rate_hz=rate_hz))


def contract_of(config: DaemonConfig, rig: str = "fes") -> Any:
    return read_bundle(config.rig(rig).policy.path).manifest.contract


def steady(biceps: tuple[float, float] = (0.0, 0.0), triceps: tuple[float, float] = (0.0, 0.0)) -> Any:
    """A policy function asking the same (current mA, width µs) on each channel every tick."""
    out = np.array([*biceps, *triceps], dtype=float)
    return lambda tick: out


@dataclass(frozen=True)
class Pulse:
    """One Ll_Channel_Config the daemon wrote: the tick time it was written at, and its pulse."""

    t_ns: int
    number: int
    channel: int
    current_ma: float
    width_us: int
    points: tuple[sm.Point, ...]


class Wire:
    """What reached both devices: the bytes the stimulator read (tapped at its end of the serial link)
    and every frame on the exoskeleton's bus (a passive node), each stamped with the tick it was
    written at; and what the devices said, stamped with the emulator's time when they said it (the
    stimulator's replies, the board's frames), for timing a fault from the last good message. Decoded
    with our codec, whose bytes are checked against the owners' peers elsewhere."""

    def __init__(self, config: DaemonConfig, rig: str = "fes") -> None:
        spec = config.rig(rig)
        self.rig = rig
        self.base_ns = round(1e9 / config.loop.base_hz)
        self.node = int(spec.exoskeleton["node_id"])
        self.host = int(spec.exoskeleton["host_node_id"])
        self.bus = open_bus(config.bus(spec.exoskeleton["bus"]).address)
        self.serial: list[tuple[int, bytes]] = []
        self.frames: list[tuple[int, Any]] = []
        self.packets: list[tuple[int, sm.Packet]] = []
        self.reply_bytes: list[tuple[int, bytes]] = []
        self.replies: list[tuple[int, sm.Packet]] = []
        self.board_sent: list[tuple[int, int, bytes]] = []  # (emulator time, COB-ID, data)
        self._last_ns = 0

    def attach(self, h: Lockstep) -> None:
        emu = h.emulators[self.rig]
        endpoint = emu.serial
        read = endpoint.read

        def tapped() -> bytes:
            data = read()
            if data:
                self.serial.append((emu.sim_ns, data))  # read at the start of the step: the write's tick
            return data

        endpoint.read = tapped
        stim = emu.stimulator
        reply = stim._write

        def said(data: bytes) -> None:
            self.reply_bytes.append((emu.sim_ns, bytes(data)))
            reply(data)

        stim._write = said
        bus_send = emu.bus.send

        def board_said(msg: Any, timeout: float | None = None) -> None:
            self.board_sent.append((emu.sim_ns, msg.arbitration_id, bytes(msg.data)))
            bus_send(msg, timeout)

        emu.bus.send = board_said

        def collect(t_ns: int) -> None:
            self._last_ns = t_ns
            while (msg := self.bus.recv(0)) is not None:
                self.frames.append((t_ns, msg))

        h.clock.add_listener(collect)

    def close(self) -> None:
        while (msg := self.bus.recv(0)) is not None:  # what the last tick wrote
            self.frames.append((self._last_ns + self.base_ns, msg))
        self.bus.shutdown()
        framer = sm.Framer()
        for t, data in self.serial:
            for packet in framer.feed(data):
                self.packets.append((t, packet))
        assert framer.counters.errors == 0, framer.counters
        framer = sm.Framer()  # the device's side: a garbled reply fails its CRC here too, and is dropped
        for t, data in self.reply_bytes:
            for packet in framer.feed(data):
                self.replies.append((t, packet))

    # -- the stimulator -------------------------------------------------------------------------

    def of(self, command: int) -> list[tuple[int, sm.Packet]]:
        return [(t, p) for t, p in self.packets if p.command == command]

    def pulses(self) -> list[Pulse]:
        out = []
        for t, p in self.of(sm.Cmd.LL_CHANNEL_CONFIG):
            msg = sm.decode(p)
            assert isinstance(msg, sm.LlChannelConfig), msg
            current, width = sm.pulse_current_width(msg.points)
            out.append(Pulse(t, p.number, msg.channel, current, width, msg.points))
        return out

    def stops(self) -> list[int]:
        return [t for t, _ in self.of(sm.Cmd.LL_STOP)]

    def unanswered(self) -> list[tuple[int, sm.Packet]]:
        """The daemon's requests that got no (good) reply with their packet number after them."""
        out = []
        for t, p in self.packets:
            if not any(t <= rt < t + 1_000_000_000 and r.number == p.number for rt, r in self.replies):
                out.append((t, p))
        return out

    def last_reply_ns(self) -> int:
        """When the stimulator last said something a host could read."""
        return max(t for t, _ in self.replies)

    # -- the exoskeleton ------------------------------------------------------------------------

    def _host_frames(self, cob: int) -> list[tuple[int, Any]]:
        """Frames the daemon sent on `cob`, stamped with the tick it wrote them (one base tick before the
        harness saw them)."""
        return [(t - self.base_ns, m) for t, m in self.frames if m.arbitration_id == cob]

    def brake_commands(self) -> list[tuple[int, tuple[bool, bool, bool]]]:
        out = []
        for t, m in self._host_frames(co.cob_id(co.Function.RPDO1, self.node)):
            values = ex.RPDO1.unpack(bytes(m.data))
            assert not isinstance(values, co.DecodeError), values
            out.append((t, tuple(bool(v) for v in values)))
        return out

    def host_heartbeats(self) -> list[int]:
        return [t for t, _ in self._host_frames(co.Function.HEARTBEAT | self.host)]

    def board(self, function: int) -> list[tuple[int, bytes]]:
        """What the board sent on one of its COB-IDs, stamped when the harness saw it."""
        cob = co.cob_id(function, self.node)
        return [(t, bytes(m.data)) for t, m in self.frames if m.arbitration_id == cob]

    def tpdo_brakes(self) -> list[tuple[int, tuple[bool, bool, bool]]]:
        out = []
        for t, data in self.board(co.Function.TPDO1):
            values = ex.TPDO1.unpack(data)
            if not isinstance(values, co.DecodeError):
                out.append((t, tuple(bool(v) for v in values[2:])))
        return out

    def board_last(self, function: int) -> int:
        """When the board last sent on one of its COB-IDs, on the emulator's clock."""
        cob = co.cob_id(function, self.node)
        return max(t for t, c, _ in self.board_sent if c == cob)

    def emcys(self) -> list[co.Emcy]:
        return [
            e for _, d in self.board(co.Function.SYNC_EMCY) if isinstance(e := co.decode_emcy(d), co.Emcy)
        ]


def run(
    config: DaemonConfig,
    duration: float = 3.0,
    fn: Callable[[int], np.ndarray] | None = None,
    setup: Callable[[Lockstep], None] | list[Callable[[Lockstep], None]] | None = None,
    rig: str = "fes",
    **opts: Any,
) -> tuple[dict[str, Any], Wire, Lockstep]:
    """A lockstep run with the wire tapped; `fn(tick)` scripts the policy's output, `setup(harness)` runs
    before it starts."""
    wire = Wire(config, rig)
    policies = {rig: Scripted(contract_of(config, rig), fn)} if fn is not None else None
    h = Lockstep(config, RunOptions(duration_s=duration, lockstep=True, **opts), policies=policies)
    wire.attach(h)
    for s in setup if isinstance(setup, list) else [setup] if setup is not None else []:
        s(h)
    try:
        summary = h.run()
    finally:
        wire.close()
    return summary, wire, h


def transitions(summary: dict[str, Any], rig: str = "fes") -> list[tuple[float, str, str]]:
    return [(t["t_s"], t["to"], t["cause"]) for t in summary["rigs"][rig]["safety_transitions"]]


def safe_causes(summary: dict[str, Any], rig: str = "fes") -> list[str]:
    return [cause for _, to, cause in transitions(summary, rig) if to == "SAFE"]


def safe_time_ns(summary: dict[str, Any], rig: str = "fes") -> int:
    """When SAFE latched, on the harness's clock (transitions are relative to the run's start, 0 here)."""
    return next(round(t * 1e9) for t, to, _ in transitions(summary, rig) if to in ("SAFE", "ESTOP"))
