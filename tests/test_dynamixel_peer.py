"""ROBOTIS' own host library, `dynamixel_sdk` (Protocol 2.0), as a peer of our codec and our emulated bus.

Both ways: the SDK's packets decode in our codec (and equal our encoders' bytes), our status packets
parse in the SDK's receiver, and over a pty the SDK's PortHandler and PacketHandler ping, read, write,
sync-write, sync-read and bulk-read the emulated soft-arm devices as it would real ones on a U2D2.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import dynamixel_sdk as sdk
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from spinal.device_sim.pty_link import PtyLink
from spinal.device_sim.rigs.soft_arm import bus_devices as bd
from spinal.firmware_host.protocols import dynamixel as dxl

E = dxl.ErrorNumber
ids = st.integers(0, dxl.MAX_ID)
addresses = st.integers(0, 0xFFFF)
# Data rich in FF and FD so that the SDK's and our stuffing both have work to do.
data = st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x12]) | st.integers(0, 255), min_size=1, max_size=24)


class MemoryPort:
    """The slice of PortHandler the SDK's packet handler calls, over bytes in memory (no timing)."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.sent = bytearray()
        self.incoming = bytearray(incoming)
        self.is_using = False
        self.baudrate = 1_000_000

    def clearPort(self) -> None:  # noqa: N802 (the SDK's names)
        pass

    def writePort(self, packet: list[int]) -> int:  # noqa: N802
        self.sent += bytes(packet)
        return len(packet)

    def readPort(self, length: int) -> bytes:  # noqa: N802
        out = bytes(self.incoming[:length])
        del self.incoming[:length]
        return out

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802
        pass

    def setPacketTimeoutMillis(self, msec: float) -> None:  # noqa: N802
        pass

    def isPacketTimeout(self) -> bool:  # noqa: N802
        return not self.incoming

    def getBaudRate(self) -> int:  # noqa: N802
        return self.baudrate


PH = sdk.PacketHandler(2.0)


def sent_by_sdk(call) -> bytes:
    port = MemoryPort()
    call(port)
    return bytes(port.sent)


# --- codec against the SDK ---------------------------------------------------------------------------


@given(st.binary(max_size=64))
def test_crc_equals_sdk_update_crc(raw: bytes) -> None:
    assert dxl.crc16(raw) == PH.updateCRC(0, list(raw), len(raw))


def unstuffed_packet(dxl_id: int, body: bytes) -> bytes:
    """What dynamixel-sdk 4.1.0 puts on the wire: its txPacket drops addStuffing's result, so a body
    that needs stuffing goes out as it is, with the unstuffed length and a CRC over it."""
    raw = dxl.HEADER + bytes((dxl_id,)) + (len(body) + 2).to_bytes(2, "little") + body
    return raw + dxl.crc16(raw).to_bytes(2, "little")


def test_sdk_addstuffing_agrees_but_txpacket_drops_it() -> None:
    body = bytes.fromhex("03 74 00 ff ff fd 00")
    # addStuffing's return value is stuffed as ours is (its CRC bytes are left to txPacket)...
    stuffed = PH.addStuffing([*unstuffed_packet(1, body)])
    assert bytes(stuffed[:-2]) == dxl.write(1, 0x74, bytes.fromhex("ff ff fd 00"))[:-2]
    # ...but txPacket ignores it and sends the body unstuffed.
    sent = sent_by_sdk(lambda p: PH.writeTxOnly(p, 1, 0x74, 4, [0xFF, 0xFF, 0xFD, 0x00]))
    assert sent == unstuffed_packet(1, body)
    assert sent != dxl.write(1, 0x74, bytes.fromhex("ff ff fd 00"))


@settings(max_examples=150, deadline=None)
@given(ids, addresses, data)
def test_sdk_write_decodes_and_equals_ours(dxl_id: int, address: int, payload: list[int]) -> None:
    raw = sent_by_sdk(lambda p: PH.writeTxOnly(p, dxl_id, address, len(payload), payload))
    params = address.to_bytes(2, "little") + bytes(payload)
    body = bytes((dxl.Instruction.WRITE,)) + params
    if b"\xff\xff\xfd" in body:
        assert raw == unstuffed_packet(dxl_id, body)
    else:
        assert raw == dxl.write(dxl_id, address, bytes(payload))
    # We receive it as a ROBOTIS device would: CRC first, then FF FF FD FD back to FF FF FD.
    assert dxl.decode(raw) == dxl.InstructionPacket(dxl_id, dxl.Instruction.WRITE, dxl.unstuff(params))


