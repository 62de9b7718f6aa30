"""The `canopen` package as a peer, both ways, over the in-process python-can bus.

Master → board: canopen's RemoteNode, built from our EDS, drives the emulated exoskeleton board (SDO,
NMT, heartbeats, TPDO1, RPDO1) while a small thread ticks the board. Codec → canopen: frames our codec
builds are understood by canopen's own slave (LocalNode), EMCY consumer and NMT master, and theirs by us.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

import spinal.firmware_host.transports.inproc_bus  # noqa: F401  (registers the `inproc` interface)
from spinal.device_sim.rigs.fes_elbow.exo_board import EmulatedExoBoard, ExoBoardConfig
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex

NODE = ex.DEFAULT_NODE_ID
HOST = ex.HOST_NODE_ID
EDS = str(ex.EDS_PATH)
TIMEOUT_S = 5.0  # generous: two cores shared by every helper's tests
_channels = itertools.count()


def wait_until(condition: Callable[[], bool], timeout_s: float = TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


class BoardOnBus:
    """The emulated board behind its own bus handle, ticked by a thread; `lock` guards the board."""

    def __init__(self, channel: str, serial_number: int) -> None:
        self.bus = can.Bus(interface="inproc", channel=channel)
        self.lock = threading.Lock()
        self.board = EmulatedExoBoard(NODE, ExoBoardConfig(serial_number=serial_number), self._send)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="exo-board", daemon=True)

    def _send(self, arb_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))

    def start(self) -> None:
        with self.lock:
            self.board.power_on(time.monotonic_ns())
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.002)
            with self.lock:
                now = time.monotonic_ns()
                if msg is not None:
                    self.board.on_frame(msg.arbitration_id, msg.data, msg.is_remote_frame, now)
                self.board.tick(now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(TIMEOUT_S)
        self.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"canopen-peer-{next(_channels)}"


@pytest.fixture
def network(channel: str) -> Iterator[canopen.Network]:
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05  # its receive thread wakes this often, so disconnect is quick
    net.connect(interface="inproc", channel=channel)
    yield net
    net.disconnect()


@pytest.fixture
def board(channel: str, network: canopen.Network) -> Iterator[BoardOnBus]:
    on_bus = BoardOnBus(channel, serial_number=0x00C0FFEE)
    yield on_bus
    on_bus.close()


def test_canopen_master_drives_the_emulated_board(network: canopen.Network, board: BoardOnBus) -> None:
    node = canopen.RemoteNode(NODE, EDS)
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = TIMEOUT_S
    states: list[int] = []
    node.nmt.add_heartbeat_callback(states.append)
    board.start()
    assert wait_until(lambda: 0x00 in states), "boot-up message"
    assert node.nmt.state == "PRE-OPERATIONAL"

    # SDO: mandatory objects, heartbeat time, identity, a string (segmented upload), aborts, a write.
    assert node.sdo[0x1000].raw == ex.DEVICE_TYPE_VALUE
    assert node.sdo[0x1017].raw == ex.PRODUCER_HEARTBEAT_MS
    identity = node.sdo[0x1018]
    assert [identity[s].raw for s in (1, 2, 3, 4)] == [
        ex.VENDOR_ID,
        ex.PRODUCT_CODE,
        ex.REVISION_NUMBER,
        0xC0FFEE,
    ]
    assert node.sdo["Manufacturer device name"].raw == "spinal FES elbow exoskeleton"
    with pytest.raises(SdoAbortedError) as missing:
        node.sdo.upload(0x3000, 0)
    assert missing.value.code == co.SdoAbortCode.NO_OBJECT
    with pytest.raises(SdoAbortedError) as read_only:
        node.sdo[0x1000].raw = 1
    assert read_only.value.code == co.SdoAbortCode.WRITE_READ_ONLY
    node.sdo[0x1016][1].raw = ex.consumer_heartbeat_value(HOST, 1000)  # threads on a busy machine
    assert node.sdo[0x1016][1].raw == 0x000103E8

    # The PDO configuration, read by SDO the way canopen does it.
    node.tpdo.read()
    node.rpdo.read()
    tpdo, rpdo = node.tpdo[1], node.rpdo[1]
    assert (tpdo.cob_id, tpdo.enabled, tpdo.rtr_allowed) == (0x180 + NODE, True, False)
    assert tpdo.trans_type == ex.TPDO1_TRANSMISSION_TYPE  # synchronous: canopen reads no event timer
    assert [(v.index, v.subindex, v.length) for v in tpdo.map] == [
        (e.index, e.subindex, e.bits) for e in ex.TPDO1_ENTRIES
    ]
    assert (rpdo.cob_id, len(rpdo.map)) == (0x200 + NODE, 3)

    # Host heartbeat, NMT start, canopen's SYNC producer at 25 Hz: TPDO1 answers each SYNC.
    beat = network.send_periodic(0x700 + HOST, [co.NmtState.OPERATIONAL], 0.04)
    node.nmt.state = "OPERATIONAL"
    network.sync.start(0.04)
    assert wait_until(lambda: node.nmt.state == "OPERATIONAL" and states[-1] == 0x05)
    with board.lock:
        board.board.measure(97.34, -4.2)
    assert wait_until(lambda: tpdo.wait_for_reception(1.0) is not None and tpdo["Elbow angle"].raw == 973)
    assert tpdo["Elbow angle"].phys == pytest.approx(97.3)
    assert tpdo["Elbow angular velocity"].phys == pytest.approx(-4.2)
    assert [tpdo[f"Brake state.{name}"].raw for name in _BRAKE_NAMES] == [True, True, True]

    # RPDO1 from canopen: the board releases the elbow brake, and says so in TPDO1.
    rpdo["Brake command.Elbow brake"].raw = False
    rpdo["Brake command.Shoulder rotation brake"].raw = True
    rpdo["Brake command.Shoulder elevation brake"].raw = True
    rpdo.transmit()
    assert wait_until(lambda: board.board.brakes_engaged() == (False, True, True))
    assert wait_until(
        lambda: tpdo.wait_for_reception(1.0) is not None and tpdo["Brake state.Elbow brake"].raw is False
    )

    # The host's heartbeat stops: the board engages every brake by itself and sends EMCY 0x8130.
    network.sync.stop()
    beat.stop()
    emcy = node.emcy.wait(0x8130, timeout=TIMEOUT_S)
    assert emcy is not None and emcy.register == 0x11 and emcy.data[0] == HOST
    assert board.board.brakes_engaged() == (True, True, True)
    assert wait_until(lambda: states[-1] == 0x7F), "0x1029: operational → pre-operational"
    assert node.sdo[0x2010][1].raw is True


_BRAKE_NAMES = ("Elbow brake", "Shoulder rotation brake", "Shoulder elevation brake")


class Tap:
    """A raw bus handle that keeps every frame it receives, for the codec side of the peer tests."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="inproc", channel=channel)

    def send(self, arb_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))

    def expect(self, arb_id: int) -> bytes:
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline:
            msg = self.bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == arb_id:
                return bytes(msg.data)
        raise AssertionError(f"no frame on {arb_id:#x}")

    def request(self, frame: tuple[int, bytes]) -> object:
        self.send(*frame)
        return co.decode_sdo_response(self.expect(0x580 + NODE))


