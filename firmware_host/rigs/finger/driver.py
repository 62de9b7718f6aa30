"""The tendon board driver: tendons by name ⇄ ODrive CANSimple axes on one or more CAN buses.

The ODrive axes master (`firmware_host/boards/odrive.py`) decodes feedback into `TendonState` (with the
clock time of arrival, so every signal has an age) and sends the commands, in mA here, as
Set_Input_Torque in Nm. The encoder's zero is the rig's home pose. Positive torque pulls the tendon in,
so tendon length (excursion from home) is −2πr·turns.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from spinal.firmware_host.boards.odrive import Axis, ODriveAxes, back_emf_speed_turns_s
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.firmware_host.rigs.finger.state import TendonState
from spinal.firmware_host.transports.can_transport import CanPort
from spinal.firmware_host.transports.frame_router import FrameRouter


def max_velocity_turns_s(spec: FingerSpec) -> float:
    """The fastest encoder velocity the tendon boards can read (the back-EMF bound, see the master)."""
    return back_emf_speed_turns_s(
        spec.boards["dc_bus_overvoltage_trip_v"], spec.motor["torque_constant_nm_per_a"]
    )


class TendonDriver:
    """The finger's Driver: every tendon axis through one ODrive axes master."""

    arming_steps = ODriveAxes.arming_steps
    disarm_after_write = ODriveAxes.disarm_after_write

    def __init__(
        self, spec: FingerSpec, state: TendonState, ports: Mapping[str, CanPort], router: FrameRouter
    ) -> None:
        self.state = state
        self.axes = ODriveAxes(
            [Axis(t.node_id, t.bus) for t in spec.tendons],
            state,
            ports,
            router,
            turns_to_position=-2.0 * math.pi * spec.motor["spool_radius_m"],
            max_velocity_turns_s=max_velocity_turns_s(spec),
            nm_per_unit=spec.motor["torque_constant_nm_per_a"] / 1000.0,
            initial_command=spec.safety["floor_ma"],
            with_iq=spec.offers_current,
        )

    # -- the Driver interface -------------------------------------------------------------------

    def read(self, now_ns: int) -> None:
        """CAN feedback is routed to the master's handlers by the daemon's receive phase."""

    def write(self, command: np.ndarray, supervised: np.ndarray, now_ns: int) -> None:
        """One Set_Input_Torque per tendon, sent as one batch per bus: the only frames every tick."""
        self.axes.send_torques(command.tolist())

    def arm_step(self, step: int, now_ns: int) -> None:
        """The arming sequence, one message kind per tick: clear → torque mode → floor → closed loop."""
        self.axes.arm_step(step)

    def safe(self, now_ns: int) -> None:
        """The floor torque written every tick is the whole safe state: taut and compliant."""

    def estop(self, now_ns: int) -> None:
        self.axes.estop()

    def disarm(self, now_ns: int) -> None:
        self.axes.disarm()

    def counters(self) -> dict[str, Any]:
        return self.axes.counters()