def test_sdk_instructions_equal_ours() -> None:
    cases = [
        (lambda p: PH.readTx(p, 7, 132, 4), dxl.read(7, 132, 4)),
        (lambda p: PH.regWriteTxOnly(p, 3, 104, 4, [200, 0, 0, 0]), dxl.reg_write(3, 104, b"\xc8\0\0\0")),
        (lambda p: PH.action(p, dxl.BROADCAST_ID), dxl.action()),
        (lambda p: PH.reboot(p, 2), dxl.reboot(2)),
        (lambda p: PH.factoryReset(p, 2, 0x02), dxl.factory_reset(2, 0x02)),
        (lambda p: PH.clearMultiTurn(p, 1), dxl.clear(1)),
        (lambda p: PH.ping(p, 21), dxl.ping(21)),
        (
            lambda p: PH.syncReadTx(p, 132, 12, list(bd.ALL_IDS), len(bd.ALL_IDS), False),
            dxl.sync_read(132, 12, bd.ALL_IDS),
        ),
    ]
    for call, ours in cases:
        assert sent_by_sdk(call) == ours


# The tick's goals: servo positions 0-1024 and valve pressures 0-3000 never need stuffing.
goals = st.lists(st.tuples(ids, st.integers(0, 3000)), min_size=1, max_size=8, unique_by=lambda t: t[0])


@settings(max_examples=60, deadline=None)
@given(goals)
def test_sdk_group_sync_write_equals_our_fast_path(targets: list[tuple[int, int]]) -> None:
    port = MemoryPort()
    group = sdk.GroupSyncWrite(port, PH, 116, 4)
    for dxl_id, value in targets:
        group.addParam(dxl_id, list(value.to_bytes(4, "little")))
    group.txPacket()
    ours = dxl.SyncWriteEncoder(116, 4, [i for i, _ in targets])
    assert bytes(port.sent) == ours.encode([v for _, v in targets])


def test_sdk_group_bulk_packets_equal_ours() -> None:
    port = MemoryPort()
    reads = sdk.GroupBulkRead(port, PH)
    reads.addParam(1, 70, 1)
    reads.addParam(11, 132, 4)
    reads.txPacket()
    assert bytes(port.sent) == dxl.bulk_read([(1, 70, 1), (11, 132, 4)])
    port = MemoryPort()
    writes = sdk.GroupBulkWrite(port, PH)
    writes.addParam(1, 64, 1, [1])
    writes.addParam(12, 116, 4, list((1500).to_bytes(4, "little")))
    writes.txPacket()
    assert bytes(port.sent) == dxl.bulk_write([(1, 64, b"\x01"), (12, 116, (1500).to_bytes(4, "little"))])


class _ReadsAsArrived(list):
    """A packet the SDK compacts in place while each of its reads sees the bytes as they arrived."""

    def __init__(self, packet: bytes) -> None:
        super().__init__(packet)
        self._arrived = bytes(packet)

    def __getitem__(self, index):  # type: ignore[no-untyped-def]
        return self._arrived[index]


def sdk_unstuffed_as_arrived(raw: bytes) -> list[int]:
    """The SDK's removeStuffing of `raw` had it not read bytes it had already overwritten."""
    return list(PH.removeStuffing(_ReadsAsArrived(raw)))  # list() reads what it wrote


def sdk_length(packet: list[int] | bytes) -> int:
    return packet[dxl.PREFIX_BYTES - 2] | packet[dxl.PREFIX_BYTES - 1] << 8


def sdk_params(packet: list[int]) -> bytes:
    """A status's parameters as the SDK hands them on: its length field says how many."""
    return bytes(packet[9 : 9 + sdk_length(packet) - 4])


