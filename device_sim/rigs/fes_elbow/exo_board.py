"""The emulated exoskeleton board: a CiA 301 slave with the goniometer and the three brakes.

It boots (boot-up message), runs the NMT state machine, produces its heartbeat (0x1017), watches the host's
(0x1016), serves its object dictionary by SDO, sends TPDO1 (angle, velocity, brake states) while
operational, sampled on every SYNC (its EDS default, transmission type 1; every n-th SYNC for types up to
240) or every event-timer period (types 254, 255), and applies RPDO1 brake commands only while
operational. The brakes are the board's own safety: every brake engages on power-on and reset, on
leaving operational, and when the host's heartbeat stops for longer than the consumer time (that also
sends EMCY 0x8130 and applies 0x1029).
Its object dictionary comes from the shipped EDS (parsed once), so the board cannot drift from the file a
master reads; the constants module is checked against the same file.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from spinal.device_sim.faults import FaultError
from spinal.device_sim.rigs.fes_elbow.exo_od import ObjectStore, Value, load_specs
from spinal.device_sim.rigs.fes_elbow.exo_sdo import SdoServer
from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow import exo_objects as ex

Send = Callable[[int, bytes], None]
Sample = Callable[[], None]

# Plain ints for the per-frame comparisons.
_INITIALISING = int(co.NmtState.INITIALISING)
_PRE_OPERATIONAL = int(co.NmtState.PRE_OPERATIONAL)
_OPERATIONAL = int(co.NmtState.OPERATIONAL)
_STOPPED = int(co.NmtState.STOPPED)
_NMT_TARGET = {
    co.NmtCommand.START: _OPERATIONAL,
    co.NmtCommand.STOP: _STOPPED,
    co.NmtCommand.ENTER_PRE_OPERATIONAL: _PRE_OPERATIONAL,
}
_COB_ID_INVALID_BITS = 0x1FFFF800 | 1 << 29  # 29-bit ids are not supported
_EVENT_DRIVEN = (0xFE, 0xFF)
_MAX_CYCLIC_SYNC = 240  # types 1..240: a TPDO on every n-th SYNC
_SYNC_COB_ID_BITS = co.MAX_STANDARD_ID  # 0x1005: bit 30 (generate) and bit 29 (29-bit) are not supported
_BRAKE_SUBS = (1, 2, 3)
_MS = 1_000_000
CORRUPTIONS = ("short", "garbled")


@dataclass(frozen=True)
class ExoBoardConfig:
    """One board's own settings; its protocol behaviour comes from the EDS."""

    boot_time_s: float = 0.020  # power-on or reset to the boot-up message
    serial_number: int = 1


@dataclass
class ExoFaults:
    """Faults a bench can put on the board; tests set the fields, `apply_fault` takes JSON requests."""

    silent: bool = False  # cut from the bus: sends nothing, hears nothing; its own timers still run
    stuck_goniometer: bool = False  # keeps reporting the last angle (and, differentiating it, 0°/s)
    tpdo_corruption: str | None = None  # "short": 3 of 5 bytes; "garbled": every byte inverted

    def clear(self) -> None:
        self.silent = False
        self.stuck_goniometer = False
        self.tpdo_corruption = None


