"""The host side of ODrive axes on CANSimple: what a rig on ODrive boards reuses (the finger's tendons,
a lab's own rig on one axis or many).

Feedback frames (heartbeat, encoder estimates, Iq) are decoded into `AxesState` with the clock time
each arrived, so every signal has an age; torques leave as one Set_Input_Torque batch per bus per tick.
Positions and velocities are stored in the rig's unit, `turns_to_position` × turns (the finger's tendon
length in m is −2πr·turns). An encoder velocity beyond what the board can turn is no measurement: it is
refused (the reading and its stamp keep their last believed values) and kept per axis in
`implausible_velocity` until the next arming, for the rig's limiter to latch SAFE on.

The bound is the back-EMF speed at the board's overvoltage trip level: ODrive's torque constant is
Kt = 8.27 / Kv (Kv in rpm/V), so a motor turning faster than Kv·V = 8.27·V / Kt rpm would drive the bus
above V, which trips the board (DC_BUS_OVER_VOLTAGE) and disarms the axis. An armed axis cannot read
faster than `back_emf_speed_turns_s(V, Kt)`.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from spinal.firmware_host.boards import NEVER
from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.transports.can_transport import CanPort
from spinal.firmware_host.transports.frame_router import FrameRouter, Handler
from spinal.firmware_host.transports.frames import Batch

# ODrive's torque constant from Kv: Kt = 8.27 / Kv (Nm/A, Kv in rpm/V).
KT_TIMES_KV = 8.27


def back_emf_speed_turns_s(overvoltage_trip_v: float, torque_constant_nm_per_a: float) -> float:
    """The fastest an axis turns before its back-EMF reaches the board's overvoltage trip level."""
    return KT_TIMES_KV * overvoltage_trip_v / (60.0 * torque_constant_nm_per_a)


@dataclass(frozen=True)
class Axis:
    """One ODrive axis: its CANSimple node id and the bus it is on."""

    node_id: int
    bus: str


class AxesState:
    """Latest decoded value of every axis signal and when it arrived (clock ns).

    `position`, `velocity` and `current_ma` may be views into the rig's signal table (a policy's
    observation is then one `np.take`); stamps and axis states are Python lists: the loop writes and
    reads them an element at a time, which costs a list a fraction of what it costs a numpy array.
    """

    def __init__(self, n: int, position: np.ndarray, velocity: np.ndarray, current_ma: np.ndarray) -> None:
        self.position = position
        self.velocity = velocity
        self.current_ma = current_ma
        self.encoder_stamp_ns = [NEVER] * n
        self.heartbeat_stamp_ns = [NEVER] * n
        self.iq_stamp_ns = [NEVER] * n
        self.axis_state = [0] * n
        self.axis_error = [0] * n
        # Frozen-encoder watch: identical estimates in a row, and the command's span over them.
        self.same_frames = [0] * n
        self.cmd_lo = [0.0] * n
        self.cmd_hi = [0.0] * n
        # The last encoder velocity refused as beyond the board (turns/s); 0.0: none since arming.
        self.implausible_velocity = [0.0] * n


