"""The finger's doctor checks: its tendon ODrives (rates as `[boards]` sets them) and its task board."""

from __future__ import annotations

from typing import Any

import can

from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.firmware_host.rigs.finger.task_board import (
    KNOB_ANGLE_ID,
    SWITCH_POSITION_ID,
    TASK_BOARD_NODE_ID,
    decode_knob_angle,
    decode_switch_position,
)
from spinal.tools.doctor import BusCheck, Expected, OdriveAxes, rate_record, rates_text

TASK_BOARD_HZ = 200.0  # the board broadcasts its reading at 200 Hz (seed 000)


class TaskBoard:
    """The task's potentiometer board: its reading's rate and value (the switch's, or the knob's)."""

    def __init__(self, sensor: str) -> None:
        self.sensor = sensor
        self._id = SWITCH_POSITION_ID if sensor == "switch" else KNOB_ANGLE_ID
        self._decode = decode_switch_position if sensor == "switch" else decode_knob_angle
        self.times: list[float] = []
        self.value: float | None = None
        self.malformed = 0
        self.frames = 0

    def requests(self, first: bool) -> list[can.Message]:
        return []  # it broadcasts unasked

    def take(self, arb_id: int, data: bytes, t: float | None) -> bool:
        if arb_id != self._id:
            return False
        self.frames += 1
        if t is not None:
            self.times.append(t)
        result: Any = self._decode(data)
        if isinstance(result, cs.DecodeError):
            self.malformed += 1
        else:
            self.value = result.position_m if self.sensor == "switch" else result.angle_rad
        return True

    def report(self) -> tuple[list[dict[str, Any]], list[str]]:
        who = f"task board (node {TASK_BOARD_NODE_ID})"
        if not self.frames:
            return [{"name": "task board", "node": TASK_BOARD_NODE_ID, "answered": False}], [
                f"{who} is silent"
            ]
        record, problems = rate_record(self.sensor, self.times, TASK_BOARD_HZ, who)
        if self.malformed:
            problems.append(f"{who} sent {self.malformed} malformed frames")
        key = "switch_m" if self.sensor == "switch" else "knob_rad"
        node = {"name": "task board", "node": TASK_BOARD_NODE_ID, "answered": True}
        node |= {"rates": {self.sensor: record}, "malformed": self.malformed, key: self.value}
        return [node], problems

    def describe(self, node: dict[str, Any]) -> str:
        if self.value is None:
            where = "no reading"
        else:
            where = f"{self.value * 1000:.2f} mm" if self.sensor == "switch" else f"{self.value:.3f} rad"
        return f"{rates_text(node['rates'])}; {self.sensor} at {where}"


def bus_checks(spec: FingerSpec, bus: str) -> list[BusCheck]:
    """The finger's boards on one bus."""
    b = spec.boards
    axes = []
    for t in spec.tendons:
        if t.bus == bus:
            rates = {cs.Cmd.HEARTBEAT: b["heartbeat_hz"], cs.Cmd.GET_ENCODER_ESTIMATES: b["encoder_hz"]}
            if b["iq_hz"] > 0:
                rates[cs.Cmd.GET_IQ] = b["iq_hz"]
            axes.append(Expected(t.name, t.node_id, rates))
    checks: list[BusCheck] = [OdriveAxes(axes)] if axes else []
    if spec.task_board_bus == bus:
        checks.append(TaskBoard(spec.task_sensor))
    return checks
