"""The exoskeleton driver: the CANopen master's side of the board, with pure codec calls in the loop.

Start-up, one step a tick once the one before it was answered: NMT reset communication (wait for the
boot-up), SDO writes of the board's consumer heartbeat (0x1016, watching this host) and producer
heartbeat (0x1017), an SDO read of the identity's product code (0x1018:2), NMT start. Every tick it
sends SYNC (the board samples the goniometer and answers with TPDO1, its EDS's transmission type 1, so
each reading answers one tick and the next tick knows whether it came), the host's heartbeat (at its
period) and RPDO1 with the brake commands; TPDO1 is decoded into angle, velocity, derived acceleration
and brake states, the board's heartbeat and EMCY into its state.

The `canopen` package is not used here: its SDO client blocks until the answer comes, which cannot
work on the lockstep clock (the board answers only when the clock moves) and would stall a real-time
tick; the same requests go out through our codec, one per tick, answered by the next.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex
from spinal.firmware_host.rigs.fes_elbow.spec import FesSpec
from spinal.firmware_host.rigs.fes_elbow.state import ElbowState
from spinal.firmware_host.transports.can_transport import CanPort
from spinal.firmware_host.transports.frame_router import FrameRouter

_OPERATIONAL = int(co.NmtState.OPERATIONAL)
_BOOT_UP = int(co.NmtState.INITIALISING)
_TPDO_SIZE = ex.TPDO1.size


def _emcy_name(code: int) -> str:
    try:
        return co.EmcyCode(code).name
    except ValueError:
        return "device specific" if code & 0xFF00 == 0xFF00 else "unlisted"


class ExoDriver:
    """Decodes the board's broadcasts, sends heartbeat and brake commands, runs the start-up."""

    def __init__(self, spec: FesSpec, state: ElbowState, port: CanPort, router: FrameRouter) -> None:
        e = spec.exoskeleton
        self.state = state
        self.port = port
        self.node = int(e["node_id"])
        self.host = int(e["host_node_id"])
        self.counters_ = co.FrameCounters()
        self._heartbeat_cob, self._heartbeat_data = co.encode_heartbeat(self.host, co.NmtState.OPERATIONAL)
        self._sync_cob, self._sync_data = co.encode_sync()
        self._rpdo_cob = co.cob_id(co.Function.RPDO1, self.node)
        # RPDO1 payloads for the eight brake combinations, packed once.
        self._rpdo = {
            bits: ex.RPDO1.pack([bool(bits & 1), bool(bits & 2), bool(bits & 4)]) for bits in range(8)
        }
        self._heartbeat_every = round(e["host_heartbeat_ms"] * spec.rate_hz / 1000.0)
        self._ticks = 0
        self._tpdos_seen = 0
        self._timeout_ns = round(e["sdo_timeout_s"] * 1e9)
        self._consumer = ex.consumer_heartbeat_value(self.host, int(e["consumer_heartbeat_ms"]))
        self._producer_ms = int(e["heartbeat_ms"])
        self._last_velocity = float("nan")
        self._last_tpdo_ns = 0
        self._steps: list[tuple[str, Callable[[], None]]] = [
            ("boot-up after NMT reset communication", self._reset_communication),
            ("SDO write 0x1016:1 (consumer heartbeat)", self._write_consumer),
            ("SDO write 0x1017 (producer heartbeat)", self._write_producer),
            ("SDO read 0x1018:2 (product code)", self._read_product),
            ("NMT start, then an operational heartbeat", self._start_node),
        ]
        self._step = len(self._steps)
        self._waiting: tuple[int, int] | None = None  # (index, subindex) of the SDO or (−1, −1): boot-up
        self._sent_ns = 0
        self.emcys: list[dict[str, int]] = []
        self.device: dict[str, Any] = {}
        for function, handler in (
            (co.Function.TPDO1, self._on_tpdo),
            (co.Function.HEARTBEAT, self._on_heartbeat),
            (co.Function.SYNC_EMCY, self._on_emcy),
            (co.Function.SDO_TX, self._on_sdo),
        ):
            router.register(spec.exoskeleton["bus"], co.cob_id(function, self.node), handler)

    # -- what the board says --------------------------------------------------------------------

    def _on_tpdo(self, arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
        if is_remote:
            return
        values = (
            ex.TPDO1.unpack(data)
            if len(data) == _TPDO_SIZE
            else co.DecodeError(co.DecodeFault.WRONG_LENGTH, bytes(data))
        )
        self.counters_.record(values)
        if isinstance(values, co.DecodeError):
            return
        s = self.state
        obs = s.observed
        angle, velocity, b0, b1, b2 = values
        velocity = velocity * ex.VELOCITY_SCALE_DEG_S
        obs[0] = angle * ex.ANGLE_SCALE_DEG
        dt = now_ns - self._last_tpdo_ns
        if dt > 0 and self._last_velocity == self._last_velocity:  # not NaN: a velocity came before
            obs[2] = (velocity - self._last_velocity) * 1e9 / dt
        obs[1] = velocity
        obs[3] = b0
        obs[4] = b1
        obs[5] = b2
        self._last_velocity = velocity
        self._last_tpdo_ns = now_ns
        s.angle_counts = angle
        s.angle_stamp_ns = now_ns
        s.tpdos += 1

    def _on_heartbeat(self, arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
        if is_remote:
            return
        nmt = co.decode_heartbeat(data)
        self.counters_.record(nmt)
        if isinstance(nmt, co.DecodeError):
            return
        s = self.state
        s.exo_state = nmt
        s.exo_heartbeat_ns = now_ns
        if nmt == _BOOT_UP and self._waiting == (-1, -1):
            self._waiting = None
        elif nmt == _OPERATIONAL and self._step == len(self._steps) - 1 and self._waiting is None:
            self._step = len(self._steps)  # start-up done
            s.exo_ready = True
            s.exo_startup = None

    def _on_emcy(self, arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
        if is_remote:
            return
        emcy = co.decode_emcy(data)
        self.counters_.record(emcy)
        if isinstance(emcy, co.DecodeError):
            self.state.exo_fault = "exoskeleton sent a malformed EMCY"
            return
        if len(self.emcys) < 32:
            self.emcys.append({"code": emcy.code, "register": emcy.register})
        if emcy.code != co.EmcyCode.NO_ERROR and self.state.exo_fault is None:
            self.state.exo_fault = (
                f"exoskeleton EMCY 0x{emcy.code:04X} ({_emcy_name(emcy.code)}), "
                f"error register 0x{emcy.register:02X}"
            )

    def _on_sdo(self, arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
        if is_remote:
            return
        answer = co.decode_sdo_response(data)
        self.counters_.record(answer)
        waiting = self._waiting
        if waiting is None or waiting[0] < 0 or isinstance(answer, co.DecodeError):
            return
        if isinstance(answer, co.SdoAbort) and (answer.index, answer.subindex) == waiting:
            self.state.exo_startup = (
                f"exoskeleton refused SDO 0x{answer.index:04X}:{answer.subindex}: abort 0x{answer.code:08X}"
            )
            self._step = len(self._steps)
        elif isinstance(answer, co.SdoDownloadResponse) and (answer.index, answer.subindex) == waiting:
            self._waiting = None
        elif isinstance(answer, co.SdoUploadResponse) and (answer.index, answer.subindex) == waiting:
            product = int.from_bytes(answer.data[:4].ljust(4, b"\0"), "little")
            self.device["product_code"] = product
            if product != ex.PRODUCT_CODE:
                self.state.exo_startup = (
                    f"node {self.node} is not the exoskeleton board: product code 0x{product:08X}, "
                    f"expected 0x{ex.PRODUCT_CODE:08X}"
                )
                self._step = len(self._steps)
            else:
                self._waiting = None

    # -- start-up -------------------------------------------------------------------------------

    def _sdo(self, frame: tuple[int, bytes], index: int, subindex: int) -> None:
        self._waiting = (index, subindex)
        self.port.send(*frame)

    def _reset_communication(self) -> None:
        self._waiting = (-1, -1)
        self.port.send(*co.encode_nmt(co.NmtCommand.RESET_COMMUNICATION, self.node))

    def _write_consumer(self) -> None:
        data = co.encode_value(co.DataType.UNSIGNED32, self._consumer)
        self._sdo(
            co.encode_sdo_download_request(self.node, ex.CONSUMER_HEARTBEAT, 1, data),
            ex.CONSUMER_HEARTBEAT,
            1,
        )

    def _write_producer(self) -> None:
        data = co.encode_value(co.DataType.UNSIGNED16, self._producer_ms)
        self._sdo(
            co.encode_sdo_download_request(self.node, ex.PRODUCER_HEARTBEAT, 0, data),
            ex.PRODUCER_HEARTBEAT,
            0,
        )

    def _read_product(self) -> None:
        self._sdo(co.encode_sdo_upload_request(self.node, ex.IDENTITY, 2), ex.IDENTITY, 2)

    def _start_node(self) -> None:
        self.port.send(*co.encode_nmt(co.NmtCommand.START, self.node))

    def start(self, now_ns: int) -> None:
        """Begin the start-up (again): the board's latched errors are cleared by its reset."""
        s = self.state
        s.exo_ready = False
        s.exo_fault = None
        self._step = 0
        self._begin(now_ns)

    def _begin(self, now_ns: int) -> None:
        what, send = self._steps[self._step]
        self.state.exo_startup = f"waiting for {what}"
        self._sent_ns = now_ns
        send()

    def _advance(self, now_ns: int) -> None:
        if self._waiting is not None:
            if now_ns - self._sent_ns >= self._timeout_ns:
                self.state.exo_startup = (
                    f"no answer from node {self.node} within {self._timeout_ns / 1e6:g} ms: "
                    f"{self._steps[self._step][0]}"
                )
                self._step = len(self._steps)
            return
        if self._step + 1 < len(self._steps):
            self._step += 1
            self._begin(now_ns)

    # -- every tick -----------------------------------------------------------------------------

    def read(self, now_ns: int) -> None:
        """Stamp the rig tick in which a new reading arrived (its frames reached the handlers in the
        daemon's receive phase, on this tick or on a base tick since the last rig tick)."""
        s = self.state
        if s.tpdos != self._tpdos_seen:
            self._tpdos_seen = s.tpdos
            s.reading_tick_ns = now_ns

    def write(self, supervised: np.ndarray, now_ns: int) -> None:
        """SYNC, the host's heartbeat at its period, and the brake commands. SYNC goes first (after a
        start-up step, so the NMT start's tick already gets its reading): the TPDO it asks for reports
        the brakes as they were before this tick's command."""
        if self._step < len(self._steps):
            self._advance(now_ns)
        port = self.port
        port.send(self._sync_cob, self._sync_data)
        if self._ticks % self._heartbeat_every == 0:
            port.send(self._heartbeat_cob, self._heartbeat_data)
        self._ticks += 1
        elbow, rotation, elevation = supervised.tolist()
        bits = (elbow > 0.5) | (rotation > 0.5) << 1 | (elevation > 0.5) << 2
        port.send(self._rpdo_cob, self._rpdo[bits])

    def brakes_on(self) -> None:
        """Every brake engaged, now (an e-stop)."""
        self.port.send(self._rpdo_cob, self._rpdo[7])

    def pre_operational(self) -> None:
        """Leave operational: the board engages every brake by itself and stops its PDOs."""
        self._step = len(self._steps)
        self.state.exo_ready = False
        self.port.send(*co.encode_nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL, self.node))

    def counters(self) -> dict[str, Any]:
        return {
            **self.counters_.as_dict(),
            "tpdos": self.state.tpdos,
            "emcys": list(self.emcys),
            "device": dict(self.device),
        }