class ODriveAxes:
    """Decodes feedback and encodes commands for a set of ODrive axes; counts what it drops."""

    arming_steps = 3
    # CAN: a disarm follows the tick's torque frames (a rig driver on this master says so too).
    disarm_after_write = True

    def __init__(
        self,
        axes: Sequence[Axis],
        state: AxesState,
        ports: Mapping[str, CanPort],
        router: FrameRouter,
        *,
        turns_to_position: float,
        max_velocity_turns_s: float,
        nm_per_unit: float,
        initial_command: float,
        with_iq: bool,
    ) -> None:
        """`nm_per_unit` turns the rig's command unit into Nm (the finger's: Kt / 1000 per mA); arming
        writes `initial_command` (the finger's floor) before closing the loop."""
        if not max_velocity_turns_s > 0.0:
            raise ValueError(f"max_velocity_turns_s = {max_velocity_turns_s}: must be positive")
        self.state = state
        self.counters_ = cs.FrameCounters()
        self.refused_velocity = 0
        self.max_velocity_turns_s = float(max_velocity_turns_s)
        self._ports = [ports[a.bus] for a in axes]
        self._nodes = [a.node_id for a in axes]
        self._scale = float(turns_to_position)
        self._nm_per_unit = nm_per_unit
        self._initial = initial_command
        self._last_pos = [math.nan] * len(axes)
        self._last_vel = [math.nan] * len(axes)
        self._last_cmd = [initial_command] * len(axes)
        # One batch of torque frames per bus per tick, and the encoder estimates taken as one batch
        # when the boards send them so (the emulated bench does; real boards send frames one by one).
        self._groups: list[tuple[CanPort, list[int], tuple[int, ...], cs.TorqueBatch]] = []
        for bus in dict.fromkeys(a.bus for a in axes):
            members = [i for i, a in enumerate(axes) if a.bus == bus]
            ids = tuple(cs.arbitration_id(self._nodes[i], cs.Cmd.SET_INPUT_TORQUE) for i in members)
            self._groups.append((ports[bus], members, ids, cs.TorqueBatch(len(members))))
            enc_ids = tuple(cs.arbitration_id(self._nodes[i], cs.Cmd.GET_ENCODER_ESTIMATES) for i in members)
            router.register_batch(bus, enc_ids, self._encoder_batch(members))
        handlers: list[tuple[int, Callable[[int, tuple, int], None]]] = [
            (cs.Cmd.HEARTBEAT, self._on_heartbeat),
            (cs.Cmd.GET_ENCODER_ESTIMATES, self._on_encoder),
        ]
        if with_iq:
            handlers.append((cs.Cmd.GET_IQ, self._on_iq))
        for i, a in enumerate(axes):
            for cmd, fn in handlers:
                router.register(a.bus, cs.arbitration_id(a.node_id, cmd), self._handler(i, fn))

    def _handler(self, index: int, on_values: Callable[[int, tuple, int], None]) -> Handler:
        """A frame handler for one axis's feedback: the fast decoder, the full one to count faults."""
        counters = self.counters_

        def handle(arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
            if is_remote:
                return
            fast = cs.decode_fast(arb_id, data)
            if fast is None:
                counters.record(cs.decode(arb_id, data))
                return
            counters.decoded += 1
            on_values(index, fast[2], now_ns)

        return handle

    def _on_heartbeat(self, i: int, values: tuple, now_ns: int) -> None:
        s = self.state
        s.axis_error[i] = values[0]
        s.axis_state[i] = values[1]
        s.heartbeat_stamp_ns[i] = now_ns

    def _on_encoder(self, i: int, values: tuple, now_ns: int) -> None:
        s = self.state
        pos, vel = values
        vmax = self.max_velocity_turns_s
        if not -vmax <= vel <= vmax:  # beyond the board: refused, kept for the limiter
            s.implausible_velocity[i] = vel
            self.refused_velocity += 1
            return
        s.position[i] = pos * self._scale
        s.velocity[i] = vel * self._scale
        s.encoder_stamp_ns[i] = now_ns
        cmd = self._last_cmd[i]
        if pos == self._last_pos[i] and vel == self._last_vel[i]:  # bit-identical (floats from the wire)
            s.same_frames[i] += 1
            if cmd < s.cmd_lo[i]:
                s.cmd_lo[i] = cmd
            elif cmd > s.cmd_hi[i]:
                s.cmd_hi[i] = cmd
        else:
            s.same_frames[i] = 0
            s.cmd_lo[i] = s.cmd_hi[i] = cmd
            self._last_pos[i] = pos
            self._last_vel[i] = vel

    def _encoder_batch(self, members: list[int]):  # type: ignore[no-untyped-def]
        """A handler for one bus's encoder estimates as one batch: the loop of `_on_encoder` written out,
        a slice at a time where the group's axes are adjacent."""
        unpacker = cs.EncoderBatch(len(members))
        counters = self.counters_
        on_encoder = self._on_encoder
        pairs = list(enumerate(members))
        n = len(members)
        first = members[0]
        # Adjacent axes are one slice of each signal, stored with one struct call (a list assigned to
        # a numpy slice costs twice as much).
        adjacent = members == list(range(first, first + n))
        pack = struct.Struct(f"={n}d").pack_into
        offset = 8 * first
        zeros = [0] * n
        s = self.state
        scale = self._scale
        vmax = self.max_velocity_turns_s
        stamps, same, cmd_lo, cmd_hi = s.encoder_stamp_ns, s.same_frames, s.cmd_lo, s.cmd_hi
        last_pos, last_vel = self._last_pos, self._last_vel

        def frame_by_frame(payload: bytes, now_ns: int) -> None:
            for k, i in pairs:
                chunk = payload[8 * k : 8 * k + 8]
                arb_id = cs.arbitration_id(self._nodes[i], cs.Cmd.GET_ENCODER_ESTIMATES)
                fast = cs.decode_fast(arb_id, chunk)
                if fast is None:
                    counters.record(cs.decode(arb_id, chunk))
                else:
                    counters.decoded += 1
                    on_encoder(i, fast[2], now_ns)

        def handle(payload: bytes, now_ns: int) -> None:
            values = unpacker.unpack(payload)
            if values is None:  # a group that does not decode whole is judged frame by frame
                frame_by_frame(payload, now_ns)
                return
            velocities = values[1::2]
            if max(velocities) > vmax or min(velocities) < -vmax:  # one is refused: frame by frame
                frame_by_frame(payload, now_ns)
                return
            counters.decoded += n
            positions = values[0::2]
            cmds = self._last_cmd
            if adjacent:
                end = first + n
                pack(s.position, offset, *[pos * scale for pos in positions])
                pack(s.velocity, offset, *[vel * scale for vel in velocities])
                stamps[first:end] = [now_ns] * n
                if not any(map(operator.eq, velocities, last_vel[first:end])):
                    # No estimate repeats its predecessor (the velocity alone differs): all start afresh.
                    same[first:end] = zeros
                    cmd_lo[first:end] = cmd_hi[first:end] = cmds[first:end]
                    last_pos[first:end] = positions
                    last_vel[first:end] = velocities
                    return
            for k, i in pairs:
                pos = positions[k]
                vel = velocities[k]
                if not adjacent:
                    s.position[i] = pos * scale
                    s.velocity[i] = vel * scale
                    stamps[i] = now_ns
                cmd = cmds[i]
                if pos == last_pos[i] and vel == last_vel[i]:  # bit-identical, as in _on_encoder
                    same[i] += 1
                    if cmd < cmd_lo[i]:
                        cmd_lo[i] = cmd
                    elif cmd > cmd_hi[i]:
                        cmd_hi[i] = cmd
                else:
                    same[i] = 0
                    cmd_lo[i] = cmd_hi[i] = cmd
                    last_pos[i] = pos
                    last_vel[i] = vel

        return handle

    def _on_iq(self, i: int, values: tuple, now_ns: int) -> None:
        self.state.current_ma[i] = values[1] * 1000.0
        self.state.iq_stamp_ns[i] = now_ns

    def broadcast(self, msg: cs.Message) -> None:
        """One message to every axis, on its own bus."""
        for port, node in zip(self._ports, self._nodes, strict=True):
            arb_id, data = cs.encode(node, msg)
            port.send(arb_id, data)

    # -- what a rig's driver calls --------------------------------------------------------------

    def send_torques(self, commands: list[float]) -> None:
        """One Set_Input_Torque per axis (`commands` in the rig's unit), one batch per bus; ValueError
        for a torque the wire cannot carry."""
        scale = self._nm_per_unit
        self._last_cmd = commands
        for port, members, ids, packer in self._groups:
            port.send_batch(Batch(ids, packer.pack([commands[i] * scale for i in members]), 8))

    def arm_step(self, step: int) -> None:
        """The arming sequence, one message kind per tick: clear → torque mode → initial torque and
        closed loop. Clearing the boards' errors also forgets the velocities refused before it."""
        if step == 0:
            self.state.implausible_velocity[:] = [0.0] * len(self._nodes)
            self.broadcast(cs.ClearErrors())
        elif step == 1:
            self.broadcast(cs.SetControllerMode(cs.ControlMode.TORQUE_CONTROL, cs.InputMode.PASSTHROUGH))
        elif step == 2:
            self.broadcast(cs.SetInputTorque(self._initial * self._nm_per_unit))
            self.broadcast(cs.SetAxisState(cs.AxisState.CLOSED_LOOP_CONTROL))

    def estop(self) -> None:
        self.broadcast(cs.Estop())

    def disarm(self) -> None:
        self.broadcast(cs.SetAxisState(cs.AxisState.IDLE))

    def counters(self) -> dict[str, Any]:
        return {**self.counters_.as_dict(), "refused_velocity": self.refused_velocity}