@pytest.fixture
def tap(channel: str, network: canopen.Network) -> Iterator[Tap]:
    t = Tap(channel)
    yield t
    t.bus.shutdown()


def test_our_sdo_client_frames_against_canopens_slave(network: canopen.Network, tap: Tap) -> None:
    slave = canopen.LocalNode(NODE, EDS)
    network.add_node(slave)
    answer = tap.request(co.encode_sdo_upload_request(NODE, 0x1017, 0))
    assert answer == co.SdoUploadResponse(0x1017, 0, (100).to_bytes(2, "little"))
    assert co.decode_value(co.DataType.UNSIGNED16, answer.data) == 100  # type: ignore[attr-defined]
    start = tap.request(co.encode_sdo_upload_request(NODE, 0x1008, 0))
    assert start == co.SdoSegmentedUploadResponse(0x1008, 0, 28)
    text, toggle, last = b"", 0, False
    while not last:
        segment = tap.request(co.encode_sdo_upload_segment_request(NODE, toggle))
        assert isinstance(segment, co.SdoUploadSegment) and segment.toggle == toggle
        text, toggle, last = text + segment.data, toggle ^ 1, segment.last
    assert text == b"spinal FES elbow exoskeleton"
    write = co.encode_sdo_download_request(NODE, 0x1017, 0, co.encode_value(co.DataType.UNSIGNED16, 250))
    assert tap.request(write) == co.SdoDownloadResponse(0x1017, 0)
    assert slave.sdo[0x1017].raw == 250
    refused = tap.request(co.encode_sdo_download_request(NODE, 0x1000, 0, bytes(4)))
    assert refused == co.SdoAbort(0x1000, 0, co.SdoAbortCode.WRITE_READ_ONLY)


