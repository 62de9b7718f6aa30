"""The tendons' state snapshot: the ODrive axes' state under the tendons' names, plus the task board's.

The observed signals sit in the signal table's flat array (lengths, velocities and, when the boards
broadcast Get_Iq, currents), so a policy's observation is one `np.take` of indices bound at load time;
`length_m` and `velocity_m_s` are the axes' `position` and `velocity` (the same arrays).
"""

from __future__ import annotations

import numpy as np

from spinal.firmware_host.boards import NEVER
from spinal.firmware_host.boards.odrive import AxesState
from spinal.firmware_host.rig import SignalTable

__all__ = ["NEVER", "TendonState"]


class TendonState(AxesState):
    """Latest decoded value of every tendon signal and when it arrived (clock ns)."""

    def __init__(self, names: tuple[str, ...], signals: SignalTable) -> None:
        n = len(names)
        obs = signals.observed
        current = obs[2 * n : 3 * n] if len(obs) >= 3 * n else np.zeros(n)
        super().__init__(n, position=obs[0:n], velocity=obs[n : 2 * n], current_ma=current)
        self.names = names
        self.length_m = self.position
        self.velocity_m_s = self.velocity
        self.switch_m = float("nan")
