"""The elbow's state snapshot: views into the rig's signal table plus what only the limiter reads.

Drivers write what the devices said (with the clock time it arrived, so every reading has an age);
the limiter reads it and writes the episode's outcome (settled, and when) for the task metrics.
"""

from __future__ import annotations

import numpy as np

from spinal.firmware_host.rig import SignalTable

NEVER = -(1 << 62)  # the stamp of a reading never received: older than any age limit


class ElbowState:
    """Latest decoded elbow, brake and device state, and the current episode."""

    def __init__(self, signals: SignalTable) -> None:
        obs = signals.observed
        obs.fill(np.nan)  # not known until the board's first TPDO
        self.observed = obs
        self.brake_engaged = obs[3:6]
        # Goniometer (TPDO1): arrival stamp, the rig tick that first saw it (a multi-rig loop drains
        # frames every base tick), how many have come, and the last angle in its 0.1° counts.
        self.angle_stamp_ns = NEVER
        self.reading_tick_ns = NEVER
        self.tpdos = 0
        self.angle_counts = 0
        # Exoskeleton board: heartbeat (NMT state and stamp), a latched EMCY, the start-up's outcome.
        self.exo_state = -1
        self.exo_heartbeat_ns = NEVER
        self.exo_fault: str | None = None
        self.exo_ready = False
        self.exo_startup: str | None = "not started"
        # Stimulator: low level initialised, a latched refusal or error, the start-up's outcome.
        self.stim_ready = False
        self.stim_fault: str | None = None
        self.stim_startup: str | None = "not started"
        self.ack_late: str | None = None
        # The episode (one RUNNING stretch): when it began, and the tick the brake trigger fired.
        self.episode_start_ns = NEVER
        self.settled_ns = NEVER
        self.charge_last_tick = [0.0, 0.0]  # per channel: the last tick's pulse, current × width (nC); 0 none

    @property
    def angle_deg(self) -> float:
        return float(self.observed[0])

    @property
    def velocity_deg_s(self) -> float:
        return float(self.observed[1])
