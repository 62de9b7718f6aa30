"""The soft arm's state snapshot: views into the signal table, and what only the limiter reads.

Each device's answers are tracked by the Dynamixel master (`ReplyState`): the rig tick of its last good
reply, how many Sync Reads in a row it has left unanswered, and the alert bit of its last status packet
(its Hardware Error Status is non-zero). Start-up findings (a missing device, a wrong model) wait here
for the limiter.
"""

from __future__ import annotations

import numpy as np

from spinal.firmware_host.boards import NEVER
from spinal.firmware_host.boards.dynamixel import ReplyState
from spinal.firmware_host.rig import SignalTable
from spinal.firmware_host.rigs.soft_arm.devices import Device


class SoftArmState(ReplyState):
    """Latest decoded values, reply bookkeeping per device, and the driver's start-up outcome."""

    def __init__(self, devices: tuple[Device, ...], signals: SignalTable) -> None:
        super().__init__(len(devices))
        self.devices = devices
        obs = signals.observed
        obs.fill(np.nan)  # nothing read yet (telemetry shows the gap, not a made-up zero)
        self.readings = obs  # every decoded reading, in the signal table's order
        self.angle_deg = obs[0:3]
        self.pressure_bar = obs[3:6]
        self.tip_mm = obs[6:9]
        self.probe = obs[9:11] if len(obs) >= 11 else np.zeros(2)  # force (N), displacement (mm)
        self.angles_seen = False
        # Start-up: None once every device answered as configured; otherwise what is wrong.
        self.startup_problem: str | None = "start-up has not run"
        self.torque_on = False
        self.enabled_tick = NEVER  # the rig tick torque was enabled (replies before it are not fresh)
        self.hold_deg = np.zeros(3)  # where the winches hold in the safe state
