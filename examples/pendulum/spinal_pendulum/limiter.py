"""The pendulum's limiter: |torque| under its cap and slew while RUNNING, zero torque otherwise.

The generic supervisor latches SAFE on any cause `check` or `limit` returns: a stale or never-received
encoder, a lost heartbeat, an axis error or the axis out of closed loop, the joint outside its angle
window, a non-finite request.
"""

from __future__ import annotations

import math

import numpy as np

from spinal.firmware_host.envelope import ActionLimits
from spinal.firmware_host.protocols.cansimple import AxisError, AxisState, enum_name
from spinal_pendulum.driver import NEVER, JointState
from spinal_pendulum.spec import PendulumSpec


class JointLimiter:
    """Clamp and slew-limit the torque; watch the encoder, heartbeat, axis and angle window."""

    def __init__(self, spec: PendulumSpec, state: JointState, period_ns: int) -> None:
        s = spec.safety
        self.state = state
        self.rig = spec.rig_limits()
        self.limits = self.rig
        self.max_encoder_age_ns = int((s["encoder_max_age_periods"] + 0.5) * period_ns)
        self.max_heartbeat_age_ns = int(s["heartbeat_timeout_s"] * 1e9)
        self.window = (float(s["angle_min_rad"]), float(s["angle_max_rad"]))
        self._closed = int(AxisState.CLOSED_LOOP_CONTROL)

    def check(self, now_ns: int) -> str | None:
        """The first sensor or plant fault that forbids running."""
        s = self.state
        if now_ns - s.encoder_stamp_ns > self.max_encoder_age_ns:
            if s.encoder_stamp_ns == NEVER:
                return "joint encoder never received"
            age = (now_ns - s.encoder_stamp_ns) / 1e6
            return f"joint encoder stale: {age:.1f} ms old > {self.max_encoder_age_ns / 1e6:.1f} ms"
        if now_ns - s.heartbeat_stamp_ns > self.max_heartbeat_age_ns:
            if s.heartbeat_stamp_ns == NEVER:
                return "joint heartbeat never received"
            return f"joint heartbeat lost: {(now_ns - s.heartbeat_stamp_ns) / 1e6:.0f} ms old"
        if s.axis_error:
            return f"joint axis error {AxisError(s.axis_error)!r}"
        if s.axis_state != self._closed:
            return f"joint axis left closed loop: state {enum_name(AxisState, s.axis_state)}"
        angle = float(s.observed[0])
        lo, hi = self.window
        if not lo <= angle <= hi:
            return f"joint angle {angle:.3f} rad outside [{lo:g}, {hi:g}] rad"
        return None

    def limit(
        self, requested: np.ndarray, command: np.ndarray, supervised: np.ndarray, now_ns: int
    ) -> str | None:
        """The request clamped into [lo, hi] and to the slew from the last tick's command."""
        r = float(requested[0])
        if not math.isfinite(r):
            return f"policy output {r!r} Nm for joint.torque_nm"
        lim = self.limits
        last = float(command[0])
        lo, hi, slew = float(lim.lo[0]), float(lim.hi[0]), float(lim.slew[0])
        x = min(max(r, last - slew, lo), last + slew, hi)
        command[0] = min(max(x, lo), hi)  # the cap holds even where slew and the limits disagree
        return None

    def safe_command(self, command: np.ndarray, supervised: np.ndarray) -> None:
        command.fill(0.0)

    def set_envelope(self, limits: ActionLimits, running: bool) -> None:
        """A policy's limits (within the rig's): the slew keeps a narrower cap from making a jump worse."""
        self.limits = limits

    def start_running(self, now_ns: int) -> None:
        """Nothing per episode: running starts from the zero torque arming left."""