class EmulatedExoBoard:
    """One exoskeleton board on the bus: decodes what it is sent, answers and broadcasts through `send`."""

    def __init__(
        self, node_id: int, config: ExoBoardConfig, send: Send, sample: Sample | None = None
    ) -> None:
        """`sample` is called on a SYNC just before a synchronous TPDO is built, so that the reading it
        carries is the goniometer at the SYNC's time (an emulator samples its plant into `measure`)."""
        if not 1 <= node_id <= co.MAX_NODE_ID:
            raise ValueError(f"node id {node_id} outside 1..{co.MAX_NODE_ID}")
        if not 0 <= config.serial_number <= 0xFFFFFFFF:
            raise ValueError(f"serial number {config.serial_number} is not a u32")
        self.node_id = node_id
        self.config = config
        self.faults = ExoFaults()
        self.counters = co.FrameCounters()
        self._send_raw = send
        self._sample = sample
        self.store = ObjectStore(load_specs(str(ex.EDS_PATH), node_id))
        self.sdo = SdoServer(node_id, self.store, self._send, self._accept_write)
        self._values = self.store.values
        self._boot_ns = round(config.boot_time_s * 1e9)
        self._sdo_rx = co.Function.SDO_RX | node_id
        self._angle_key = (ex.ELBOW_ANGLE, 0)
        self._velocity_key = (ex.ELBOW_VELOCITY, 0)
        self._state_keys = tuple((ex.BRAKE_STATE, sub) for sub in _BRAKE_SUBS)
        self._command_keys = tuple((ex.BRAKE_COMMAND, sub) for sub in _BRAKE_SUBS)
        self._tpdo_layout, self._tpdo_keys = self._layout(ex.TPDO1_MAPPING)
        self._rpdo_layout, self._rpdo_keys = self._layout(ex.RPDO1_MAPPING)
        self.power_on(0)

    def _layout(self, mapping_index: int) -> tuple[co.PdoLayout, tuple[tuple[int, int], ...]]:
        """A PDO's layout from its (static) mapping object, with each mapped object's EDS type."""
        count = int(self._values[mapping_index, 0])
        entries = []
        for sub in range(1, count + 1):
            value = int(self._values[mapping_index, sub])
            index, subindex = value >> 16, value >> 8 & 0xFF
            entries.append(co.PdoEntry.from_mapping_value(value, self.store.specs[index, subindex].data_type))
        return co.PdoLayout(entries), tuple((e.index, e.subindex) for e in entries)

    # -- power, reset, NMT ----------------------------------------------------------------------------------

    def power_on(self, now_ns: int) -> None:
        """Every object back to its EDS default, then boot: silent for boot_time_s, then boot-up."""
        self.store.reset(communication_only=False)
        self._errors: dict[int, int] = {}
        self._boot(now_ns)

    def _reset(self, now_ns: int, *, communication_only: bool) -> None:
        self._engage_all()
        self.store.reset(communication_only=communication_only)
        self._errors = {}
        self._boot(now_ns)

    def _boot(self, now_ns: int) -> None:
        self._values[ex.IDENTITY, 4] = self.config.serial_number
        self._values[ex.ERROR_REGISTER, 0] = 0
        self.state = _INITIALISING
        self._boot_done_ns = now_ns + self._boot_ns
        self.sdo.reset()
        self._host_seen_ns = 0
        self._consumer_active = False
        self._host_lost = False
        self._next_hb_ns = 0
        self._next_tpdo_ns = 0
        self._syncs = 0
        self._load_communication()
        self._apply_brakes()

    def _load_communication(self) -> None:
        """The hot path's copies of the communication objects (after a reset or an SDO write)."""
        values = self._values
        self._hb_ns = int(values[ex.PRODUCER_HEARTBEAT, 0]) * _MS
        consumer = int(values[ex.CONSUMER_HEARTBEAT, 1])
        host, time_ms = consumer >> 16 & 0xFF, consumer & 0xFFFF
        monitored = 1 <= host <= co.MAX_NODE_ID and time_ms > 0
        self._host_hb_cob = co.Function.HEARTBEAT | host if monitored else -1
        self._host_id = host
        self._consumer_ns = time_ms * _MS
        tpdo = int(values[ex.TPDO1_COMM, ex.PDO_COB_ID_SUB])
        self._tpdo_cob = -1 if tpdo & ex.PDO_NOT_VALID else tpdo & co.MAX_STANDARD_ID
        kind = int(values[ex.TPDO1_COMM, ex.PDO_TRANSMISSION_TYPE_SUB])
        self._tpdo_every = kind if kind <= _MAX_CYCLIC_SYNC else 0  # SYNCs per TPDO; 0: event-driven
        timer = int(values[ex.TPDO1_COMM, ex.PDO_EVENT_TIMER_SUB]) * _MS
        self._tpdo_ns = 0 if self._tpdo_every else timer
        self._sync_cob = int(values[ex.COB_ID_SYNC, 0]) & _SYNC_COB_ID_BITS
        rpdo = int(values[ex.RPDO1_COMM, ex.PDO_COB_ID_SUB])
        self._rpdo_cob = -1 if rpdo & ex.PDO_NOT_VALID else rpdo & co.MAX_STANDARD_ID

    def _set_state(self, new: int, now_ns: int) -> None:
        old = self.state
        if new == old:
            return
        self.state = new
        if old == _OPERATIONAL:
            self._engage_all()
        if new == _OPERATIONAL:
            self._next_tpdo_ns = now_ns  # an event-driven TPDO goes out at once
            self._syncs = 0

    def _on_nmt(self, data: bytes, now_ns: int) -> None:
        msg = co.decode_nmt(data)
        self.counters.record(msg)
        if isinstance(msg, co.DecodeError) or msg.node_id not in (0, self.node_id):
            return
        if msg.command == co.NmtCommand.RESET_NODE:
            self._reset(now_ns, communication_only=False)
        elif msg.command == co.NmtCommand.RESET_COMMUNICATION:
            self._reset(now_ns, communication_only=True)
        else:
            self._set_state(_NMT_TARGET[msg.command], now_ns)  # type: ignore[index]

    # -- what the plant needs -------------------------------------------------------------------------------

    def measure(self, angle_deg: float, velocity_deg_s: float) -> None:
        """Sample the goniometer (quantised to 0.1°) and the board's velocity estimate."""
        if self.faults.stuck_goniometer:
            self._values[self._velocity_key] = 0
            return
        if not math.isfinite(angle_deg + velocity_deg_s):
            return  # a sensor reads a number or nothing; keep the last sample
        self._values[self._angle_key] = ex.angle_raw(angle_deg)
        self._values[self._velocity_key] = ex.velocity_raw(velocity_deg_s)

    def brakes_engaged(self) -> tuple[bool, bool, bool]:
        """(elbow, shoulder rotation, shoulder elevation): which joints the plant must lock."""
        v = self._values
        k = self._state_keys
        return bool(v[k[0]]), bool(v[k[1]]), bool(v[k[2]])

    def _apply_brakes(self) -> None:
        for state, command in zip(self._state_keys, self._command_keys, strict=True):
            self._values[state] = self._values[command]

    def _engage_all(self) -> None:
        for command in self._command_keys:
            self._values[command] = True
        self._apply_brakes()

    # -- errors and EMCY ------------------------------------------------------------------------------------

    def _update_register(self) -> int:
        register = 0
        for bits in self._errors.values():
            register |= bits
        if self._errors:
            register |= co.ErrorRegister.GENERIC
        self._values[ex.ERROR_REGISTER, 0] = register
        return register

    def _emcy(self, code: int, register: int, vendor: bytes = b"") -> None:
        if self.state in (_PRE_OPERATIONAL, _OPERATIONAL):  # CiA 301: no EMCY while stopped
            self._send(*co.encode_emcy(self.node_id, code, register, vendor))

    def _set_error(self, code: int, bits: int, vendor: bytes = b"") -> None:
        """Record an error; its EMCY goes out once, when it appears."""
        new = code not in self._errors
        self._errors[code] = bits
        register = self._update_register()
        if new:
            self._emcy(code, register, vendor)

    def _clear_error(self, code: int) -> None:
        """An error went away: EMCY error reset (0x0000) with the register that is left."""
        if self._errors.pop(code, None) is not None:
            self._emcy(co.EmcyCode.NO_ERROR, self._update_register())

    def raise_emcy(self, code: int, register: int = co.ErrorRegister.GENERIC, vendor: bytes = b"") -> None:
        """A board fault now: EMCY with `code` (sent even if the same code is already active)."""
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"EMCY code {code!r} must be a non-zero u16")
        if not 0 <= register <= 0xFF:
            raise ValueError(f"error register {register!r} is not a u8")
        self._errors[code] = register
        self._emcy(code, self._update_register(), vendor)

    @property
    def error_register(self) -> int:
        return int(self._values[ex.ERROR_REGISTER, 0])

    # -- the wire -------------------------------------------------------------------------------------------

    def _send(self, arb_id: int, data: bytes) -> None:
        if not self.faults.silent:
            self._send_raw(arb_id, data)

    def on_frame(self, arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
        """Handle one frame from the bus (RTR frames are not answered: TPDO1 forbids RTR)."""
        if self.faults.silent or self.state == _INITIALISING or is_remote:
            return
        if arb_id == self._host_hb_cob:
            self._on_host_heartbeat(data, now_ns)
        elif arb_id == self._rpdo_cob:
            if self.state == _OPERATIONAL:
                self._on_rpdo(data)
        elif arb_id == self._sync_cob:
            if self.state == _OPERATIONAL and self._tpdo_every:
                self._on_sync(data)
        elif arb_id == self._sdo_rx:
            if self.state != _STOPPED:
                self.sdo.on_request(data, now_ns)
        elif arb_id == co.Function.NMT:
            self._on_nmt(data, now_ns)

    def _on_host_heartbeat(self, data: bytes, now_ns: int) -> None:
        state = co.decode_heartbeat(data)
        self.counters.record(state)
        if isinstance(state, co.DecodeError):
            return
        self._host_seen_ns = now_ns
        self._consumer_active = True  # CiA 301: monitoring starts with the first heartbeat received
        if self._host_lost:
            self._host_lost = False
            self._clear_error(co.EmcyCode.HEARTBEAT)

    def _on_sync(self, data: bytes | bytearray) -> None:
        """A SYNC while operational: every n-th one samples the goniometer and sends TPDO1."""
        counter = co.decode_sync(data)
        self.counters.record(counter)
        if isinstance(counter, co.DecodeError) or self._tpdo_cob < 0:
            return
        self._syncs += 1
        if self._syncs < self._tpdo_every:
            return
        self._syncs = 0
        if self._sample is not None:
            self._sample()
        self._send_tpdo()

    def _on_rpdo(self, data: bytes | bytearray) -> None:
        layout = self._rpdo_layout
        n = len(data)
        if n < layout.size:  # CiA 301: not processed, EMCY 0x8210
            self.counters.record(co.DecodeError(co.DecodeFault.WRONG_LENGTH, bytes(data)))
            self._set_error(co.EmcyCode.PDO_LENGTH, co.ErrorRegister.COMMUNICATION, bytes((n,)))
            return
        if n > layout.size:  # CiA 301: processed, EMCY 0x8220
            self._set_error(co.EmcyCode.PDO_LENGTH_EXCEEDED, co.ErrorRegister.COMMUNICATION, bytes((n,)))
            data = data[: layout.size]
        else:
            self._clear_error(co.EmcyCode.PDO_LENGTH)
            self._clear_error(co.EmcyCode.PDO_LENGTH_EXCEEDED)
        values = layout.unpack(data)
        self.counters.record(values)
        if isinstance(values, co.DecodeError):
            return
        for key, value in zip(self._rpdo_keys, values, strict=True):
            self._values[key] = value
        self._apply_brakes()

    def tick(self, now_ns: int) -> None:
        """Run the boot, the heartbeat consumer and the cyclic transmissions due by `now_ns`."""
        if self.state == _INITIALISING:
            if now_ns < self._boot_done_ns:
                return
            self._send(*co.encode_heartbeat(self.node_id, _INITIALISING))  # boot-up
            self.state = _PRE_OPERATIONAL
            self._next_hb_ns = now_ns + self._hb_ns
        if self._consumer_active and now_ns - self._host_seen_ns > self._consumer_ns:
            self._on_host_lost(now_ns)
        if self._hb_ns and now_ns >= self._next_hb_ns:
            self._next_hb_ns += self._hb_ns * (1 + (now_ns - self._next_hb_ns) // self._hb_ns)
            self._send(*co.encode_heartbeat(self.node_id, self.state))
        if (
            self.state == _OPERATIONAL
            and self._tpdo_ns
            and self._tpdo_cob >= 0
            and now_ns >= self._next_tpdo_ns
        ):
            self._next_tpdo_ns += self._tpdo_ns * (1 + (now_ns - self._next_tpdo_ns) // self._tpdo_ns)
            self._send_tpdo()

    def next_due_ns(self) -> int:
        """The earliest time `tick` has something to do (boot-up, heartbeat, TPDO, the host's heartbeat
        timing out), so an emulator can sample the plant and run the board at that very time."""
        if self.state == _INITIALISING:
            return self._boot_done_ns
        due = 1 << 62
        if self._consumer_active:
            due = self._host_seen_ns + self._consumer_ns + 1
        if self._hb_ns and self._next_hb_ns < due:
            due = self._next_hb_ns
        if self.state == _OPERATIONAL and self._tpdo_ns and self._tpdo_cob >= 0 and self._next_tpdo_ns < due:
            due = self._next_tpdo_ns
        return due

    def _on_host_lost(self, now_ns: int) -> None:
        self._consumer_active = False
        self._host_lost = True
        self._engage_all()
        self._set_error(co.EmcyCode.HEARTBEAT, co.ErrorRegister.COMMUNICATION, bytes((self._host_id,)))
        behaviour = self._values[ex.ERROR_BEHAVIOR, 1]
        if behaviour == 0 and self.state == _OPERATIONAL:
            self._set_state(_PRE_OPERATIONAL, now_ns)
        elif behaviour == 2:
            self._set_state(_STOPPED, now_ns)

    def _send_tpdo(self) -> None:
        values = self._values
        payload = self._tpdo_layout.pack([values[key] for key in self._tpdo_keys])  # type: ignore[misc]
        corruption = self.faults.tpdo_corruption
        if corruption == "short":
            payload = payload[:3]
        elif corruption == "garbled":
            payload = bytes(b ^ 0xFF for b in payload)
        self._send(self._tpdo_cob, payload)

    # -- SDO writes: the board's own rules on top of the EDS's types and access ------------------------------

    def _accept_write(self, index: int, subindex: int, value: Value, now_ns: int) -> int:
        refusal = self._refuse(index, subindex, value)
        if refusal:
            return refusal
        self._values[index, subindex] = value
        if index == ex.BRAKE_COMMAND:
            self._apply_brakes()
        elif index == ex.PRODUCER_HEARTBEAT:
            self._load_communication()
            self._next_hb_ns = now_ns + self._hb_ns
        elif index == ex.CONSUMER_HEARTBEAT:
            self._load_communication()
            self._consumer_active = False  # watch the (new) producer from its next heartbeat
        elif index in (ex.TPDO1_COMM, ex.RPDO1_COMM, ex.COB_ID_SYNC):
            self._load_communication()
            self._syncs = 0
        return 0

    def _refuse(self, index: int, subindex: int, value: Value) -> int:
        """0 when the board takes the value, else the CiA 301 abort code it answers."""
        if not isinstance(value, int):
            return 0  # the board's own rules are all about integer objects
        number = value
        if index in (ex.TPDO1_COMM, ex.RPDO1_COMM) and subindex == ex.PDO_COB_ID_SUB:
            old = int(self._values[index, subindex])
            both_valid = not (old | number) & ex.PDO_NOT_VALID
            rtr_refused = index == ex.TPDO1_COMM and not number & ex.PDO_RTR_NOT_ALLOWED
            moved = (old ^ number) & co.MAX_STANDARD_ID
            can_id = number & co.MAX_STANDARD_ID
            restricted = not number & ex.PDO_NOT_VALID and co.is_restricted_can_id(can_id)
            if number & _COB_ID_INVALID_BITS or rtr_refused or restricted or (both_valid and moved):
                return co.SdoAbortCode.INVALID_VALUE
        if subindex == ex.PDO_TRANSMISSION_TYPE_SUB and index in (ex.TPDO1_COMM, ex.RPDO1_COMM):
            synchronous = index == ex.TPDO1_COMM and 1 <= number <= _MAX_CYCLIC_SYNC  # RPDO1: on reception
            if not synchronous and number not in _EVENT_DRIVEN:
                return co.SdoAbortCode.INVALID_VALUE
        if index == ex.COB_ID_SYNC and number & ~_SYNC_COB_ID_BITS:
            return co.SdoAbortCode.INVALID_VALUE
        if index == ex.CONSUMER_HEARTBEAT and number >> 24:
            return co.SdoAbortCode.INVALID_VALUE
        if index == ex.ERROR_BEHAVIOR and number > 2:
            return co.SdoAbortCode.INVALID_VALUE
        return 0

    # -- fault requests (`spinal sim serve fes` reads them as JSON lines) ------------------------------------

    def apply_fault(self, request: dict[str, Any]) -> None:
        """Apply one request: {"fault": "silent" | "stuck" | "corrupt" (mode: short or garbled) |
        "emcy" (code, register) | "clear"}."""
        kind = request.get("fault")
        if kind == "silent":
            self.faults.silent = True
        elif kind == "stuck":
            self.faults.stuck_goniometer = True
        elif kind == "corrupt":
            mode = request.get("mode", "short")
            if mode not in CORRUPTIONS:
                raise FaultError(f"corrupt mode must be one of {CORRUPTIONS}, got {mode!r}")
            self.faults.tpdo_corruption = mode
        elif kind == "emcy":
            try:
                code = int(request.get("code", co.EmcyCode.DEVICE_SPECIFIC))
                register = int(request.get("register", co.ErrorRegister.GENERIC))
                self.raise_emcy(code, register)
            except (TypeError, ValueError) as exc:
                raise FaultError(f"bad EMCY request {request!r}: {exc}") from exc
        elif kind == "clear":
            self.faults.clear()
        else:
            raise FaultError(f"unknown exoskeleton fault {kind!r}; use silent, stuck, corrupt, emcy or clear")