def sdk_drops_a_false_fd(raw: bytes) -> bool:
    """Whether dynamixel-sdk 4.1.0's removeStuffing drops a byte of `raw` that is no stuffing (its bug).

    It compacts the packet in place while its look-back still reads two bytes behind: after exactly one
    removal that byte has been overwritten with the one after it, so any later FF FD FD reads as
    FF FF FD FD and loses its FD (the last FD may be the CRC's first byte). From a second removal on,
    the look-back is behind the writes again and reads true.
    """
    removed: int | None = None
    for j in range(dxl.PREFIX_BYTES, dxl.PREFIX_BYTES + sdk_length(raw) - 2):  # as its loop: CRC aside
        if raw[j - 2 : j + 2] == b"\xff\xff\xfd\xfd":
            if removed is not None:
                return False
            removed = j
        elif removed is not None and j >= removed + 2 and raw[j - 1 : j + 2] == b"\xff\xfd\xfd":
            return True
    return False


# FF FF FD FF FD FD stuffs to FF FF FD FD FF FD FD: after the stuffing FD goes, the SDK sees FF FF FD FD
# in FF FD FD too (the example Hypothesis found). In the second, FF FF FD 7D FF FD from id 2, the CRC's
# first byte is FD: the look-ahead reads it, and the parameters' last FD is lost.
SDK_LOSES_A_BYTE = [
    (1, 0, [0xFF, 0xFF, 0xFD, 0xFF, 0xFD, 0xFD]),
    (2, 0, [0xFF, 0xFF, 0xFD, 0x7D, 0xFF, 0xFD]),
]


@example(*SDK_LOSES_A_BYTE[0])
@example(*SDK_LOSES_A_BYTE[1])
@settings(max_examples=150, deadline=None)
@given(ids, st.integers(0, 0xFF), data | st.just([]))
def test_our_status_parses_in_sdk(dxl_id: int, error: int, params: list[int]) -> None:
    ours = dxl.encode_status(dxl_id, error, bytes(params))
    # Byte for byte what the SDK's own addStuffing makes of the same status (CRC aside).
    body = bytes((dxl.STATUS, error, *params))
    assert bytes(PH.addStuffing([*unstuffed_packet(dxl_id, body)])[:-2]) == ours[:-2]
    rx, result = PH.rxPacket(MemoryPort(ours), False)
    assert result == sdk.COMM_SUCCESS
    assert rx[4] == dxl_id
    assert rx[8] == error
    # The SDK's own removeStuffing, reading the packet as it arrived, gives back exactly our parameters.
    assert sdk_params(sdk_unstuffed_as_arrived(ours)) == bytes(params)
    # Run in place, as rxPacket runs it, it does too, except where its bug drops one FD.
    if sdk_drops_a_false_fd(ours):
        assert sdk_length(rx) == len(params) + 4 - 1
    else:
        assert sdk_params(rx) == bytes(params)


def test_sdk_remove_stuffing_loses_a_byte_on_its_own_packets() -> None:
    # dynamixel-sdk 4.1.0's Python removeStuffing compacts the packet in place while it still reads
    # the bytes behind it, so FF FF FD FD FF FD FD (stuffed FF FF FD FF FD FD) loses its last FD.
    params = bytes.fromhex("ff ff fd ff fd fd")
    assert dxl.stuff(params) == bytes.fromhex("ff ff fd fd ff fd fd")
    raw = dxl.encode_status(1, 0, params)
    assert dxl.decode(raw) == dxl.StatusPacket(1, 0, params)
    assert sdk_drops_a_false_fd(raw)
    own = PH.addStuffing([*unstuffed_packet(1, bytes((dxl.STATUS, 0)) + params)])
    assert bytes(own[:-2]) == raw[:-2], "the SDK's own stuffing of it"
    rx, result = PH.rxPacket(MemoryPort(raw), False)
    assert result == sdk.COMM_SUCCESS
    assert sdk_params(rx) == bytes.fromhex("ff ff fd ff fd")
    assert sdk_params(sdk_unstuffed_as_arrived(raw)) == params


def test_sdk_rejects_our_corrupted_status() -> None:
    raw = bytearray(dxl.encode_status(1, 0, b"\x01\x02"))
    raw[-1] ^= 0xFF
    _, result = PH.rxPacket(MemoryPort(bytes(raw)), False)
    assert result == sdk.COMM_RX_CORRUPT


