"""The FES rig's driver: the stimulator on its serial port and the exoskeleton board on CAN, as one.

Read drains the stimulator's acknowledgements (CAN frames reach the exoskeleton's handlers in the
daemon's receive phase); write sends this tick's pulses, the host heartbeat and the brake commands.
Arming is one step that starts both devices' start-up sequences, which then advance a request a tick.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from spinal.firmware_host.rigs.fes_elbow.exo_driver import ExoDriver
from spinal.firmware_host.rigs.fes_elbow.stim_driver import StimulatorDriver


class FesDriver:
    """Both devices behind the one Driver interface the daemon runs."""

    arming_steps = 1
    # The disarm follows the tick's command: CAN, and the stimulator's USB serial line is full duplex.
    disarm_after_write = True

    def __init__(self, stimulator: StimulatorDriver, exoskeleton: ExoDriver) -> None:
        self.stim = stimulator
        self.exo = exoskeleton

    def read(self, now_ns: int) -> None:
        self.stim.read(now_ns)
        self.exo.read(now_ns)

    def write(self, command: np.ndarray, supervised: np.ndarray, now_ns: int) -> None:
        self.stim.write(command, now_ns)
        self.exo.write(supervised, now_ns)

    def arm_step(self, step: int, now_ns: int) -> None:
        """Start both devices from scratch: the stimulator's general commands and Ll_Init, the board's
        reset, heartbeat configuration, identity check and NMT start."""
        self.stim.start(now_ns)
        self.exo.start(now_ns)

    def safe(self, now_ns: int) -> None:
        """Ll_Stop: the stimulator leaves the low level (the safe command holds every brake)."""
        self.stim.stop(now_ns)

    def estop(self, now_ns: int) -> None:
        self.stim.stop(now_ns)
        self.exo.brakes_on()

    def disarm(self, now_ns: int) -> None:
        """Stimulation off; the board leaves operational, which engages every brake by its own rule."""
        self.stim.stop(now_ns)
        self.exo.pre_operational()

    def counters(self) -> dict[str, Any]:
        stim = self.stim.counters()
        exo = self.exo.counters()
        stim_errors = sum(stim["decode_errors"].values()) + stim["framing"]["errors"]
        return {
            "decoded": stim["decoded"] + exo["decoded"],
            "total_errors": stim_errors + exo["total_errors"],
            "stimulator": stim,
            "exoskeleton": exo,
        }
