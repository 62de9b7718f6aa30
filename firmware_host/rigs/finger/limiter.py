"""The finger's limiter: what may reach the tendons while RUNNING, and the floor torque otherwise.

While running, each tendon's current is clamped to its [min, max] and to its slew per tick; the
generic supervisor latches SAFE on any cause `check` or `limit` returns: a stale encoder, a lost
heartbeat or Iq, an encoder velocity beyond what the boards can turn, an axis error or an axis out of
closed loop, a tendon outside its excursion window, a frozen encoder, a non-finite request. SAFE,
arming and shutdown hold the rig's own floor.

The per-tick work runs on Python floats and lists: a numpy call on six values costs more than the
arithmetic, and a reduction several times that. Each fast path computes exactly what its numpy
formula (kept for the rare cases) does, bit for bit.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from spinal.firmware_host.envelope import ActionLimits
from spinal.firmware_host.protocols.cansimple import AxisError, AxisState, enum_name
from spinal.firmware_host.rigs.finger.driver import max_velocity_turns_s
from spinal.firmware_host.rigs.finger.spec import FingerSpec
from spinal.firmware_host.rigs.finger.state import NEVER, TendonState


def _toward(value: np.ndarray, target: np.ndarray, step: np.ndarray) -> None:
    """`value` moved at most `step` toward `target`, in place."""
    np.minimum(np.maximum(target, value - step), value + step, out=value)


class TendonLimiter:
    """Clamp, slew-limit and watch the tendons; fail to the floor torque, never to zero."""

    def __init__(self, spec: FingerSpec, state: TendonState, period_ns: int) -> None:
        s = spec.safety
        self.sensors = state
        self.rig = spec.rig_limits()
        self.floor = float(s["floor_ma"])
        n = len(state.names)
        # Frames are stamped with the tick's wake time, so an age is a whole number of periods give or
        # take the wake jitter: half a period of tolerance keeps the jitter from deciding whether one
        # late frame is "older than 2 periods". In lockstep (no jitter) it changes nothing.
        self.max_encoder_age_ns = int((s["encoder_max_age_periods"] + 0.5) * period_ns)
        self.max_heartbeat_age_ns = int(s["heartbeat_timeout_s"] * 1e9)
        self.max_velocity_turns_s = max_velocity_turns_s(spec)
        iq_hz = spec.boards["iq_hz"]
        self.max_iq_age_ns = int((2.5 / iq_hz) * 1e9) if iq_hz > 0 else 0
        self.frozen_frames = int(s["frozen_encoder_frames"])
        self.frozen_change = float(s["frozen_encoder_min_change_ma"])
        self._closed = int(AxisState.CLOSED_LOOP_CONTROL)
        self._window = (float(s["excursion_min_m"]), float(s["excursion_max_m"]))
        self._n = n
        # No sum of n values below this in magnitude overflows, in any order of summation.
        self._no_overflow = sys.float_info.max / (2 * n)
        self.target = self.rig
        self.lo = self.rig.lo.copy()
        self.hi = self.rig.hi.copy()
        self.slew = self.rig.slew.copy()
        self._walking = False
        self._sync()

    def _sync(self) -> None:
        """The limits as lists, for the per-tick clamp (after every change to lo, hi or slew)."""
        self._lo, self._hi, self._slew = self.lo.tolist(), self.hi.tolist(), self.slew.tolist()

    # -- limits ---------------------------------------------------------------------------------

    def set_envelope(self, limits: ActionLimits, running: bool) -> None:
        """A new policy's limits (already checked to lie within the rig's). While RUNNING they are
        walked to at the slew rate, so a swap never makes the output jump; otherwise they apply at once."""
        self.target = limits
        if running:
            np.minimum(self.slew, limits.slew, out=self.slew)
            self._walking = True
            self._sync()
        else:
            self._settle()

    def _settle(self) -> None:
        self.lo[:] = self.target.lo
        self.hi[:] = self.target.hi
        self.slew[:] = self.target.slew
        self._walking = False
        self._sync()

    def start_running(self, now_ns: int) -> None:
        """Running starts from the floor: a raised running minimum is walked to, never jumped to."""
        self.lo[:] = self.rig.lo
        self.hi[:] = self.target.hi
        self.slew[:] = self.target.slew
        self._walking = bool((self.target.lo != self.rig.lo).any())
        self._sync()

    def _walk(self) -> None:
        t = self.target
        _toward(self.lo, t.lo, self.slew)
        _toward(self.hi, t.hi, self.slew)
        if (self.lo == t.lo).all() and (self.hi == t.hi).all():
            self.slew[:] = t.slew
            self._walking = False
        self._sync()

    # -- the Limiter interface ------------------------------------------------------------------

    def check(self, now_ns: int) -> str | None:
        """The first sensor fault that forbids running, as a cause a person reads.

        One combined test on the happy path; the rules are worked through one by one, in order, only
        when it fails.
        """
        s = self.sensors
        lengths = s.length_m.tolist()
        lo, hi = self._window
        if (
            now_ns - min(s.encoder_stamp_ns) <= self.max_encoder_age_ns
            and now_ns - min(s.heartbeat_stamp_ns) <= self.max_heartbeat_age_ns
            and (not self.max_iq_age_ns or now_ns - min(s.iq_stamp_ns) <= self.max_iq_age_ns)
            and not any(s.implausible_velocity)
            and not any(s.axis_error)
            and s.axis_state.count(self._closed) == self._n
            and min(lengths) >= lo
            and max(lengths) <= hi
            and max(s.same_frames) < self.frozen_frames
        ):
            return None
        return self._first_fault(now_ns, lengths)

    def _first_fault(self, now_ns: int, lengths: list[float]) -> str | None:
        s = self.sensors
        stamps = s.encoder_stamp_ns
        if now_ns - min(stamps) > self.max_encoder_age_ns:
            i = stamps.index(min(stamps))
            if stamps[i] == NEVER:
                return f"{s.names[i]} encoder never received"
            age = now_ns - stamps[i]
            return (
                f"{s.names[i]} encoder stale: {age / 1e6:.1f} ms old > {self.max_encoder_age_ns / 1e6:.1f} ms"
            )
        stamps = s.heartbeat_stamp_ns
        if now_ns - min(stamps) > self.max_heartbeat_age_ns:
            i = stamps.index(min(stamps))
            if stamps[i] == NEVER:
                return f"{s.names[i]} heartbeat never received"
            return f"{s.names[i]} heartbeat lost: {(now_ns - stamps[i]) / 1e6:.0f} ms old"
        stamps = s.iq_stamp_ns
        if self.max_iq_age_ns and now_ns - min(stamps) > self.max_iq_age_ns:
            i = stamps.index(min(stamps))
            if stamps[i] == NEVER:
                return f"{s.names[i]} Iq never received"
            return f"{s.names[i]} Iq stale: {(now_ns - stamps[i]) / 1e6:.1f} ms old"
        for i, vel in enumerate(s.implausible_velocity):
            if vel:
                return (
                    f"{s.names[i]} encoder velocity {vel:.4g} turns/s is beyond the board: "
                    f"±{self.max_velocity_turns_s:.1f} turns/s is its back-EMF speed at the overvoltage trip"
                )
        for i, error in enumerate(s.axis_error):
            if error:
                return f"{s.names[i]} axis error {AxisError(error)!r}"
        closed = self._closed
        for i, state in enumerate(s.axis_state):
            if state != closed:
                return f"{s.names[i]} axis left closed loop: state {enum_name(AxisState, state)}"
        lo, hi = self._window
        for i, length in enumerate(lengths):
            if length < lo or length > hi:
                return f"{s.names[i]} excursion {length * 1e3:.2f} mm outside [{lo * 1e3}, {hi * 1e3}] mm"
        for i, same in enumerate(s.same_frames):
            if same >= self.frozen_frames and s.cmd_hi[i] - s.cmd_lo[i] >= self.frozen_change:
                return (
                    f"{s.names[i]} encoder frozen: {same} identical estimates while its command moved "
                    f"from {s.cmd_lo[i]:.0f} to {s.cmd_hi[i]:.0f} mA"
                )
        return None

    def limit(
        self, requested: np.ndarray, command: np.ndarray, supervised: np.ndarray, now_ns: int
    ) -> str | None:
        """Clamp the request into `command` (which holds the last tick's command) at the slew rate.

        As numpy's `command = clip(minimum(maximum(requested, maximum(command - slew, lo)),
        minimum(command + slew, hi)), lo, hi)`, whose maximum and minimum give their second operand
        on a tie, and `clip` for arrays of bounds is maximum then minimum."""
        req = requested.tolist()
        plain = math.isfinite(sum(req)) and max(map(abs, req)) < self._no_overflow
        # Otherwise a value is not finite, or the sum may overflow: numpy's own sum decides, as it did.
        if not plain and not math.isfinite(float(np.add.reduce(requested))):
            bad = np.flatnonzero(~np.isfinite(requested))
            if len(bad):
                return f"policy output {requested[bad[0]]!r} mA for {self.sensors.names[bad[0]]}"
            return "policy output overflows (sum of currents is not finite)"
        if self._walking:
            self._walk()
        out = []
        for r, c, lo, hi, slew in zip(req, command.tolist(), self._lo, self._hi, self._slew, strict=True):
            a = c - slew
            a = a if a > lo else lo
            b = c + slew
            b = b if b < hi else hi
            x = r if r > a else a
            x = x if x < b else b
            x = x if x > lo else lo  # the limits hold even where slew and limits disagree
            out.append(x if x < hi else hi)
        command[:] = out
        return None

    def safe_command(self, command: np.ndarray, supervised: np.ndarray) -> None:
        command.fill(self.floor)
