"""The emulated exoskeleton board on its own: boot-up, NMT, heartbeats, its own brakes, PDOs, SDO, faults."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spinal.device_sim.faults import FaultError
from spinal.device_sim.rigs.fes_elbow.exo_board import EmulatedExoBoard, ExoBoardConfig
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex

MS = 1_000_000
NODE = ex.DEFAULT_NODE_ID
HOST = ex.HOST_NODE_ID
ALL_ENGAGED = (True, True, True)


class Wire:
    """Collects what the board sends, with the time the test sent it at."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def __call__(self, arb_id: int, data: bytes) -> None:
        self.frames.append((arb_id, bytes(data)))

    def on(self, function: int) -> list[bytes]:
        return [d for a, d in self.frames if a == function | NODE]

    def heartbeats(self) -> list[int]:
        return [co.decode_heartbeat(d) for d in self.on(co.Function.HEARTBEAT)]  # type: ignore[misc]

    def emcys(self) -> list[co.Emcy]:
        return [co.decode_emcy(d) for d in self.on(co.Function.SYNC_EMCY)]  # type: ignore[misc]

    def tpdos(self) -> list[bytes]:
        return self.on(co.Function.TPDO1)

    def sdo(self) -> list[object]:
        return [co.decode_sdo_response(d) for d in self.on(co.Function.SDO_TX)]

    def clear(self) -> None:
        self.frames.clear()


class Bench:
    """A board, its wire and a clock the test advances in 1 ms steps, ticking the board as it goes; the
    board's sampler counts the samples it is asked for."""

    def __init__(self, config: ExoBoardConfig | None = None) -> None:
        self.wire = Wire()
        self.samples: list[int] = []
        self.board = EmulatedExoBoard(
            NODE, config or ExoBoardConfig(), self.wire, lambda: self.samples.append(self.now)
        )
        self.now = 0

    def run_ms(self, ms: int, *, host_heartbeat_ms: int | None = None, sync_ms: int | None = None) -> None:
        for _ in range(ms):
            self.now += MS
            if host_heartbeat_ms and (self.now // MS) % host_heartbeat_ms == 0:
                self.send(*co.encode_heartbeat(HOST, co.NmtState.OPERATIONAL))
            if sync_ms and (self.now // MS) % sync_ms == 0:
                self.send(*co.encode_sync())
            self.board.tick(self.now)

    def send(self, arb_id: int, data: bytes, is_remote: bool = False) -> None:
        self.board.on_frame(arb_id, data, is_remote, self.now)

    def nmt(self, command: int, node: int = NODE) -> None:
        self.send(*co.encode_nmt(command, node))

    def sdo_read(self, index: int, subindex: int = 0) -> object:
        self.wire.clear()
        self.send(*co.encode_sdo_upload_request(NODE, index, subindex))
        (answer,) = self.wire.sdo()
        return answer

    def read_data(self, index: int, subindex: int = 0) -> bytes:
        answer = self.sdo_read(index, subindex)
        assert isinstance(answer, co.SdoUploadResponse)
        return answer.data

    def sdo_write(self, index: int, subindex: int, data: bytes) -> object:
        self.wire.clear()
        self.send(*co.encode_sdo_download_request(NODE, index, subindex, data))
        (answer,) = self.wire.sdo()
        return answer

    def brakes(self, elbow: bool, rotation: bool, elevation: bool) -> None:
        self.send(co.cob_id(co.Function.RPDO1, NODE), ex.RPDO1.pack((elbow, rotation, elevation)))

    def booted_operational(self) -> None:
        self.run_ms(25)
        self.nmt(co.NmtCommand.START)


def test_boot_up_after_boot_time_then_pre_operational_heartbeats() -> None:
    bench = Bench()
    bench.run_ms(19)
    assert bench.wire.frames == [], "a booting board is silent"
    bench.run_ms(1)
    assert bench.wire.frames == [(0x700 + NODE, b"\x00")]
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL
    bench.run_ms(1000)
    assert bench.wire.heartbeats() == [0x00] + [0x7F] * 10  # 0x1017 = 100 ms
    assert bench.wire.tpdos() == [], "no PDOs before operational"
    assert bench.board.brakes_engaged() == ALL_ENGAGED


def test_frames_while_booting_are_not_heard() -> None:
    bench = Bench()
    bench.run_ms(5)
    bench.nmt(co.NmtCommand.START)
    bench.send(*co.encode_sdo_upload_request(NODE, 0x1000, 0))
    bench.run_ms(30)
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL and bench.wire.sdo() == []


def test_nmt_transitions_and_addressing() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.nmt(co.NmtCommand.START, node=NODE + 1)
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL, "a command for another node is ignored"
    bench.nmt(co.NmtCommand.START, node=0)
    assert bench.board.state == co.NmtState.OPERATIONAL, "node 0 addresses every node"
    bench.nmt(co.NmtCommand.STOP)
    assert bench.board.state == co.NmtState.STOPPED
    bench.nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL)
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL
    bench.nmt(co.NmtCommand.START)
    bench.nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL)
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL
    bench.send(0x000, b"\x01")  # one byte short: counted, not acted on
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL
    assert bench.board.counters.errors[co.DecodeFault.WRONG_LENGTH] == 1


