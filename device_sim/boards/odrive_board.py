"""An emulated ODrive axis speaking CANSimple, as the daemon sees a real one on the bus.

It keeps ODrive's axis state machine (IDLE ⇄ CLOSED_LOOP_CONTROL), broadcasts its heartbeat and
encoder estimates at the board's own rates, disarms on its watchdog (no setpoint for 50 ms) or on
Estop, and turns the commanded torque into tendon tension for the plant. Faults come from
`BoardFaults`.

A rig steps its boards together every tick: the group functions at the end (`set_torques`,
`measure_all`, `take_encoders`, `tick_due`) are the per-board methods' loops written out once, so a
tick costs no method call per board where nothing happens (each does exactly what the methods do).
"""

from __future__ import annotations

import heapq
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from spinal.device_sim.boards.odrive_faults import BoardFaults
from spinal.firmware_host.protocols import cansimple as cs

Send = Callable[[int, bytes], None]

# Plain ints for the per-tick comparisons (IntEnum attribute lookups and compares cost ~0.5 µs each).
_CLOSED_LOOP = int(cs.AxisState.CLOSED_LOOP_CONTROL)
_TORQUE_CONTROL = int(cs.ControlMode.TORQUE_CONTROL)
_ENCODER = int(cs.Cmd.GET_ENCODER_ESTIMATES)
_HEARTBEAT = int(cs.Cmd.HEARTBEAT)
_SET_INPUT_TORQUE = int(cs.Cmd.SET_INPUT_TORQUE)

_NAN_PAIR = struct.pack("<ff", math.nan, math.nan)
# What the emulated board answers to Get_Version: the firmware whose CANSimple the codec follows
# (0.6.10), on ODrive Pro hardware (4.4, 58 V variant), protocol version 2.
FIRMWARE = cs.Version(2, 4, 4, 58, 0, 6, 10, 0)


@dataclass(frozen=True)
class BoardConfig:
    """A board's motor and firmware settings (ODrive defaults where ODrive documents them)."""

    torque_constant_nm_per_a: float = 0.0276
    spool_radius_m: float = 0.005
    current_limit_a: float = 10.0
    heartbeat_period_s: float = 0.100
    encoder_period_s: float = 0.005
    iq_period_s: float = 0.0  # 0: Get_Iq only on request (ODrive's default), else broadcast
    watchdog_timeout_s: float = 0.050
    reboot_time_s: float = 0.300
    encoder_resolution_m: float = 2.30e-6


