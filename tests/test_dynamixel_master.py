"""The Dynamixel 2.0 master on its own, as a lab's rig with two servos of its own would use it: one answered
packet a tick, replies matched by id, silence, strays, error numbers and the alert bit counted per device,
and a start-up read owning the line for its tick."""

from __future__ import annotations

import struct

import numpy as np

from spinal.firmware_host.boards import NEVER
from spinal.firmware_host.boards.dynamixel import BusDevice, DynamixelMaster, ReplyState
from spinal.firmware_host.protocols import dynamixel as dxl

PRESENT_POSITION, POSITION_BYTES = 132, 4
XL430 = 1060
SERVOS = (
    BusDevice(5, "left", "servo 5 (left)", "servo", (XL430,)),
    BusDevice(7, "right", "servo 7", "servo", (XL430,)),
)


class ScriptedPort:
    """A serial port whose replies the test writes."""

    def __init__(self) -> None:
        self.sent = bytearray()
        self.incoming = bytearray()

    def write(self, data: bytes) -> bool:
        self.sent += data
        return True

    def read(self) -> bytes:
        out, self.incoming = bytes(self.incoming), bytearray()
        return out


def make() -> tuple[DynamixelMaster, ReplyState, ScriptedPort, list[tuple[int, int]]]:
    replies = ReplyState(len(SERVOS))
    port = ScriptedPort()
    plan = dxl.SyncReadPlan(PRESENT_POSITION, POSITION_BYTES, tuple(d.id for d in SERVOS), layout="i")
    seen: list[tuple[int, int]] = []

    def on_position(i: int, packet: dxl.StatusPacket) -> bool:
        if len(packet.params) != POSITION_BYTES:
            return False
        seen.append((i, plan.unpack(packet)[0]))
        return True

    return DynamixelMaster(port, SERVOS, replies, plan, on_position), replies, port, seen


def position(dxl_id: int, value: int, error: int = 0) -> bytes:
    return dxl.encode_status(dxl_id, error, struct.pack("<i", value))


def test_cyclic_replies_are_matched_by_id_and_silence_strays_and_errors_counted() -> None:
    bus, replies, port, seen = make()
    assert not bus.read() and bus.cycle_free()
    bus.cycle(b"goal")
    assert bytes(port.sent) == b"goal" + dxl.sync_read(PRESENT_POSITION, POSITION_BYTES, (5, 7))
    port.incoming += position(7, -20) + position(9, 1) + position(5, 300)  # any order; id 9 was not asked
    assert bus.read()
    assert seen == [(1, -20), (0, 300)]
    assert replies.answered_tick.tolist() == [2, 2] and replies.missed.tolist() == [0, 0]  # read 2

    bus.cycle()
    port.incoming += position(5, 0, error=dxl.ALERT_BIT | 2)  # servo 5 reports an error, servo 7 is silent
    assert bus.read()
    assert replies.error_number.tolist() == [2, 0] and replies.alert.tolist() == [True, False]
    assert replies.missed.tolist() == [1, 1] and replies.answered_tick.tolist() == [2, 2]
    c = bus.counters()
    assert (c["decoded"], c["stray_replies"], c["error_replies"]) == (2, 1, 1)
    assert c["timeouts"] == {"left": 1, "right": 1} and c["total_errors"] == 1

    bus.cycle()
    port.incoming += position(5, 1) + dxl.encode_status(7, 0, b"\x01")  # servo 7's reply is malformed
    assert bus.read()
    assert replies.error_number.tolist() == [0, 0] and replies.alert.tolist() == [False, False]
    assert replies.missed.tolist() == [0, 2] and replies.answered_tick.tolist() == [4, 2]
    assert bus.counters()["bad_replies"] == 1


def test_a_start_up_read_owns_its_tick_and_hears_who_was_silent() -> None:
    bus, replies, port, seen = make()
    models: dict[int, int] = {}
    silent: list[list[int]] = []
    bus.ping(models.__setitem__, silent.append)
    assert bytes(port.sent) == dxl.ping(dxl.BROADCAST_ID)
    assert not bus.cycle_free(), "the Ping's replies own this tick's line"
    assert bus.cycle_free(), "and only this tick's"
    port.incoming += dxl.encode_status(7, 0, struct.pack("<HB", 1200, 45))
    assert not bus.read(), "a start-up step's replies are not the cyclic read's"
    assert models == {1: 1200} and silent == [[0]]
    assert bus.model_problem(1, 1200) == "servo 7 is model 1200, expected a servo (1060)"
    assert bus.model_problem(0, XL430) is None
    assert replies.answered_tick.tolist() == [NEVER, NEVER] and replies.missed.tolist() == [0, 0]
    assert seen == [] and bus.counters()["timeouts"] == {"left": 0, "right": 0}

    assert not bus.read(), "nothing was asked this tick"
    port.incoming += position(5, 3)
    assert not bus.read() and bus.counters()["stray_replies"] == 1, "a reply nobody asked for is stray"
    assert np.array_equal(replies.missed, [0, 0])

    answered: list[int] = []

    def on_reply(i: int, packet: dxl.StatusPacket) -> bool:
        answered.append(i)
        return True

    bus.expect("servo 7's position", [1], on_reply, dxl.read(7, PRESENT_POSITION, POSITION_BYTES))
    port.incoming += position(5, 4) + position(7, 4)
    bus.read()
    assert answered == [1] and bus.counters()["stray_replies"] == 2, "servo 5 was not asked this time"