def test_heartbeat_reports_each_state() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.wire.clear()
    bench.run_ms(100)
    bench.nmt(co.NmtCommand.STOP)
    bench.run_ms(100)
    assert bench.wire.heartbeats() == [0x05, 0x04]


def test_stopped_board_answers_no_sdo_and_sends_no_pdo() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.nmt(co.NmtCommand.STOP)
    bench.wire.clear()
    bench.send(*co.encode_sdo_upload_request(NODE, 0x1000, 0))
    bench.run_ms(200)
    assert bench.wire.sdo() == [] and bench.wire.tpdos() == []


def test_reset_node_and_reset_communication() -> None:
    bench = Bench()
    bench.run_ms(25)
    assert isinstance(bench.sdo_write(ex.PRODUCER_HEARTBEAT, 0, b"\x32\x00"), co.SdoDownloadResponse)
    bench.nmt(co.NmtCommand.START)
    bench.brakes(False, True, True)
    bench.nmt(co.NmtCommand.RESET_COMMUNICATION)
    assert bench.board.state == co.NmtState.INITIALISING
    assert bench.board.brakes_engaged() == ALL_ENGAGED, "leaving operational engages every brake"
    bench.wire.clear()
    bench.run_ms(20)
    assert bench.wire.heartbeats() == [0x00], "boot-up again after a reset"
    assert bench.sdo_read(ex.PRODUCER_HEARTBEAT) == co.SdoUploadResponse(0x1017, 0, b"\x64\x00")
    bench.nmt(co.NmtCommand.RESET_NODE)
    bench.run_ms(20)
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL
    assert bench.sdo_read(ex.IDENTITY, 4) == co.SdoUploadResponse(0x1018, 4, (1).to_bytes(4, "little"))


def test_producer_heartbeat_time_follows_0x1017() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.sdo_write(ex.PRODUCER_HEARTBEAT, 0, (50).to_bytes(2, "little"))
    bench.wire.clear()
    bench.run_ms(1000)
    assert len(bench.wire.heartbeats()) == 20
    bench.sdo_write(ex.PRODUCER_HEARTBEAT, 0, b"\0\0")
    bench.wire.clear()
    bench.run_ms(500)
    assert bench.wire.heartbeats() == [], "0 ms disables the heartbeat"


