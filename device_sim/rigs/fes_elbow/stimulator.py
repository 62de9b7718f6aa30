"""An emulated ScienceMode 4 stimulator (Hasomed P24 class), as a host sees one behind its USB port.

A pure byte processor: `receive` takes what the host wrote, `write` gets the device's replies, and
`on_pulse` gets each pulse the device delivers. It answers the general commands, requires Ll_Init
before Ll_Channel_Config, refuses what the device would refuse with the owner's result codes and
carries on with the session. Faults (no acknowledgement, garbled or doubled replies, refused pulses,
silence) are set on `faults` or with the methods below.

Where Hasomed's documents leave the device's answer open, the choices made here are named in the
docstrings ("emulator choice").
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass, field

from spinal.firmware_host.protocols import sciencemode4 as sm

# Owner's P24 sheet: 0–130 mA at 1 kΩ in 0.5 mA steps; the library's validity check stops at ±130 mA.
P24_MAX_CURRENT_MA = 130.0
# Owner's Smpt_point: "Every value < 10 = 10 µs".
MIN_EFFECTIVE_DURATION_US = 10


@dataclass(frozen=True)
class StimulatorConfig:
    """What this device accepts and how it introduces itself."""

    max_current_ma: float = P24_MAX_CURRENT_MA
    channels: frozenset[int] = frozenset({0, 1, 2, 3})
    connectors: frozenset[int] = frozenset({0, 1})
    max_points: int = sm.MAX_POINTS
    max_point_duration_us: int = sm.MAX_POINT_DURATION_US
    ack_latency_ns: int = 0
    device_id: str = "EMUP240001"
    firmware: tuple[int, int, int] = (1, 0, 0)
    science_mode: tuple[int, int, int] = (4, 0, 0)
    firmware_hash: int = 0
    hash_type: int = 0
    hash_valid: int = 0


@dataclass(frozen=True, slots=True)
class StimPulse:
    """One delivered pulse: leading-phase current (mA) and width (µs), when (ns), where."""

    channel: int
    current_ma: float
    width_us: int
    t_ns: int
    connector: int = 0
    points: tuple[sm.Point, ...] = ()


@dataclass
class StimulatorFaults:
    """Active faults: replies dropped (all, or the next N), the next N replies garbled or sent twice,
    the next N pulses refused (with `refuse_result`, as for a detached electrode), or silence."""

    no_ack: bool = False
    drop_next: int = 0
    garble_next: int = 0
    duplicate_next: int = 0
    refuse_next: int = 0
    refuse_result: int = int(sm.Result.ELECTRODE_ERROR)
    silent: bool = False

    def any_active(self) -> bool:
        return (
            self.no_ack
            or self.drop_next > 0
            or self.garble_next > 0
            or self.duplicate_next > 0
            or self.silent
        )

    def clear(self) -> None:
        self.no_ack = False
        self.drop_next = 0
        self.garble_next = 0
        self.duplicate_next = 0
        self.refuse_next = 0
        self.silent = False


@dataclass
class StimulatorCounters:
    """What the device did, for tests and for the emulator's status line."""

    packets: int = 0
    replies_sent: int = 0
    replies_dropped: int = 0
    replies_garbled: int = 0
    replies_duplicated: int = 0
    pulses: int = 0
    refused: dict[int, int] = field(default_factory=dict)  # result code -> count
    unknown_commands: int = 0
    transfer_errors: int = 0
    bytes_ignored: int = 0

    def refuse(self, result: int) -> None:
        self.refused[result] = self.refused.get(result, 0) + 1


_OK = int(sm.Result.SUCCESSFUL)
_PARAMETER_ERROR = int(sm.Result.PARAMETER_ERROR)
_NOT_INITIALIZED = int(sm.Result.NOT_INITIALIZED_ERROR)
_TRANSFER_ERROR = int(sm.Result.TRANSFER_ERROR)
_INVALID_CMD = int(sm.Result.INVALID_CMD_ERROR)
_CONFIG = int(sm.Cmd.LL_CHANNEL_CONFIG)
_GARBLE_MASK = 0x20


