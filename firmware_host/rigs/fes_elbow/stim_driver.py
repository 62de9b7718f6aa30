"""The stimulator driver: ScienceMode 4 on the serial port, one pulse per channel per tick when asked.

Start-up is what host software sends first (Get_Device_Id, Get_Extended_Version, Get_Stim_Status),
then Ll_Init, one request per tick, each sent once the one before it was acknowledged. Once the low level
is up, every tick sends a request: its pulses, or Get_Stim_Status when it has none (which also checks the
device is still in its low level), so a silent stimulator shows on the next tick whether or not the
policy pulses. Every packet's acknowledgement is tracked by its packet number: a refusal, an unsolicited
General_Error, an acknowledgement not in time, or one for a packet that awaits none (a duplicate or a
stray: the device or the link is broken) is left in the rig's state for the limiter to act on.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from spinal.firmware_host.protocols import sciencemode4 as sm
from spinal.firmware_host.rigs.fes_elbow.spec import CHANNELS, FesSpec
from spinal.firmware_host.rigs.fes_elbow.state import ElbowState
from spinal.firmware_host.transports.serial_transport import SerialPort

log = logging.getLogger(__name__)

_CONFIG_ACK = int(sm.Cmd.LL_CHANNEL_CONFIG_ACK)
_STATUS_ACK = int(sm.Cmd.GET_STIM_STATUS_ACK)
_OK = int(sm.Result.SUCCESSFUL)
_LL_INITIALIZED = int(sm.StimStatus.LL_INITIALIZED)
KEEPALIVE = "stimulator status"  # the label of the tick's Get_Stim_Status when it has no pulse
# A request's acknowledgement is its command number + 1.
_ACK_OF: dict[type, int] = {
    sm.GetDeviceId: int(sm.Cmd.GET_DEVICE_ID_ACK),
    sm.GetExtendedVersion: int(sm.Cmd.GET_EXTENDED_VERSION_ACK),
    sm.GetStimStatus: int(sm.Cmd.GET_STIM_STATUS_ACK),
    sm.LlInit: int(sm.Cmd.LL_INIT_ACK),
    sm.LlStop: int(sm.Cmd.LL_STOP_ACK),
}
STARTUP: tuple[tuple[str, sm.Message], ...] = (
    ("Get_Device_Id", sm.GetDeviceId()),
    ("Get_Extended_Version", sm.GetExtendedVersion()),
    ("Get_Stim_Status", sm.GetStimStatus()),
    ("Ll_Init", sm.LlInit()),
)


def _result_name(code: int) -> str:
    try:
        return sm.Result(code).name
    except ValueError:
        return f"result {code}"


def _status_name(code: int) -> str:
    try:
        return sm.StimStatus(code).name
    except ValueError:
        return str(code)


def _command_name(code: int) -> str:
    try:
        return sm.Cmd(code).name
    except ValueError:
        return f"command {code}"


class StimulatorDriver:
    """Encodes channel configs, decodes acknowledgements, and runs the stimulator's start-up."""

    def __init__(self, spec: FesSpec, state: ElbowState, port: SerialPort) -> None:
        self.state = state
        self.port = port
        self.framer = sm.Framer()
        self.decoded = sm.DecodeCounters()
        stim = spec.stimulator
        numbers = spec.channel_numbers
        self._channels = tuple(numbers[ch] for ch in CHANNELS)
        self._labels = tuple(f"{ch} pulse" for ch in CHANNELS)
        self._connector = int(stim["connector"])
        self._gap = int(stim["interphase_gap_us"])
        # Acknowledgements are read once a tick: one is late on the first tick at least the timeout
        # after its packet went out, judged with half a period of tolerance for wake jitter.
        self._timeout_ms = stim["ack_timeout_s"] * 1e3
        period = spec.period_ns
        self._late_ns = math.ceil(round(stim["ack_timeout_s"] * 1e9) / period) * period - period // 2
        self._number = 0
        # packet number -> (the acknowledgement's command, when it was sent, what it was)
        self.pending: dict[int, tuple[int, int, str]] = {}
        # Packets of a session given up (a restart): their acknowledgement may still come, and is dropped.
        self._abandoned: set[int] = set()
        self._keepalive = [sm.encode(sm.GetStimStatus(), n) for n in range(sm.PACKET_NUMBER_MODULO)]
        self._step = len(STARTUP)
        self.pulses = [0, 0]
        self.keepalives = 0
        self.stray_acks = 0
        self.abandoned_acks = 0
        self.write_failures = 0
        self.device: dict[str, Any] = {}

    # -- sending --------------------------------------------------------------------------------

    def _next_number(self) -> int:
        n = self._number
        self._number = (n + 1) & (sm.PACKET_NUMBER_MODULO - 1)
        if self._abandoned:
            self._abandoned.discard(n)
        return n

    def _send(self, msg: sm.Message, what: str, now_ns: int) -> None:
        number = self._next_number()
        self.pending[number] = (_ACK_OF[type(msg)], now_ns, what)
        if not self.port.write(sm.encode(msg, number)):
            self.write_failures += 1

    def start(self, now_ns: int) -> None:
        """Begin the start-up (again): give up what was pending, send its first request."""
        self._abandoned.update(self.pending)
        self.pending.clear()
        self.framer.reset()
        self.state.stim_ready = False
        self.state.stim_fault = None
        self.state.ack_late = None
        self._step = 0
        self.state.stim_startup = f"waiting for {STARTUP[0][0]}"
        self._send(STARTUP[0][1], STARTUP[0][0], now_ns)

    def _advance(self, now_ns: int) -> None:
        """The next start-up request, once the last one was acknowledged."""
        if self._step >= len(STARTUP) or self.pending:
            return
        self._step += 1
        if self._step == len(STARTUP):
            return
        what, msg = STARTUP[self._step]
        self.state.stim_startup = f"waiting for {what}"
        self._send(msg, what, now_ns)

    def write(self, command: np.ndarray, now_ns: int) -> None:
        """A biphasic pulse on each channel whose width is above zero (the limiter quantised both); with
        the low level up and no pulse, Get_Stim_Status, so the device answers every tick."""
        if self._step < len(STARTUP):
            self._advance(now_ns)
        state = self.state
        charge = state.charge_last_tick
        values = command.tolist()
        sent = False
        for i, channel in enumerate(self._channels):
            width = int(values[2 * i + 1])
            charge[i] = 0.0
            if width <= 0:
                continue
            current = values[2 * i]
            number = self._next_number()
            try:
                data = sm.encode_biphasic_config(number, channel, current, width, self._connector, self._gap)
            except ValueError as exc:  # the limiter quantises and caps first: this is a bug, not a pulse
                state.stim_fault = f"pulse not encodable: {exc}"
                continue
            self.pending[number] = (_CONFIG_ACK, now_ns, self._labels[i])
            self.pulses[i] += 1
            charge[i] = current * width
            sent = True
            if not self.port.write(data):
                self.write_failures += 1
        if not sent and state.stim_ready:
            number = self._next_number()
            self.pending[number] = (_STATUS_ACK, now_ns, KEEPALIVE)
            self.keepalives += 1
            if not self.port.write(self._keepalive[number]):
                self.write_failures += 1

    def stop(self, now_ns: int) -> None:
        """Ll_Stop: leave the low level (the device delivers nothing more)."""
        self._step = len(STARTUP)
        self.state.stim_ready = False
        self.state.stim_startup = "stopped"
        self._send(sm.LlStop(), "Ll_Stop", now_ns)

    # -- receiving ------------------------------------------------------------------------------

    def read(self, now_ns: int) -> None:
        """Drain the port, match acknowledgements to their packets, and flag the late ones."""
        data = self.port.read()
        if data:
            for packet in self.framer.feed(data):
                self._on_packet(packet)
        if self.pending and self.state.ack_late is None:
            for number, (_, sent_ns, what) in self.pending.items():
                if now_ns - sent_ns >= self._late_ns:
                    self.state.ack_late = (
                        f"no acknowledgement of {what} (packet {number}) within {self._timeout_ms:g} ms"
                    )
                    break

    def _stray(self, packet: sm.Packet) -> None:
        """An acknowledgement for a packet that awaits none: a protocol fault, unless its packet was given
        up at a restart (a late reply to the session before)."""
        if packet.number in self._abandoned:
            self._abandoned.discard(packet.number)
            self.abandoned_acks += 1
            return
        self.stray_acks += 1
        if self.state.stim_fault is None:
            self.state.stim_fault = (
                f"stimulator sent {_command_name(packet.command)} for packet {packet.number}, which awaits "
                "no such acknowledgement (a duplicate or a stray reply)"
            )

    def _on_packet(self, packet: sm.Packet) -> None:
        if packet.command == _CONFIG_ACK and len(packet.data) >= 3:  # the hot path: no objects built
            self.decoded.decoded += 1
            entry = self.pending.get(packet.number)
            if entry is None or entry[0] != _CONFIG_ACK:
                self._stray(packet)
                return
            del self.pending[packet.number]
            if packet.data[0] != _OK:
                result = _result_name(packet.data[0])
                self.state.stim_fault = f"stimulator refused {entry[2]} (packet {packet.number}): {result}"
            return
        msg = sm.decode(packet)
        self.decoded.record(msg)
        if isinstance(msg, sm.DecodeError):
            return
        if isinstance(msg, sm.GeneralError):
            self.state.stim_fault = f"stimulator General_Error: {_result_name(msg.result)}"
            return
        entry = self.pending.get(packet.number)
        if isinstance(msg, sm.UnknownCommand) and entry is not None:
            del self.pending[packet.number]
            self.state.stim_fault = (
                f"stimulator answered {entry[2]} with Unknown_Command: {_result_name(msg.result)}"
            )
            return
        if entry is None or entry[0] != packet.command:
            self._stray(packet)
            return
        del self.pending[packet.number]
        result = getattr(msg, "result", _OK)
        if result != _OK:
            self.state.stim_fault = f"stimulator refused {entry[2]}: {_result_name(result)}"
            return
        if isinstance(msg, sm.GetDeviceIdAck):
            self.device["device_id"] = msg.device_id
        elif isinstance(msg, sm.GetExtendedVersionAck):
            self.device["firmware"] = ".".join(map(str, msg.firmware))
            self.device["science_mode"] = ".".join(map(str, msg.science_mode))
        elif isinstance(msg, sm.GetStimStatusAck):
            if entry[2] == KEEPALIVE and msg.stim_status != _LL_INITIALIZED and self.state.stim_ready:
                status = _status_name(msg.stim_status)
                self.state.stim_fault = f"stimulator left its low level: status {status}"
            self.device["stim_status"] = msg.stim_status
        elif isinstance(msg, sm.LlInitAck) and self._step == len(STARTUP) - 1:
            self.state.stim_ready = True
            self.state.stim_startup = None

    def counters(self) -> dict[str, Any]:
        return {
            "decoded": self.decoded.decoded,
            "decode_errors": {k.value: v for k, v in self.decoded.errors.items()},
            "framing": self.framer.counters.as_dict(),
            "pulses": dict(zip(CHANNELS, self.pulses, strict=True)),
            "pending_acks": len(self.pending),
            "status_requests": self.keepalives,
            "stray_acks": self.stray_acks,
            "late_acks_of_an_earlier_session": self.abandoned_acks,
            "write_failures": self.write_failures,
            "device": dict(self.device),
        }