def test_tpdo1_answers_every_sync_with_a_fresh_sample() -> None:
    """Transmission type 1 (the EDS default): no SYNC, no TPDO; each SYNC samples, then sends one."""
    bench = Bench()
    bench.booted_operational()
    bench.board.measure(92.04, -35.26)
    bench.run_ms(1000)
    assert bench.wire.tpdos() == [] and bench.samples == [], "no event timer in synchronous mode"
    bench.run_ms(1000, sync_ms=40)
    tpdos = bench.wire.tpdos()
    assert len(tpdos) == 25 and len(bench.samples) == 25
    assert bench.samples == list(range(1040 * MS, 2001 * MS, 40 * MS)), "sampled at each SYNC, then sent"
    assert ex.TPDO1.unpack(tpdos[-1]) == (920, -353, True, True, True)
    bench.brakes(False, True, True)
    bench.send(*co.encode_sync(7))  # a SYNC with a counter is a SYNC
    assert ex.TPDO1.unpack(bench.wire.tpdos()[-1])[2:] == (False, True, True)
    assert len(bench.wire.tpdos()) == 26
    bench.send(co.SYNC_COB_ID, b"\x00\x00")  # not a SYNC: counted, not answered
    assert len(bench.wire.tpdos()) == 26 and bench.board.counters.errors[co.DecodeFault.WRONG_LENGTH] == 1
    bench.nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL)
    bench.run_ms(200, sync_ms=40)
    assert len(bench.wire.tpdos()) == 26, "no PDO outside operational"


def test_tpdo1_every_nth_sync_or_on_its_event_timer() -> None:
    bench = Bench()
    bench.run_ms(25)
    assert isinstance(bench.sdo_write(ex.TPDO1_COMM, 2, b"\x03"), co.SdoDownloadResponse)
    bench.nmt(co.NmtCommand.START)
    bench.run_ms(1200, sync_ms=40)
    assert len(bench.wire.tpdos()) == 10, "30 SYNCs: every third"
    assert isinstance(bench.sdo_write(ex.TPDO1_COMM, 2, b"\xfe"), co.SdoDownloadResponse)
    assert isinstance(bench.sdo_write(ex.TPDO1_COMM, 5, (40).to_bytes(2, "little")), co.SdoDownloadResponse)
    bench.nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL)
    bench.nmt(co.NmtCommand.START)
    bench.wire.clear()
    bench.run_ms(1000, sync_ms=40)
    assert len(bench.wire.tpdos()) == 26, "event-driven: at once on entering operational, then every 40 ms"


def test_sync_follows_0x1005() -> None:
    bench = Bench()
    bench.run_ms(25)
    assert bench.read_data(ex.COB_ID_SYNC) == (ex.SYNC_COB_ID_VALUE).to_bytes(4, "little")
    moved = bench.sdo_write(ex.COB_ID_SYNC, 0, (0x81).to_bytes(4, "little"))
    assert isinstance(moved, co.SdoDownloadResponse)
    bench.nmt(co.NmtCommand.START)
    bench.run_ms(200, sync_ms=40)
    assert bench.wire.tpdos() == []
    bench.send(0x81, b"")
    assert len(bench.wire.tpdos()) == 1


def test_measure_quantises_saturates_and_ignores_non_finite() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.board.measure(125.06, 1e6)
    assert bench.read_data(ex.ELBOW_ANGLE) == (1251).to_bytes(2, "little")
    assert bench.read_data(ex.ELBOW_VELOCITY) == (0x7FFF).to_bytes(2, "little")
    bench.board.measure(float("nan"), 0.0)
    assert bench.read_data(ex.ELBOW_ANGLE) == (1251).to_bytes(2, "little")


def test_rpdo_applies_only_while_operational() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.brakes(False, False, False)
    assert bench.board.brakes_engaged() == ALL_ENGAGED, "RPDO ignored in pre-operational"
    bench.nmt(co.NmtCommand.START)
    bench.brakes(False, True, False)
    assert bench.board.brakes_engaged() == (False, True, False)
    bench.nmt(co.NmtCommand.STOP)
    assert bench.board.brakes_engaged() == ALL_ENGAGED
    bench.brakes(False, False, False)
    assert bench.board.brakes_engaged() == ALL_ENGAGED, "RPDO ignored when stopped"