class EmulatedODrive:
    """One ODrive axis: decodes what it is sent, answers and broadcasts through `send`."""

    def __init__(self, node_id: int, config: BoardConfig, send: Send) -> None:
        self.node_id = node_id
        self.config = config
        self.faults = BoardFaults()
        self._send = send
        self._m_per_turn = 2.0 * math.pi * config.spool_radius_m
        self._hb_ns = round(config.heartbeat_period_s * 1e9)
        self._enc_ns = round(config.encoder_period_s * 1e9)
        self._iq_ns = round(config.iq_period_s * 1e9)
        self._wd_ns = round(config.watchdog_timeout_s * 1e9)
        self._res = config.encoder_resolution_m
        self._a_per_n = config.spool_radius_m / config.torque_constant_nm_per_a
        self._max_torque_per_a = config.torque_constant_nm_per_a
        self._radius_m = config.spool_radius_m
        self._outbox: list[tuple[int, int, int, bytes]] = []
        self._seq = 0
        self._heartbeat: tuple[tuple[int, int], tuple[int, bytes]] | None = None  # last (state, frame)
        self.counters = cs.FrameCounters()
        self.power_on(0)

    def power_on(self, now_ns: int) -> None:
        self.axis_state: int = cs.AxisState.IDLE
        self.axis_error = 0
        self.disarm_reason = 0
        self.control_mode: int = cs.ControlMode.POSITION_CONTROL
        self.input_mode: int = cs.InputMode.PASSTHROUGH
        self.input_torque_nm = 0.0
        self.current_limit_a = self.config.current_limit_a
        self.last_setpoint_ns = now_ns
        self.booting_until_ns = 0
        self.next_heartbeat_ns = now_ns
        self.next_encoder_ns = now_ns
        self.next_iq_ns = now_ns
        self.pos_turns = 0.0
        self.vel_turns_s = 0.0
        self.iq_measured_a = 0.0
        self._outbox.clear()

    # -- what the plant needs -------------------------------------------------------------------

    def tension_n(self) -> float:
        """Tendon tension commanded by this axis; a tendon can only pull, an idle axis is slack."""
        if self.axis_state != _CLOSED_LOOP or self.control_mode != _TORQUE_CONTROL:
            return 0.0
        max_torque = self._max_torque_per_a * self.current_limit_a
        torque = self.input_torque_nm
        torque = 0.0 if torque < 0.0 else torque  # min(max(torque, 0.0), max_torque) without the calls
        torque = max_torque if max_torque < torque else torque
        return torque / self._radius_m

    def measure(self, travel_m: float, velocity_m_s: float, tension_n: float) -> None:
        """Sample the encoder (tendon travel pulled in, quantised) and the motor current."""
        measure_all((self,), (travel_m,), (velocity_m_s,), (tension_n,))

    # -- the wire -------------------------------------------------------------------------------

    def takes_setpoints(self, now_ns: int) -> bool:
        """Whether a frame sent now would reach the firmware (not ignored, not booting)."""
        return not (self.faults.drop_rx or self.faults.silent or now_ns < self.booting_until_ns)

    def set_input_torque(self, torque_nm: float, now_ns: int) -> None:
        """A decoded Set_Input_Torque (the batch path of the rig: one unpack for every axis)."""
        self.counters.decoded += 1
        self.input_torque_nm = torque_nm
        self.last_setpoint_ns = now_ns

    def plain_encoder_due(self, now_ns: int) -> bool:
        """An encoder broadcast is due and nothing (a fault, boot, a delayed frame) alters it."""
        return (
            now_ns >= self.next_encoder_ns
            and now_ns >= self.booting_until_ns
            and not self._outbox
            and not self.faults.any_active()
        )

    def take_encoder(self, now_ns: int) -> tuple[float, float]:
        """The due encoder estimate, sent by the caller as part of a batch."""
        self.next_encoder_ns += self._enc_ns * (1 + (now_ns - self.next_encoder_ns) // self._enc_ns)
        return self.pos_turns, self.vel_turns_s

    def on_frame(self, arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
        if self.faults.drop_rx or self.faults.silent or now_ns < self.booting_until_ns:
            return
        if is_remote:
            self._answer(arb_id & 0x1F, now_ns)
            return
        if arb_id & 0x1F == _SET_INPUT_TORQUE:  # 200 a second: skip the dataclass decode
            fast = cs.decode_fast(arb_id, data)
            if fast is not None:
                self.counters.decoded += 1
                self.input_torque_nm = fast[2][0]
                self.last_setpoint_ns = now_ns
                return
        result = cs.decode(arb_id, data)
        self.counters.record(result)
        if not isinstance(result, cs.Decoded):
            return
        msg = result.msg
        if isinstance(msg, cs.SetInputTorque):
            self.input_torque_nm = msg.input_torque
            self.last_setpoint_ns = now_ns
        elif isinstance(msg, cs.SetAxisState):
            self._request_state(msg.requested_state, now_ns)
        elif isinstance(msg, cs.SetControllerMode):
            self.control_mode = msg.control_mode
            self.input_mode = msg.input_mode
        elif isinstance(msg, cs.Estop):
            self._disarm(cs.AxisError.ESTOP_REQUESTED)
        elif isinstance(msg, cs.ClearErrors):
            self.axis_error = 0
            self.disarm_reason = 0
        elif isinstance(msg, cs.SetLimits):
            self.current_limit_a = msg.current_limit
        elif isinstance(msg, cs.Reboot):
            self.reboot(now_ns)

    def _request_state(self, requested: int, now_ns: int) -> None:
        if requested == cs.AxisState.IDLE:
            self.axis_state = cs.AxisState.IDLE
        elif requested == cs.AxisState.CLOSED_LOOP_CONTROL and self.axis_error == 0:
            self.axis_state = cs.AxisState.CLOSED_LOOP_CONTROL
            self.last_setpoint_ns = now_ns

    def _disarm(self, error: int) -> None:
        self.axis_error |= int(error)
        self.disarm_reason = int(error)
        self.axis_state = cs.AxisState.IDLE

    def _emit_iq(self, now_ns: int) -> None:
        setpoint = self.input_torque_nm / self.config.torque_constant_nm_per_a
        self._emit(cs.Cmd.GET_IQ, cs.Iq(setpoint, self.iq_measured_a), now_ns)

    def _answer(self, cmd: int, now_ns: int) -> None:
        if cmd == cs.Cmd.GET_IQ:
            self._emit_iq(now_ns)
        elif cmd == cs.Cmd.GET_ERROR:
            self._emit(cs.Cmd.GET_ERROR, cs.GetError(self.axis_error, self.disarm_reason), now_ns)
        elif cmd == cs.Cmd.GET_ENCODER_ESTIMATES:
            self._emit_encoder(now_ns)
        elif cmd == cs.GET_VERSION:
            arb_id, data = cs.encode_version(self.node_id, FIRMWARE)
            self._queue(cmd, arb_id, data, now_ns)

    def raise_error(self, error: int = cs.AxisError.DRV_FAULT) -> None:
        """A board fault, as a real ODrive reports it: disarm, error bits in the next heartbeat."""
        self._disarm(error)

    def reboot(self, now_ns: int) -> None:
        """Silent while it boots, then back in IDLE with a fresh encoder origin."""
        self.power_on(now_ns)
        self.booting_until_ns = now_ns + round(self.config.reboot_time_s * 1e9)
        self.next_heartbeat_ns = self.booting_until_ns
        self.next_encoder_ns = self.booting_until_ns
        self.next_iq_ns = self.booting_until_ns

    def tick(self, now_ns: int) -> None:
        """Run the watchdog and the cyclic broadcasts due by `now_ns` (`tick_due` knows each condition
        under which this does anything: keep the two in step)."""
        if now_ns < self.booting_until_ns:
            return
        if self.axis_state == _CLOSED_LOOP and now_ns - self.last_setpoint_ns > self._wd_ns:
            self._disarm(cs.AxisError.WATCHDOG_TIMER_EXPIRED)
        if now_ns >= self.next_encoder_ns:
            self.next_encoder_ns += self._enc_ns * (1 + (now_ns - self.next_encoder_ns) // self._enc_ns)
            self._emit_encoder(now_ns)
        if self._iq_ns and now_ns >= self.next_iq_ns:
            self.next_iq_ns += self._iq_ns * (1 + (now_ns - self.next_iq_ns) // self._iq_ns)
            self._emit_iq(now_ns)
        if now_ns >= self.next_heartbeat_ns:
            self.next_heartbeat_ns += self._hb_ns * (1 + (now_ns - self.next_heartbeat_ns) // self._hb_ns)
            state = (self.axis_error, self.axis_state)
            last = self._heartbeat
            if last is None or last[0] != state:  # the frame is a function of the state: encode on a change
                last = self._heartbeat = (state, cs.encode_heartbeat(self.node_id, state[0], int(state[1])))
            arb_id, data = last[1]
            self._queue(_HEARTBEAT, arb_id, data, now_ns)
        if self._outbox:
            self.flush(now_ns)

    def _emit_encoder(self, now_ns: int) -> None:
        arb_id, data = cs.encode_encoder_estimates(self.node_id, self.pos_turns, self.vel_turns_s)
        self._queue(_ENCODER, arb_id, data, now_ns)

    def _emit(self, cmd: int, msg: object, now_ns: int) -> None:
        arb_id, data = cs.encode(self.node_id, msg)
        self._queue(cmd, arb_id, data, now_ns)

    def _queue(self, cmd: int, arb_id: int, data: bytes, now_ns: int) -> None:
        f = self.faults
        if not self._outbox and not f.any_active():
            self._send(arb_id, data)
            return
        if f.silent or cmd in f.drop_tx:
            return
        mode = f.corrupt_tx.get(cmd)
        if mode == "length":
            data = data[:3]  # shorter than any multi-field payload's meaningful bytes
        elif mode == "nan":
            data = _NAN_PAIR + data[8:]
        if f.delay_tx_s <= 0.0 and not self._outbox:
            self._send(arb_id, data)
            return
        self._seq += 1
        due = now_ns + round(f.delay_tx_s * 1e9)
        heapq.heappush(self._outbox, (due, self._seq, arb_id, data))

    def flush(self, now_ns: int) -> None:
        """Send delayed frames whose time has come, in order."""
        while self._outbox and self._outbox[0][0] <= now_ns:
            _, _, arb_id, data = heapq.heappop(self._outbox)
            self._send(arb_id, data)


# -- a tick's work for a group of boards ------------------------------------------------------------


def set_torques(boards: Sequence[EmulatedODrive], torques_nm: Sequence[float], now_ns: int) -> None:
    """`set_input_torque` on each board that `takes_setpoints` (a batch of Set_Input_Torque)."""
    for b, torque in zip(boards, torques_nm, strict=True):
        f = b.faults
        if f.drop_rx or f.silent or now_ns < b.booting_until_ns:
            continue
        b.counters.decoded += 1
        b.input_torque_nm = torque
        b.last_setpoint_ns = now_ns


def measure_all(
    boards: Sequence[EmulatedODrive],
    travel_m: Sequence[float],
    velocity_m_s: Sequence[float],
    tension_n: Sequence[float],
) -> None:
    """`measure` on each board: encoder and current sampled, unless its sensor is frozen."""
    for b, travel, velocity, tension in zip(boards, travel_m, velocity_m_s, tension_n, strict=True):
        if b.faults.freeze_sensor:
            continue
        res = b._res
        b.pos_turns = round(travel / res) * res / b._m_per_turn
        b.vel_turns_s = velocity / b._m_per_turn
        b.iq_measured_a = tension * b._a_per_n


def take_encoders(boards: Sequence[EmulatedODrive], now_ns: int) -> list[float] | None:
    """pos0, vel0, pos1, … taken from every board (`take_encoder`) when each has a plain encoder
    broadcast due (`plain_encoder_due`); None, taking nothing, when one has not."""
    for b in boards:
        if now_ns < b.next_encoder_ns or now_ns < b.booting_until_ns or b._outbox or b.faults.any_active():
            return None
    values: list[float] = []
    for b in boards:
        period = b._enc_ns
        b.next_encoder_ns += period * (1 + (now_ns - b.next_encoder_ns) // period)
        values.append(b.pos_turns)
        values.append(b.vel_turns_s)
    return values


def tick_due(boards: Sequence[EmulatedODrive], now_ns: int) -> None:
    """`tick` on each board with anything to do by `now_ns` (a broadcast due, delayed frames, its
    watchdog expiring); on any other board `tick` would do nothing."""
    for b in boards:
        if (
            now_ns >= b.next_encoder_ns
            or now_ns >= b.next_heartbeat_ns
            or b._outbox
            or (b._iq_ns and now_ns >= b.next_iq_ns)
            or (b.axis_state == _CLOSED_LOOP and now_ns - b.last_setpoint_ns > b._wd_ns)
        ):
            b.tick(now_ns)