def test_pdos_both_ways_with_canopens_slave(network: canopen.Network, tap: Tap) -> None:
    slave = canopen.LocalNode(NODE, EDS)
    network.add_node(slave)
    slave.tpdo.read(from_od=True)
    slave.rpdo.read(from_od=True)
    tpdo = slave.tpdo[1]
    tpdo["Elbow angle"].raw = 1234
    tpdo["Elbow angular velocity"].raw = -567
    tpdo["Brake state.Elbow brake"].raw = False
    tpdo["Brake state.Shoulder rotation brake"].raw = True
    tpdo["Brake state.Shoulder elevation brake"].raw = False
    tpdo.transmit()
    assert ex.TPDO1.unpack(tap.expect(0x180 + NODE)) == (1234, -567, False, True, False)
    rpdo = slave.rpdo[1]
    tap.send(0x200 + NODE, ex.RPDO1.pack((True, False, True)))
    assert wait_until(lambda: rpdo.is_received)
    assert [rpdo[f"Brake command.{name}"].raw for name in _BRAKE_NAMES] == [True, False, True]


def test_nmt_heartbeat_and_emcy_both_ways(network: canopen.Network, tap: Tap) -> None:
    slave = canopen.LocalNode(NODE, EDS)
    network.add_node(slave)
    remote = canopen.RemoteNode(NODE + 1, EDS)
    network.add_node(remote)
    tap.send(*co.encode_nmt(co.NmtCommand.START, NODE))
    assert wait_until(lambda: slave.nmt.state == "OPERATIONAL")
    tap.send(*co.encode_nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL, 0))
    assert wait_until(lambda: slave.nmt.state == "PRE-OPERATIONAL")
    tap.send(*co.encode_heartbeat(NODE + 1, co.NmtState.STOPPED))
    assert wait_until(lambda: remote.nmt.state == "STOPPED")
    tap.send(*co.encode_emcy(NODE + 1, co.EmcyCode.HEARTBEAT, 0x11, b"\x01"))
    assert wait_until(lambda: len(remote.emcy.active) == 1)
    (active,) = remote.emcy.active
    assert (active.code, active.register, active.data) == (0x8130, 0x11, b"\x01\0\0\0\0")
    tap.send(*co.encode_emcy(NODE + 1, co.EmcyCode.NO_ERROR, 0))
    assert wait_until(lambda: remote.emcy.active == [] and len(remote.emcy.log) == 2), "error reset"

    remote.nmt.send_command(co.NmtCommand.RESET_COMMUNICATION)
    assert co.decode_nmt(tap.expect(0x000)) == co.NmtMessage(0x82, NODE + 1)
    slave.emcy.send(co.EmcyCode.PDO_LENGTH, 0x11, b"\x02")
    assert co.decode_emcy(tap.expect(0x80 + NODE)) == co.Emcy(0x8210, 0x11, b"\x02\0\0\0\0")


def test_abort_codes_are_the_ones_canopen_knows() -> None:
    known = set(SdoAbortedError.CODES)
    assert {int(code) for code in co.SdoAbortCode} <= known