def test_rpdo_length_errors_send_emcy_then_error_reset() -> None:
    bench = Bench()
    bench.booted_operational()
    rpdo = co.cob_id(co.Function.RPDO1, NODE)
    bench.send(rpdo, b"")
    assert bench.board.brakes_engaged() == ALL_ENGAGED, "a short RPDO is not processed"
    bench.send(rpdo, b"\x06\x00")
    assert bench.board.brakes_engaged() == (False, True, True), "a long RPDO is processed"
    bench.send(rpdo, b"\x00")
    codes = [(e.code, e.register) for e in bench.wire.emcys()]
    assert codes == [(0x8210, 0x11), (0x8220, 0x11), (0x0000, 0x11), (0x0000, 0x00)]
    assert bench.board.error_register == 0


def test_host_heartbeat_loss_engages_every_brake_and_sends_emcy() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.run_ms(200, host_heartbeat_ms=40)
    bench.brakes(False, True, True)
    bench.run_ms(200, host_heartbeat_ms=40)
    assert bench.board.brakes_engaged() == (False, True, True) and bench.wire.emcys() == []
    bench.wire.clear()
    last_beat = bench.now - (bench.now // MS % 40) * MS
    bench.run_ms(60)  # 100 ms after the last beat: not yet
    while bench.now - last_beat <= ex.CONSUMER_HEARTBEAT_MS * MS:
        assert bench.board.brakes_engaged() == (False, True, True)
        bench.run_ms(1)
    assert bench.now - last_beat == 101 * MS
    assert bench.board.brakes_engaged() == ALL_ENGAGED
    (emcy,) = bench.wire.emcys()
    assert (emcy.code, emcy.register, emcy.vendor[0]) == (0x8130, 0x11, HOST)
    assert bench.board.state == co.NmtState.PRE_OPERATIONAL  # 0x1029 sub 1 = 0
    bench.wire.clear()
    bench.run_ms(200)
    assert bench.wire.tpdos() == [] and len(bench.wire.emcys()) == 0, "one EMCY per loss"
    bench.run_ms(100, host_heartbeat_ms=40)
    assert [(e.code, e.register) for e in bench.wire.emcys()] == [(0x0000, 0x00)]
    assert bench.board.brakes_engaged() == ALL_ENGAGED, "brakes stay on until the host releases them"


def test_no_consumer_timeout_before_the_first_host_heartbeat() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.brakes(False, True, True)
    bench.run_ms(1000)
    assert bench.board.brakes_engaged() == (False, True, True) and bench.wire.emcys() == []


@pytest.mark.parametrize(("behaviour", "state"), [(1, co.NmtState.OPERATIONAL), (2, co.NmtState.STOPPED)])
def test_error_behaviour_0x1029(behaviour: int, state: int) -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.sdo_write(ex.ERROR_BEHAVIOR, 1, bytes((behaviour,)))
    bench.nmt(co.NmtCommand.START)
    bench.run_ms(100, host_heartbeat_ms=40)
    bench.brakes(False, False, False)
    bench.run_ms(200)
    assert bench.board.state == state
    assert bench.board.brakes_engaged() == ALL_ENGAGED
    assert [e.code for e in bench.wire.emcys()] == [0x8130]


def test_consumer_time_follows_0x1016() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.sdo_write(ex.CONSUMER_HEARTBEAT, 1, ex.consumer_heartbeat_value(HOST, 300).to_bytes(4, "little"))
    bench.nmt(co.NmtCommand.START)
    bench.run_ms(100, host_heartbeat_ms=40)
    bench.brakes(False, True, True)
    bench.run_ms(280)
    assert bench.board.brakes_engaged() == (False, True, True)
    bench.run_ms(30)
    assert bench.board.brakes_engaged() == ALL_ENGAGED


def test_sdo_server_answers_and_aborts() -> None:
    bench = Bench()
    bench.run_ms(25)
    assert bench.sdo_read(ex.DEVICE_TYPE) == co.SdoUploadResponse(0x1000, 0, bytes(4))
    assert bench.read_data(ex.TPDO1_COMM, 1) == (0x40000190).to_bytes(4, "little")
    assert bench.read_data(ex.TPDO1_MAPPING, 3) == (0x20100101).to_bytes(4, "little")
    assert bench.sdo_read(ex.BRAKE_STATE, 1) == co.SdoUploadResponse(0x2010, 1, b"\x01")
    aborts = {
        (0x3000, 0, None): co.SdoAbortCode.NO_OBJECT,
        (0x1018, 7, None): co.SdoAbortCode.NO_SUBINDEX,
        (0x1800, 3, None): co.SdoAbortCode.NO_SUBINDEX,
        (0x1000, 0, b"\0\0\0\0"): co.SdoAbortCode.WRITE_READ_ONLY,
        (0x1A00, 1, b"\0\0\0\0"): co.SdoAbortCode.WRITE_READ_ONLY,
        (0x1017, 0, b"\x01\x00\x00"): co.SdoAbortCode.LENGTH_TOO_HIGH,
        (0x1016, 1, b"\x01\x00"): co.SdoAbortCode.LENGTH_TOO_LOW,
        (0x2020, 1, b"\x02"): co.SdoAbortCode.INVALID_VALUE,
        (0x1800, 2, b"\x00"): co.SdoAbortCode.INVALID_VALUE,  # acyclic synchronous: not supported
        (0x1800, 2, b"\xf1"): co.SdoAbortCode.INVALID_VALUE,  # reserved
        (0x1800, 2, b"\xfc"): co.SdoAbortCode.INVALID_VALUE,  # RTR-only: RTR is not allowed
        (0x1800, 2, b"\xf0"): None,  # every 240th SYNC
        (0x1400, 2, b"\x01"): co.SdoAbortCode.INVALID_VALUE,  # RPDO1 applies on reception only
        (0x1005, 0, (0x40000080).to_bytes(4, "little")): co.SdoAbortCode.INVALID_VALUE,  # generate: no
        (0x1800, 1, (0x191).to_bytes(4, "little")): co.SdoAbortCode.INVALID_VALUE,  # valid and RTR allowed
        (0x1400, 1, (0x211).to_bytes(4, "little")): co.SdoAbortCode.INVALID_VALUE,  # moved while valid
        (0x1400, 1, (ex.PDO_NOT_VALID | 0x210).to_bytes(4, "little")): None,  # disabling is fine
        (0x1400, 1, (0x000).to_bytes(4, "little")): co.SdoAbortCode.INVALID_VALUE,  # NMT's id: restricted
        (0x1400, 1, (0x705).to_bytes(4, "little")): co.SdoAbortCode.INVALID_VALUE,  # heartbeat range
        (0x1016, 1, (0x01010064).to_bytes(4, "little")): co.SdoAbortCode.INVALID_VALUE,
        (0x1029, 1, b"\x03"): co.SdoAbortCode.INVALID_VALUE,
    }
    for (index, sub, data), code in aborts.items():
        answer = bench.sdo_read(index, sub) if data is None else bench.sdo_write(index, sub, data)
        expected = co.SdoDownloadResponse(index, sub) if code is None else co.SdoAbort(index, sub, code)
        assert answer == expected, (hex(index), sub)


def test_sdo_write_without_size_and_pdo_cob_id_rewrite() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.wire.clear()
    bench.send(co.Function.SDO_RX | NODE, bytes.fromhex("2217100032000000"))  # 0x1017 = 50, size not given
    assert bench.wire.sdo() == [co.SdoDownloadResponse(0x1017, 0)]
    invalid = ex.PDO_NOT_VALID | ex.PDO_RTR_NOT_ALLOWED | 0x190
    assert isinstance(bench.sdo_write(0x1800, 1, invalid.to_bytes(4, "little")), co.SdoDownloadResponse)
    bench.nmt(co.NmtCommand.START)
    bench.run_ms(200, sync_ms=40)
    assert bench.wire.tpdos() == [], "an invalid TPDO is not sent"
    moved = ex.PDO_RTR_NOT_ALLOWED | 0x1A0
    assert isinstance(bench.sdo_write(0x1800, 1, moved.to_bytes(4, "little")), co.SdoDownloadResponse)
    bench.run_ms(40, sync_ms=40)
    assert [a for a, _ in bench.wire.frames if a == 0x1A0], "sent on its new COB-ID"


def test_sdo_segmented_upload_and_its_errors() -> None:
    bench = Bench()
    bench.run_ms(25)
    assert bench.sdo_read(ex.DEVICE_NAME) == co.SdoSegmentedUploadResponse(0x1008, 0, 28)
    text = b""
    for toggle in (0, 1, 0, 1):
        bench.wire.clear()
        bench.send(*co.encode_sdo_upload_segment_request(NODE, toggle))
        (segment,) = bench.wire.sdo()
        assert isinstance(segment, co.SdoUploadSegment) and segment.toggle == toggle
        text += segment.data
    assert segment.last and text == b"spinal FES elbow exoskeleton"
    bench.sdo_read(ex.DEVICE_NAME)
    bench.wire.clear()
    bench.send(*co.encode_sdo_upload_segment_request(NODE, 1))
    assert bench.wire.sdo() == [co.SdoAbort(0x1008, 0, co.SdoAbortCode.TOGGLE_NOT_ALTERNATED)]
    bench.wire.clear()
    bench.send(*co.encode_sdo_upload_segment_request(NODE, 0))
    assert bench.wire.sdo() == [co.SdoAbort(0x1008, 0, co.SdoAbortCode.COMMAND_SPECIFIER)]


def test_sdo_refuses_block_and_segmented_download_and_ignores_short_frames() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.wire.clear()
    rx = co.Function.SDO_RX | NODE
    bench.send(rx, bytes.fromhex("c408100000000000"))  # block upload initiate
    bench.send(rx, bytes.fromhex("2117100002000000"))  # segmented download of 2 bytes to 0x1017
    bench.send(rx, bytes.fromhex("2100100004000000"))  # segmented download to read-only 0x1000
    bench.send(rx, bytes.fromhex("40001000"))  # 4 bytes: not an SDO frame
    assert bench.wire.sdo() == [
        co.SdoAbort(0x1008, 0, co.SdoAbortCode.COMMAND_SPECIFIER),
        co.SdoAbort(0x1017, 0, co.SdoAbortCode.UNSUPPORTED_ACCESS),
        co.SdoAbort(0x1000, 0, co.SdoAbortCode.WRITE_READ_ONLY),
    ]


def test_brake_command_by_sdo_and_heartbeat_from_an_unmonitored_node() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.sdo_write(ex.BRAKE_COMMAND, 2, b"\x00")
    assert bench.board.brakes_engaged() == (True, False, True)
    bench.send(*co.encode_heartbeat(HOST + 1, co.NmtState.OPERATIONAL))
    bench.run_ms(500)
    assert bench.wire.emcys() == [], "only the configured host is monitored"


def test_fault_silent_cuts_the_board_off_yet_its_brakes_still_engage() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.run_ms(100, host_heartbeat_ms=40)
    bench.brakes(False, True, True)
    bench.board.apply_fault({"fault": "silent"})
    bench.wire.clear()
    bench.run_ms(300, host_heartbeat_ms=40)
    assert bench.wire.frames == []
    assert bench.board.brakes_engaged() == ALL_ENGAGED, "a cut cable is a lost host heartbeat"
    bench.board.apply_fault({"fault": "clear"})
    bench.run_ms(100, host_heartbeat_ms=40)
    assert bench.wire.heartbeats() == [0x7F]


def test_fault_stuck_goniometer() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.board.measure(100.0, 20.0)
    bench.board.apply_fault({"fault": "stuck"})
    bench.board.measure(110.0, 20.0)
    bench.run_ms(40, sync_ms=40)
    assert ex.TPDO1.unpack(bench.wire.tpdos()[-1])[:2] == (1000, 0)


def test_fault_emcy_now() -> None:
    bench = Bench()
    bench.run_ms(25)
    bench.board.apply_fault({"fault": "emcy", "code": 0x5000})
    bench.board.apply_fault({"fault": "emcy", "code": 0x5000})
    assert [(e.code, e.register) for e in bench.wire.emcys()] == [(0x5000, 0x01)] * 2
    assert bench.sdo_read(ex.ERROR_REGISTER) == co.SdoUploadResponse(0x1001, 0, b"\x01")
    for bad in ({"fault": "emcy", "code": 0}, {"fault": "emcy", "code": "x"}, {"fault": "melt"}):
        with pytest.raises(FaultError):
            bench.board.apply_fault(bad)


@pytest.mark.parametrize(("mode", "reason"), [("short", co.DecodeFault.WRONG_LENGTH), ("garbled", None)])
def test_fault_corrupt_tpdo(mode: str, reason: co.DecodeFault | None) -> None:
    bench = Bench()
    bench.booted_operational()
    bench.board.measure(90.0, 0.0)
    bench.board.apply_fault({"fault": "corrupt", "mode": mode})
    bench.run_ms(40, sync_ms=40)
    decoded = ex.TPDO1.unpack(bench.wire.tpdos()[-1])
    if reason is not None:
        assert decoded.reason == reason  # type: ignore[union-attr]
    else:
        assert decoded[0] == -901  # every byte inverted: ~900
    with pytest.raises(FaultError):
        bench.board.apply_fault({"fault": "corrupt", "mode": "nan"})


_BOARD_IDS = [0x000, 0x080, 0x700 + HOST, *(f | NODE for f in (co.Function.RPDO1, co.Function.SDO_RX))]
# Every length, and the lengths NMT (2), heartbeat (1) and SDO (8) frames have, more often.
_PAYLOADS = st.one_of(st.binary(max_size=8), *(st.binary(min_size=n, max_size=n) for n in (1, 2, 8)))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(_BOARD_IDS), _PAYLOADS, st.booleans(), st.integers(0, 50)),
        max_size=40,
    )
)
def test_random_frames_never_break_the_board(frames: list[tuple[int, bytes, bool, int]]) -> None:
    """Whatever arrives, the board never raises, and stopped or resetting it holds every brake."""
    bench = Bench()
    bench.run_ms(25)
    bench.nmt(co.NmtCommand.START)
    for arb_id, data, is_remote, wait_ms in frames:
        bench.send(arb_id, data, is_remote)
        bench.run_ms(wait_ms)
        engaged = bench.board.brakes_engaged()
        assert len(engaged) == 3 and all(isinstance(b, bool) for b in engaged)
        if bench.board.state in (co.NmtState.STOPPED, co.NmtState.INITIALISING):
            assert engaged == ALL_ENGAGED


