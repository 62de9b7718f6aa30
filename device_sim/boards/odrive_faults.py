"""Fault injection for emulated CANSimple boards (ODrive axes, the finger's task board): what a bench can
do to a real board on that bus, on demand.

Each board owns one `BoardFaults`; tests set its fields directly, `spinal sim serve` sets them from
JSON lines on stdin (`{"board": "FDP", "fault": "drop", "cmd": "encoder"}`). Other boards keep their
own faults beside them (the exoskeleton's CANopen board, the Dynamixel devices).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from spinal.device_sim.faults import FaultError
from spinal.firmware_host.protocols.cansimple import Cmd

# Short names a person types for the broadcasts a board sends.
CMD_ALIASES: dict[str, int] = {
    "heartbeat": Cmd.HEARTBEAT,
    "encoder": Cmd.GET_ENCODER_ESTIMATES,
    "iq": Cmd.GET_IQ,
    "error": Cmd.GET_ERROR,
}


@dataclass
class BoardFaults:
    """Active faults on one board: frames it ignores, drops, delays or garbles, and how it misbehaves."""

    drop_rx: bool = False
    drop_tx: set[int] = field(default_factory=set)
    delay_tx_s: float = 0.0
    corrupt_tx: dict[int, str] = field(default_factory=dict)  # cmd -> "length" | "nan"
    freeze_sensor: bool = False
    silent: bool = False

    def any_active(self) -> bool:
        """True when any fault is set (the healthy path checks only this)."""
        return bool(
            self.drop_rx
            or self.drop_tx
            or self.delay_tx_s
            or self.corrupt_tx
            or self.freeze_sensor
            or self.silent
        )

    def clear(self) -> None:
        self.drop_rx = False
        self.drop_tx.clear()
        self.delay_tx_s = 0.0
        self.corrupt_tx.clear()
        self.freeze_sensor = False
        self.silent = False


def _cmd(spec: Any) -> int:
    if isinstance(spec, int) and not isinstance(spec, bool) and 0 <= spec <= 0x1F:
        return spec
    if isinstance(spec, str) and spec in CMD_ALIASES:
        return CMD_ALIASES[spec]
    raise FaultError(f"unknown frame {spec!r}; use a command id or one of {sorted(CMD_ALIASES)}")


def apply_fault(faults: BoardFaults, request: dict[str, Any]) -> str | None:
    """Apply one JSON fault request to `faults`; returns an action the board must take itself."""
    kind = request.get("fault")
    if kind == "drop":
        if "cmd" in request:
            faults.drop_tx.add(_cmd(request["cmd"]))
        else:
            faults.drop_rx = True
    elif kind == "delay":
        ms = request.get("ms", 0.0)
        if isinstance(ms, bool) or not isinstance(ms, int | float) or not 0 <= ms <= 60_000:
            raise FaultError(f"delay ms = {ms!r}: must be a number of milliseconds in [0, 60000]")
        faults.delay_tx_s = float(ms) / 1000.0
    elif kind == "corrupt":
        mode = request.get("mode", "length")
        if mode not in ("length", "nan"):
            raise FaultError(f"corrupt mode must be 'length' or 'nan', got {mode!r}")
        faults.corrupt_tx[_cmd(request.get("cmd", "encoder"))] = mode
    elif kind == "freeze":
        faults.freeze_sensor = True
    elif kind == "silent":
        faults.silent = True
    elif kind == "clear":
        faults.clear()
    elif kind == "error":
        bits = request.get("bits", 0x20)
        if isinstance(bits, bool) or not isinstance(bits, int) or not 0 < bits <= 0xFFFFFFFF:
            raise FaultError(f"error bits = {bits!r}: must be a non-zero u32 of ODrive axis error bits")
        return kind
    elif kind == "reboot":
        return kind
    else:
        raise FaultError(
            f"unknown fault {kind!r}; known: drop, delay, corrupt, freeze, silent, error, reboot, clear"
        )
    return None