def test_error_numbers_equal_sdk() -> None:
    assert [E.RESULT_FAIL, E.INSTRUCTION, E.CRC, E.DATA_RANGE, E.DATA_LENGTH, E.DATA_LIMIT, E.ACCESS] == [
        sdk.protocol2_packet_handler.ERRNUM_RESULT_FAIL,
        sdk.protocol2_packet_handler.ERRNUM_INSTRUCTION,
        sdk.protocol2_packet_handler.ERRNUM_CRC,
        sdk.protocol2_packet_handler.ERRNUM_DATA_RANGE,
        sdk.protocol2_packet_handler.ERRNUM_DATA_LENGTH,
        sdk.protocol2_packet_handler.ERRNUM_DATA_LIMIT,
        sdk.protocol2_packet_handler.ERRNUM_ACCESS,
    ]
    assert dxl.ALERT_BIT == sdk.protocol2_packet_handler.ERRBIT_ALERT


# --- the SDK on a pty in front of our emulated bus -------------------------------------------------


@pytest.fixture
def rig(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[sdk.PortHandler, bd.SoftArmBus]]:
    # The SDK waits 2 × its USB latency timer (16 ms, an FTDI setting) + 2 ms for a reply; a pty on a
    # loaded two-core box can take longer to schedule the emulator's thread (200 ms was not enough at a
    # load average of 20), so give it 2 s: only the two pings that must time out wait that long.
    monkeypatch.setattr(sdk.port_handler, "LATENCY_TIMER", 1000)
    holder: dict[str, bd.SoftArmBus] = {}

    def on_bytes(chunk: bytes) -> None:
        bus = holder["rig"].bus
        bus.receive(chunk, time.monotonic_ns())
        bus.deliver_all()

    link = PtyLink(on_bytes)
    holder["rig"] = bd.build_soft_arm_bus(link.write)
    with link:
        port = sdk.PortHandler(link.slave_path)
        assert port.openPort()
        assert port.setBaudRate(1_000_000)
        try:
            yield port, holder["rig"]
        finally:
            port.closePort()


def test_sdk_pings_every_device(rig: tuple[sdk.PortHandler, bd.SoftArmBus]) -> None:
    port, _ = rig
    models = {bd.XM430_W350_MODEL: bd.SERVO_IDS, bd.VALVE_MODEL: bd.VALVE_IDS}
    models |= {bd.TRACKER_MODEL: (bd.TRACKER_ID,), bd.PROBE_MODEL: (bd.PROBE_ID,)}
    for model, group in models.items():
        for dxl_id in group:
            assert PH.ping(port, dxl_id) == (model, sdk.COMM_SUCCESS, 0)
    assert PH.ping(port, 99)[1] == sdk.COMM_RX_TIMEOUT
    found, result = PH.broadcastPing(port)
    assert result == sdk.COMM_SUCCESS
    assert sorted(found) == sorted(bd.ALL_IDS)
    assert found[1] == [bd.XM430_W350_MODEL, 48]