_OBJECTS = sorted(EmulatedExoBoard(NODE, ExoBoardConfig(), lambda a, d: None).store.specs)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(_OBJECTS), st.binary(min_size=1, max_size=4)), max_size=30))
def test_random_sdo_writes_never_break_the_board(writes: list[tuple[tuple[int, int], bytes]]) -> None:
    """Any value written to any object is either taken or refused with an abort; the board keeps going."""
    bench = Bench()
    bench.run_ms(25)
    bench.nmt(co.NmtCommand.START)
    for (index, sub), data in writes:
        if bench.board.state in (co.NmtState.STOPPED, co.NmtState.INITIALISING):
            bench.run_ms(25)
            bench.nmt(co.NmtCommand.START)
        answer = bench.sdo_write(index, sub, data)
        assert answer == co.SdoDownloadResponse(index, sub) or isinstance(answer, co.SdoAbort)
        bench.run_ms(10)
    bench.run_ms(500)
    assert len(bench.board.brakes_engaged()) == 3


def test_remote_frames_are_not_answered() -> None:
    bench = Bench()
    bench.booted_operational()
    bench.wire.clear()
    bench.send(co.cob_id(co.Function.TPDO1, NODE), b"", is_remote=True)
    bench.send(co.cob_id(co.Function.HEARTBEAT, NODE), b"", is_remote=True)
    assert bench.wire.frames == []
