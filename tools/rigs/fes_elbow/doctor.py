"""The FES rig's doctor check: its CANopen exoskeleton board (heartbeat, NMT state, error register, EMCY).

It reads the error register (0x1001) by SDO, as Get_Error on an ODrive, and listens; it sends no NMT
command and writes nothing, so the board stays as it was. The stimulator's serial line is not probed.
"""

from __future__ import annotations

from typing import Any

import can

from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow.spec import FesSpec
from spinal.tools.doctor import BusCheck, rate_record, rates_text

ERROR_REGISTER = (0x1001, 0)
# What the board sends on its own COB-IDs: EMCY, TPDO1-4, SDO answers, heartbeat.
_FROM_BOARD = frozenset(
    {
        co.Function.SYNC_EMCY,
        co.Function.TPDO1,
        co.Function.TPDO2,
        co.Function.TPDO3,
        co.Function.TPDO4,
        co.Function.SDO_TX,
        co.Function.HEARTBEAT,
    }
)


class ExoskeletonBoard:
    """The exoskeleton's CANopen node as the config names it."""

    def __init__(self, node_id: int, heartbeat_ms: float) -> None:
        self.node_id = node_id
        self.heartbeat_ms = heartbeat_ms
        self.heartbeats: list[float] = []
        self.state: int | None = None
        self.error_register: int | None = None
        self.emcy: list[str] = []
        self.frames = 0
        self.malformed = 0

    def requests(self, first: bool) -> list[can.Message]:
        arb, data = co.encode_sdo_upload_request(self.node_id, *ERROR_REGISTER)
        return [can.Message(arbitration_id=arb, data=data, is_extended_id=False)]

    def take(self, arb_id: int, data: bytes, t: float | None) -> bool:
        function, node = co.split_cob_id(arb_id)
        if node != self.node_id or function not in _FROM_BOARD:
            return False
        self.frames += 1
        if function == co.Function.HEARTBEAT:
            state = co.decode_heartbeat(data)
            if isinstance(state, co.DecodeError):
                self.malformed += 1
            else:
                self.state = state
                if t is not None and state != co.NmtState.INITIALISING:
                    self.heartbeats.append(t)
        elif function == co.Function.SDO_TX:
            answer = co.decode_sdo_response(data)
            if isinstance(answer, co.SdoUploadResponse) and (answer.index, answer.subindex) == ERROR_REGISTER:
                self.error_register = answer.data[0] if answer.data else None
        elif function == co.Function.SYNC_EMCY:
            emcy = co.decode_emcy(data)
            if isinstance(emcy, co.DecodeError):
                self.malformed += 1
            elif emcy.code:
                self.emcy.append(f"0x{emcy.code:04x}")
        return True

    def report(self) -> tuple[list[dict[str, Any]], list[str]]:
        who = f"exoskeleton (node {self.node_id})"
        base = {"name": "exoskeleton", "node": self.node_id}
        if not self.frames:
            return [{**base, "answered": False}], [f"{who} is silent"]
        want = 1000.0 / self.heartbeat_ms
        record, problems = rate_record("heartbeat", self.heartbeats, want, who)
        state = None if self.state is None else co.NmtState(self.state).name
        if self.error_register:
            problems.append(f"{who} error register 0x{self.error_register:02x}")
        if self.emcy:
            problems.append(f"{who} sent EMCY {', '.join(sorted(set(self.emcy)))}")
        if self.malformed:
            problems.append(f"{who} sent {self.malformed} malformed frames")
        node = {**base, "answered": True, "rates": {"heartbeat": record}, "nmt_state": state}
        node |= {"error_register": self.error_register, "emcy": self.emcy, "malformed": self.malformed}
        return [node], problems

    def describe(self, node: dict[str, Any]) -> str:
        register = node["error_register"]
        errors = "no error register answer" if register is None else f"error register 0x{register:02x}"
        return f"{node['nmt_state'] or 'no heartbeat'}, {errors}; {rates_text(node['rates'])}"


def bus_checks(spec: FesSpec, bus: str) -> list[BusCheck]:
    """The FES rig's boards on one bus: its exoskeleton board, if it sits there."""
    exo = spec.exoskeleton
    if exo["bus"] != bus:
        return []
    return [ExoskeletonBoard(int(exo["node_id"]), float(exo["heartbeat_ms"]))]
