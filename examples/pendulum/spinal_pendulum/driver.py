"""The joint's ODrive axis on CANSimple: heartbeat and encoder in (stamped on arrival), torque out.

The encoder's zero is the hanging pose; one turn of the axis is one turn of the joint (direct drive).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

from spinal.firmware_host.protocols import cansimple as cs
from spinal.firmware_host.transports.frame_router import FrameRouter, Handler
from spinal_pendulum.spec import PendulumSpec

NEVER = -(1 << 62)  # the stamp of a signal never received: older than any age limit
RAD_PER_TURN = 2.0 * math.pi
TORQUE = struct.Struct("<f4x")  # Set_Input_Torque's payload (CANSimple: float32 Nm, 4 bytes padding)


class JointState:
    """The latest decoded joint signals (views of the signal table) and when each arrived."""

    def __init__(self, observed: np.ndarray) -> None:
        self.observed = observed  # [angle_rad, velocity_rad_s]
        self.encoder_stamp_ns = NEVER
        self.heartbeat_stamp_ns = NEVER
        self.axis_state = 0
        self.axis_error = 0


class AxisDriver:
    """Decodes the axis's feedback and encodes its torque; counts what it drops."""

    arming_steps = 3
    disarm_after_write = False

    def __init__(
        self, spec: PendulumSpec, state: JointState, ports: Mapping[str, Any], router: FrameRouter
    ) -> None:
        self.state = state
        self.counters_ = cs.FrameCounters()
        bus = spec.axis["bus"]
        self._node = int(spec.axis["node"])
        self._port = ports[bus]
        self._torque_id = cs.arbitration_id(self._node, cs.Cmd.SET_INPUT_TORQUE)
        router.register(
            bus, cs.arbitration_id(self._node, cs.Cmd.HEARTBEAT), self._handler(self._on_heartbeat)
        )
        router.register(
            bus, cs.arbitration_id(self._node, cs.Cmd.GET_ENCODER_ESTIMATES), self._handler(self._on_encoder)
        )

    def _handler(self, on_values: Any) -> Handler:
        counters = self.counters_

        def handle(arb_id: int, data: bytes | bytearray, is_remote: bool, now_ns: int) -> None:
            if is_remote:
                return
            fast = cs.decode_fast(arb_id, data)
            if fast is None:
                counters.record(cs.decode(arb_id, data))
                return
            counters.decoded += 1
            on_values(fast[2], now_ns)

        return handle

    def _on_heartbeat(self, values: tuple, now_ns: int) -> None:
        self.state.axis_error, self.state.axis_state = values[0], values[1]
        self.state.heartbeat_stamp_ns = now_ns

    def _on_encoder(self, values: tuple, now_ns: int) -> None:
        obs = self.state.observed
        obs[0] = values[0] * RAD_PER_TURN
        obs[1] = values[1] * RAD_PER_TURN
        self.state.encoder_stamp_ns = now_ns

    def _send(self, msg: object) -> None:
        arb_id, data = cs.encode(self._node, msg)
        self._port.send(arb_id, data)

    def read(self, now_ns: int) -> None:
        """CAN feedback is routed to the handlers above by the daemon's receive phase."""

    def write(self, command: np.ndarray, supervised: np.ndarray, now_ns: int) -> None:
        """One Set_Input_Torque (Nm) per rig tick, packed straight (the limiter left it finite, capped)."""
        self._port.send(self._torque_id, TORQUE.pack(command[0]))

    def arm_step(self, step: int, now_ns: int) -> None:
        """Clear errors → torque mode → zero torque and closed loop, one step per rig tick."""
        if step == 0:
            self._send(cs.ClearErrors())
        elif step == 1:
            self._send(cs.SetControllerMode(cs.ControlMode.TORQUE_CONTROL, cs.InputMode.PASSTHROUGH))
        elif step == 2:
            self._send(cs.SetInputTorque(0.0))
            self._send(cs.SetAxisState(cs.AxisState.CLOSED_LOOP_CONTROL))

    def safe(self, now_ns: int) -> None:
        """Zero torque written every tick is the safe state: the pendulum swings down and hangs."""

    def estop(self, now_ns: int) -> None:
        self._send(cs.Estop())

    def disarm(self, now_ns: int) -> None:
        self._send(cs.SetAxisState(cs.AxisState.IDLE))

    def counters(self) -> dict[str, Any]:
        return self.counters_.as_dict()