def test_sdk_reads_and_writes(rig: tuple[sdk.PortHandler, bd.SoftArmBus]) -> None:
    port, arm = rig
    assert PH.write1ByteTxRx(port, 2, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert arm.servos[1].torque_enabled
    assert PH.write4ByteTxRx(port, 2, 116, 512) == (sdk.COMM_SUCCESS, 0)
    assert arm.servos[1].goal_deg == 45.0
    assert PH.read4ByteTxRx(port, 2, 116) == (512, sdk.COMM_SUCCESS, 0)
    # Past 90° (1024) in our rig: the SDK hears a Data Range Error.
    result, error = PH.write4ByteTxRx(port, 2, 116, 1100)
    assert (result, error) == (sdk.COMM_SUCCESS, E.DATA_RANGE)
    assert "out of range" in PH.getRxPacketError(error)
    # EEPROM is locked while torque is on.
    assert PH.write1ByteTxRx(port, 2, 9, 0) == (sdk.COMM_SUCCESS, E.ACCESS)
    # A valve's Goal Pressure above its Max Pressure Limit is a Data Limit Error.
    assert PH.write4ByteTxRx(port, 11, 48, 1700) == (sdk.COMM_SUCCESS, 0)
    assert PH.write4ByteTxRx(port, 11, 116, 1800) == (sdk.COMM_SUCCESS, E.DATA_LIMIT)
    arm.tracker.set_position_mm(-12.34, 56.78, 150.0)
    assert PH.read4ByteTxRx(port, 20, 132)[0] == (-1234) & 0xFFFFFFFF


def test_sdk_sync_write_then_sync_read(rig: tuple[sdk.PortHandler, bd.SoftArmBus]) -> None:
    port, arm = rig
    goals = {1: 100, 2: 512, 3: 1024, 11: 900, 12: 1300, 13: 1700}
    writer = sdk.GroupSyncWrite(port, PH, bd.TICK_WRITE_ADDRESS, bd.TICK_WRITE_SIZE)
    for dxl_id, goal in goals.items():
        assert writer.addParam(dxl_id, list(goal.to_bytes(4, "little")))
    assert writer.txPacket() == sdk.COMM_SUCCESS
    for dxl_id in (11, 12, 13):
        assert PH.write1ByteTxRx(port, dxl_id, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert [s.goal_deg for s in arm.servos] == [100 * 360 / 4096, 45.0, 90.0]
    assert [v.commanded_mbar for v in arm.valves] == [900, 1300, 1700]

    arm.servos[2].present_deg = 89.912  # 1023 counts
    arm.valves[0].present_mbar = 912.4
    arm.tracker.set_position_mm(-1.5, 2.25, -180.0)
    arm.probe.set_reading(force_n=2.5, displacement_mm=10.0)
    reader = sdk.GroupSyncRead(port, PH, bd.TICK_READ_ADDRESS, bd.TICK_READ_SIZE)
    # Replies come back in the order requested, which is the order the SDK reads them in.
    order = (21, 20, 13, 12, 11, 3, 2, 1)
    for dxl_id in order:
        assert reader.addParam(dxl_id)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    for dxl_id in order:
        assert reader.isAvailable(dxl_id, 132, 12)

    def i32(dxl_id: int, address: int) -> int:
        return int.from_bytes(reader.getData(dxl_id, address, 4).to_bytes(4, "little"), "little", signed=True)

    assert i32(3, 132) == 1023
    assert i32(11, 132) == 912
    assert i32(11, 136) == 900  # the pressure the regulator now drives the chamber to
    assert (i32(20, 132), i32(20, 136), i32(20, 140)) == (-150, 225, -18000)
    assert (i32(21, 132), i32(21, 136)) == (2500, 1000)


def test_sdk_bulk_read_mixed_items(rig: tuple[sdk.PortHandler, bd.SoftArmBus]) -> None:
    port, arm = rig
    arm.valves[2].present_mbar = 1555
    reader = sdk.GroupBulkRead(port, PH)
    assert reader.addParam(1, 0, 2)
    assert reader.addParam(13, 132, 4)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert reader.getData(1, 0, 2) == bd.XM430_W350_MODEL
    assert reader.getData(13, 132, 4) == 1555


def test_sdk_sees_faults(rig: tuple[sdk.PortHandler, bd.SoftArmBus]) -> None:
    port, arm = rig
    arm.apply_fault({"device": 3, "fault": "hardware_error", "bits": bd.XHardwareError.OVERLOAD})
    value, result, error = PH.read1ByteTxRx(port, 3, 70)
    assert (value, result) == (bd.XHardwareError.OVERLOAD, sdk.COMM_SUCCESS)
    assert error & sdk.protocol2_packet_handler.ERRBIT_ALERT
    assert "Hardware error" in PH.getRxPacketError(error)
    # Shut down: torque cannot come back until a Reboot, and the condition is gone.
    assert PH.write1ByteTxRx(port, 3, 64, 1) == (sdk.COMM_SUCCESS, dxl.ALERT_BIT | E.RESULT_FAIL)
    arm.apply_fault({"device": 3, "fault": "hardware_error", "bits": 0})
    assert PH.reboot(port, 3) == (sdk.COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 3, 64, 1) == (sdk.COMM_SUCCESS, 0)

    arm.apply_fault({"device": 12, "fault": "silent"})
    assert PH.ping(port, 12)[1] == sdk.COMM_RX_TIMEOUT
    arm.apply_fault({"device": 12, "fault": "clear"})
    arm.apply_fault({"device": 20, "fault": "crc"})
    assert PH.ping(port, 20)[1] == sdk.COMM_RX_CORRUPT
