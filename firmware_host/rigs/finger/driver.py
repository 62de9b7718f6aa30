"""The tendon board driver: tendons by name ⇄ ODrive CANSimple axes on one or more CAN buses.

Feedback frames are decoded into `TendonState` (with the clock time of arrival, so every signal has
an age); commands in mA leave as Set_Input_Torque in Nm. The encoder's zero is the rig's home pose.
Positive torque pulls the tendon in, so tendon length (excursion from home) is −2πr·turns.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.firmware_host.rigs.finger.state import TendonState
from spinal.firmware_host.transports.can_transport import CanPort
from spinal.firmware_host.transports.frame_router import FrameRouter, Handler
from spinal.firmware_host.transports.frames import Batch


class TendonDriver:
    """Decodes feedback and encodes commands for every tendon axis; counts what it drops."""

    arming_steps = 3
    # CAN: the disarm follows the tick's torque frames.
    disarm_after_write = True

    def __init__(
        self, spec: FingerSpec, state: TendonState, ports: Mapping[str, CanPort], router: FrameRouter
    ) -> None:
        self.state = state
        self.counters_ = cs.FrameCounters()
        self._ports = [ports[t.bus] for t in spec.tendons]
        self._nodes = [t.node_id for t in spec.tendons]
        self._nm_per_ma = spec.motor["torque_constant_nm_per_a"] / 1000.0
        self._m_per_turn = 2.0 * math.pi * spec.motor["spool_radius_m"]
        self._floor_ma = spec.safety["floor_ma"]
        self._last_pos = [math.nan] * len(self._nodes)
        self._last_vel = [math.nan] * len(self._nodes)
        self._last_cmd = [self._floor_ma] * len(self._nodes)
        # One batch of torque frames per bus per tick, and the encoder estimates taken as one batch
        # when the boards send them so (the emulated bench does; real boards send frames one by one).
        self._groups: list[tuple[CanPort, list[int], tuple[int, ...], cs.TorqueBatch]] = []
        for bus in dict.fromkeys(t.bus for t in spec.tendons):
            members = [i for i, t in enumerate(spec.tendons) if t.bus == bus]
            ids = tuple(cs.arbitration_id(self._nodes[i], cs.Cmd.SET_INPUT_TORQUE) for i in members)
            self._groups.append((ports[bus], members, ids, cs.TorqueBatch(len(members))))
            enc_ids = tuple(cs.arbitration_id(self._nodes[i], cs.Cmd.GET_ENCODER_ESTIMATES) for i in members)
            router.register_batch(bus, enc_ids, self._encoder_batch(members))
        handlers: list[tuple[int, Callable[[int, tuple, int], None]]] = [
            (cs.Cmd.HEARTBEAT, self._on_heartbeat),
            (cs.Cmd.GET_ENCODER_ESTIMATES, self._on_encoder),
        ]
        if spec.offers_current:
            handlers.append((cs.Cmd.GET_IQ, self._on_iq))
        for i, t in enumerate(spec.tendons):
            for cmd, fn in handlers:
                router.register(t.bus, cs.arbitration_id(t.node_id, cmd), self._handler(i, fn))

    def _handler(self, index: int, on_values: Callable[[int, tuple, int], None]) -> Handler:
        """A frame handler for one tendon's feedback: the fast decoder, the full one to count faults."""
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
        s.length_m[i] = -pos * self._m_per_turn
        s.velocity_m_s[i] = -vel * self._m_per_turn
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
        a slice at a time where the group's tendons are adjacent."""
        unpacker = cs.EncoderBatch(len(members))
        counters = self.counters_
        on_encoder = self._on_encoder
        pairs = list(enumerate(members))
        n = len(members)
        first = members[0]
        # Adjacent tendons are one slice of each signal, stored with one struct call (a list assigned to
        # a numpy slice costs twice as much).
        adjacent = members == list(range(first, first + n))
        pack = struct.Struct(f"={n}d").pack_into
        offset = 8 * first
        zeros = [0] * n
        s = self.state
        m_per_turn = self._m_per_turn
        stamps, same, cmd_lo, cmd_hi = s.encoder_stamp_ns, s.same_frames, s.cmd_lo, s.cmd_hi
        last_pos, last_vel = self._last_pos, self._last_vel

        def handle(payload: bytes, now_ns: int) -> None:
            values = unpacker.unpack(payload)
            if values is None:  # a group that does not decode whole is judged frame by frame
                for k, i in pairs:
                    chunk = payload[8 * k : 8 * k + 8]
                    arb_id = cs.arbitration_id(self._nodes[i], cs.Cmd.GET_ENCODER_ESTIMATES)
                    fast = cs.decode_fast(arb_id, chunk)
                    if fast is None:
                        counters.record(cs.decode(arb_id, chunk))
                    else:
                        counters.decoded += 1
                        on_encoder(i, fast[2], now_ns)
                return
            counters.decoded += n
            positions = values[0::2]
            velocities = values[1::2]
            cmds = self._last_cmd
            if adjacent:
                end = first + n
                pack(s.length_m, offset, *[-pos * m_per_turn for pos in positions])
                pack(s.velocity_m_s, offset, *[-vel * m_per_turn for vel in velocities])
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
                    s.length_m[i] = -pos * m_per_turn
                    s.velocity_m_s[i] = -vel * m_per_turn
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

    def _broadcast(self, msg: object) -> None:
        for port, node in zip(self._ports, self._nodes, strict=True):
            arb_id, data = cs.encode(node, msg)
            port.send(arb_id, data)

    # -- the Driver interface -------------------------------------------------------------------

    def read(self, now_ns: int) -> None:
        """CAN feedback is routed to the handlers above by the daemon's receive phase."""

    def write(self, command: np.ndarray, supervised: np.ndarray, now_ns: int) -> None:
        """One Set_Input_Torque per tendon, sent as one batch per bus: the only frames every tick."""
        scale = self._nm_per_ma
        currents = command.tolist()
        self._last_cmd = currents
        for port, members, ids, packer in self._groups:
            port.send_batch(Batch(ids, packer.pack([currents[i] * scale for i in members]), 8))

    def arm_step(self, step: int, now_ns: int) -> None:
        """The arming sequence, one message kind per tick: clear → torque mode → floor → closed loop."""
        if step == 0:
            self._broadcast(cs.ClearErrors())
        elif step == 1:
            self._broadcast(cs.SetControllerMode(cs.ControlMode.TORQUE_CONTROL, cs.InputMode.PASSTHROUGH))
        elif step == 2:
            self._broadcast(cs.SetInputTorque(self._floor_ma * self._nm_per_ma))
            self._broadcast(cs.SetAxisState(cs.AxisState.CLOSED_LOOP_CONTROL))

    def safe(self, now_ns: int) -> None:
        """The floor torque written every tick is the whole safe state: taut and compliant."""

    def estop(self, now_ns: int) -> None:
        self._broadcast(cs.Estop())

    def disarm(self, now_ns: int) -> None:
        self._broadcast(cs.SetAxisState(cs.AxisState.IDLE))

    def counters(self) -> dict[str, Any]:
        return self.counters_.as_dict()