class EmulatedStimulator:
    """One P24-class stimulator: its low-level state machine, its replies and its pulses."""

    def __init__(
        self,
        write: Callable[[bytes], None],
        on_pulse: Callable[[StimPulse], None],
        config: StimulatorConfig | None = None,
    ) -> None:
        self._write = write
        self._on_pulse = on_pulse
        self.config = config or StimulatorConfig()
        self.faults = StimulatorFaults()
        self.counters = StimulatorCounters()
        self._framer = sm.Framer()
        self._outbox: list[tuple[int, int, bytes]] = []
        self._seq = 0
        self.ll_initialized = False
        self.high_voltage = int(sm.HighVoltage.OFF)

    # -- faults ---------------------------------------------------------------------------------

    def drop_acks(self, n: int | None = None) -> None:
        """Send no replies: the next `n`, or all of them until `clear_faults` when n is None."""
        if n is None:
            self.faults.no_ack = True
        else:
            self.faults.drop_next = n

    def garble_replies(self, n: int) -> None:
        """Corrupt one byte of each of the next `n` replies (the host's CRC check must catch it)."""
        self.faults.garble_next = n

    def duplicate_replies(self, n: int) -> None:
        """Send each of the next `n` replies twice (a device or link that repeats itself)."""
        self.faults.duplicate_next = n

    def refuse_pulses(self, n: int, result: int = int(sm.Result.ELECTRODE_ERROR)) -> None:
        """Refuse the next `n` executed channel configs with `result` and deliver none of them (the device
        found an electrode off, say); the session goes on."""
        if not 0 < result <= 0xFF:
            raise ValueError(f"result {result!r} must be a non-zero u8 (0 is success)")
        self.faults.refuse_next = n
        self.faults.refuse_result = result

    def set_silent(self, silent: bool = True) -> None:
        """A device that hears nothing and says nothing (unplugged, hung), and stimulates nothing."""
        self.faults.silent = silent

    def reboot(self) -> None:
        """The device restarts by itself (a brown-out, its watchdog): out of its low level, high voltage
        off, as after power-on; the host is not told, it must notice."""
        self.ll_initialized = False
        self.high_voltage = int(sm.HighVoltage.OFF)

    def clear_faults(self) -> None:
        self.faults.clear()

    @property
    def framing(self) -> sm.FramerCounters:
        """The device side's framing counters (bad CRC, bad length, ... in what the host sent)."""
        return self._framer.counters

    # -- the wire -------------------------------------------------------------------------------

    def receive(self, data: bytes, now_ns: int) -> None:
        """Bytes the host wrote, arriving at `now_ns`; replies go out through `write`."""
        if self.faults.silent:
            self.counters.bytes_ignored += len(data)
            return
        self.poll(now_ns)
        errors_before = self._framer.counters.errors
        packets = self._framer.feed(data)
        # Emulator choice: a frame the device cannot trust is answered, unsolicited, with
        # General_Error / Transfer_Error ("checksum or length mismatch"), packet number 0.
        for _ in range(self._framer.counters.errors - errors_before):
            self.counters.transfer_errors += 1
            self._reply(sm.GeneralError(_TRANSFER_ERROR), 0, now_ns)
        for packet in packets:
            self.counters.packets += 1
            self._handle(packet, now_ns)

    def poll(self, now_ns: int) -> None:
        """Send replies whose acknowledgement latency has passed."""
        while self._outbox and self._outbox[0][0] <= now_ns:
            self._send(heapq.heappop(self._outbox)[2])

    def _handle(self, packet: sm.Packet, now_ns: int) -> None:
        msg = sm.decode(packet)
        number = packet.number
        match msg:
            case sm.LlChannelConfig():
                self._channel_config(msg, number, now_ns)
            case sm.DecodeError(reason=sm.DecodeFault.WRONG_LENGTH, command=command):
                self._wrong_length(command, packet, now_ns)
            case sm.GetStimStatus():
                status = sm.StimStatus.LL_INITIALIZED if self.ll_initialized else sm.StimStatus.UNINITIALIZED
                self._reply(sm.GetStimStatusAck(_OK, int(status), self.high_voltage), number, now_ns)
            case sm.GetDeviceId():
                self._reply(sm.GetDeviceIdAck(_OK, self.config.device_id), number, now_ns)
            case sm.GetExtendedVersion():
                c = self.config
                ack = sm.GetExtendedVersionAck(
                    _OK, c.firmware, c.science_mode, c.firmware_hash, c.hash_type, c.hash_valid
                )
                self._reply(ack, number, now_ns)
            case sm.LlInit():
                self._ll_init(msg, number, now_ns)
            case sm.LlStop():
                # Emulator choice: stopping is idempotent, so Ll_Stop succeeds in any state.
                self.ll_initialized = False
                self.high_voltage = int(sm.HighVoltage.OFF)
                self._reply(sm.LlStopAck(_OK), number, now_ns)
            case sm.Reset():
                self._reply(sm.ResetAck(_OK), number, now_ns)
                self.ll_initialized = False
                self.high_voltage = int(sm.HighVoltage.OFF)
            case _:
                # Acks sent to the device, and levels this emulator does not model (mid level,
                # battery, ...): Unknown_Command with Invalid_Cmd_Error ("cannot process command").
                self.counters.unknown_commands += 1
                self._reply(sm.UnknownCommand(_INVALID_CMD), number, now_ns)

    def _ll_init(self, msg: sm.LlInit, number: int, now_ns: int) -> None:
        # The owner's validity check refuses a high-voltage level above 150 V; this emulator samples
        # nothing, so it refuses a measurement request too (emulator choice).
        if msg.high_voltage > sm.HighVoltage.V150 or msg.measurement != sm.Measurement.NONE:
            self.counters.refuse(_PARAMETER_ERROR)
            self._reply(sm.LlInitAck(_PARAMETER_ERROR), number, now_ns)
            return
        self.ll_initialized = True
        # Emulator choice: the default level is reported as the P24's 150 V.
        level = msg.high_voltage
        self.high_voltage = int(sm.HighVoltage.V150 if level == sm.HighVoltage.DEFAULT else level)
        self._reply(sm.LlInitAck(_OK), number, now_ns)

    def _wrong_length(self, command: int, packet: sm.Packet, now_ns: int) -> None:
        """A known command whose data is missing or malformed: Parameter_Error in its own ack."""
        if command in (_CONFIG, sm.Cmd.LL_INIT):
            self.counters.refuse(_PARAMETER_ERROR)
        if command == _CONFIG:
            head = packet.data[0] if packet.data else 0
            ack: sm.Message = sm.LlChannelConfigAck(_PARAMETER_ERROR, (head >> 5) & 0x3, (head >> 4) & 0x1)
        elif command == sm.Cmd.LL_INIT:
            ack = sm.LlInitAck(_PARAMETER_ERROR)
        else:
            self.counters.unknown_commands += 1
            ack = sm.UnknownCommand(_INVALID_CMD)
        self._reply(ack, packet.number, now_ns)

    def _channel_config(self, msg: sm.LlChannelConfig, number: int, now_ns: int) -> None:
        result = self._check_config(msg)
        if result == _OK and msg.execute and self.faults.refuse_next > 0:
            self.faults.refuse_next -= 1
            result = self.faults.refuse_result
        if result != _OK:
            self.counters.refuse(result)
        elif msg.execute:
            current, width = sm.pulse_current_width(msg.points)
            self.counters.pulses += 1
            self._on_pulse(
                StimPulse(
                    msg.channel,
                    current,
                    max(width, MIN_EFFECTIVE_DURATION_US),
                    now_ns,
                    msg.connector,
                    msg.points,
                )
            )
        self._reply_bytes(sm.encode_channel_config_ack(number, result, msg.channel, msg.connector), now_ns)

    def _check_config(self, msg: sm.LlChannelConfig) -> int:
        if not self.ll_initialized:
            return _NOT_INITIALIZED
        c = self.config
        if msg.channel not in c.channels or msg.connector not in c.connectors:
            return _PARAMETER_ERROR
        if len(msg.points) > c.max_points:
            return _PARAMETER_ERROR
        for p in msg.points:
            if (
                abs(p.current_ma) > c.max_current_ma
                or p.duration_us > c.max_point_duration_us
                or p.interpolation > sm.Interpolation.LINEAR
            ):
                return _PARAMETER_ERROR
        return _OK

    def _reply(self, msg: sm.Message, number: int, now_ns: int) -> None:
        self._reply_bytes(sm.encode(msg, number), now_ns)

    def _reply_bytes(self, data: bytes, now_ns: int) -> None:
        latency = self.config.ack_latency_ns
        if latency <= 0 and not self._outbox:
            self._send(data)
            return
        self._seq += 1
        heapq.heappush(self._outbox, (now_ns + latency, self._seq, data))

    def _send(self, data: bytes) -> None:
        f = self.faults
        if f.any_active():
            if f.silent:
                self.counters.replies_dropped += 1
                return
            if f.no_ack or f.drop_next > 0:
                f.drop_next = max(0, f.drop_next - 1)
                self.counters.replies_dropped += 1
                return
            if f.garble_next > 0:
                f.garble_next -= 1
                self.counters.replies_garbled += 1
                i = sm.HEADER_SIZE + (len(data) - sm.HEADER_SIZE - 1) // 2
                data = data[:i] + bytes((data[i] ^ _GARBLE_MASK,)) + data[i + 1 :]
            elif f.duplicate_next > 0:
                f.duplicate_next -= 1
                self.counters.replies_duplicated += 1
                self._write(data)
        self.counters.replies_sent += 1
        self._write(data)
