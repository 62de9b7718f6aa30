"""The pendulum's task metrics: the widest swing while running, and the encoder's age per tick."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from spinal_pendulum.driver import JointState


class SwingMetrics:
    """The largest |angle| reached while running, in degrees."""

    extras = (("encoder_age_ns", "ns"),)

    def __init__(self, state: JointState) -> None:
        self.state = state
        self.running = False
        self.peak_rad = 0.0

    def start_running(self, now_ns: int) -> None:
        self.running = True

    def record(self, cols: dict[str, np.ndarray], i: int, now_ns: int) -> None:
        cols["encoder_age_ns"][i] = now_ns - self.state.encoder_stamp_ns
        angle = abs(float(self.state.observed[0]))
        if self.running and angle > self.peak_rad and math.isfinite(angle):
            self.peak_rad = angle

    def summary(self) -> dict[str, Any]:
        peak = round(math.degrees(self.peak_rad), 3)
        return {"headline": f"peak swing {peak:.1f} deg", "peak_swing_deg": peak}

    def status(self) -> dict[str, Any]:
        return {
            "peak_swing_deg": round(math.degrees(self.peak_rad), 3),
            "angle_deg": round(math.degrees(float(self.state.observed[0])), 3),
        }
