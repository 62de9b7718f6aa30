"""The soft arm's limiter: what may reach the winches and valves while RUNNING, and the safe command.

While running, each winch angle and chamber pressure is clamped to its [min, max] (0°-90°, 0.9-1.7
bar) and moves at most its slew per tick; a chamber becomes active at its floor (0.9 bar), never
by a jump above it. The generic supervisor latches SAFE on any cause `check` or `limit` returns:
start-up not done, a device that has not answered for `max_missed_ticks` Sync Reads, a reading no
sensor can give (a chamber below vacuum, a winch a turn outside its travel, a tip outside the tracker's
volume, a probe outside its load cell's range or its stroke: a broken sensor), a chamber reading above
the over-pressure limit, a hardware alert from any device, a non-finite request.
Every other state writes the safe command: every chamber vented (Goal Pressure 0, Vent 1), the
winches held where they were last commanded (before the first run: where they are).
"""

from __future__ import annotations

import math

import numpy as np

from spinal.firmware_host.envelope import ActionLimits
from spinal.firmware_host.rigs.soft_arm.devices import (
    PROBE,
    PROBE_FORCE_RANGE_N,
    PROBE_STROKE_MM,
    SERVO,
    TRACKER,
    TRACKER_RANGE_MM,
    TURN_DEG,
    VACUUM_BAR,
    VALVE,
)
from spinal.firmware_host.rigs.soft_arm.spec import SoftArmSpec
from spinal.firmware_host.rigs.soft_arm.state import SoftArmState


class SoftArmLimiter:
    """Clamp, slew-limit and watch the arm; fail to vented chambers and held winches."""

    def __init__(self, spec: SoftArmSpec, state: SoftArmState, period_ns: int) -> None:
        s = spec.safety
        self.state = state
        self.rig = spec.rig_limits()
        self.limits = self.rig
        self.max_missed = int(s["max_missed_ticks"])
        self.over_bar = float(s["over_pressure_bar"])
        self.period_ns = period_ns
        self._deg = (float(s["min_deg"]), float(s["max_deg"]))
        self._labels = [d.label for d in state.devices]
        self._roles = [d.role for d in state.devices]
        self._chambers = [d.name for d in state.devices if d.role == VALVE]
        self._readings = state.readings
        self._reading_lo, self._reading_hi = self._windows(spec, len(state.readings))
        self._outside = np.zeros(len(state.readings), dtype=bool)
        self._above = np.zeros(len(state.readings), dtype=bool)
        self._reading_units = [unit for _, unit in spec.signals().observed_spec]
        self._reading_labels = [
            *(d.label for d in state.devices if d.role == SERVO),
            *(d.label for d in state.devices if d.role == VALVE),
            *(f"tracker ({a})" for a in "xyz"),
            "probe (force)",
            "probe (displacement)",
        ]
        self._push_at_ns = round(spec.probe["push_at_s"] * 1e9) if spec.pushes else -1
        self._depth_mm = float(spec.probe["depth_mm"])
        self._running_since = 0
        n = len(self.rig.names)
        self._base = np.empty(n)
        self._step = np.empty(n)

    @staticmethod
    def _windows(spec: SoftArmSpec, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The range each reading can physically take, in the signal table's order (devices.py)."""
        s = spec.safety
        lo_deg, hi_deg = float(s["min_deg"]) - TURN_DEG, float(s["max_deg"]) + TURN_DEG
        lo = [lo_deg] * 3 + [VACUUM_BAR] * 3 + [-TRACKER_RANGE_MM] * 3
        hi = [hi_deg] * 3 + [math.inf] * 3 + [TRACKER_RANGE_MM] * 3  # over-pressure has its own rule
        lo += [-PROBE_FORCE_RANGE_N, PROBE_STROKE_MM[0]]
        hi += [PROBE_FORCE_RANGE_N, PROBE_STROKE_MM[1]]
        return np.array(lo[:n]), np.array(hi[:n])

    def _impossible_reading(self) -> str | None:
        """The first reading outside what its sensor can give (NaN, not read yet, is never outside)."""
        r = self._readings
        np.less(r, self._reading_lo, out=self._outside)
        np.greater(r, self._reading_hi, out=self._above)
        np.logical_or(self._outside, self._above, out=self._outside)
        if not self._outside.any():
            return None
        i = int(np.flatnonzero(self._outside)[0])
        lo, hi, unit = float(self._reading_lo[i]), float(self._reading_hi[i]), self._reading_units[i]
        why = (
            f"below absolute vacuum ({lo:g} {unit} gauge)"
            if math.isinf(hi)
            else f"outside [{lo:g}, {hi:g}] {unit}"
        )
        return f"{self._reading_labels[i]} reads {float(r[i]):g} {unit}, {why}: a sensor fault"

    def set_envelope(self, limits: ActionLimits, running: bool) -> None:
        """A new policy's limits (already checked to lie within the rig's); the slew limit walks a
        command outside them back in, so a swap never makes the output jump."""
        self.limits = limits

    def start_running(self, now_ns: int) -> None:
        self._running_since = now_ns

    # -- the Limiter interface ------------------------------------------------------------------

    def check(self, now_ns: int) -> str | None:
        """The first fault that forbids running, as a cause a person reads."""
        s = self.state
        if s.startup_problem is not None:
            return s.startup_problem
        stale = (s.missed >= self.max_missed) | (s.answered_tick <= s.enabled_tick)
        if stale.any():
            i = int(np.flatnonzero(stale)[0])
            last = f" (its last reply: error number {int(s.error_number[i])})" if s.error_number[i] else ""
            if s.answered_tick[i] <= s.enabled_tick:
                return f"{self._labels[i]} has not answered since start-up{last}"
            return f"{self._labels[i]} has not answered {int(s.missed[i])} Sync Reads in a row{last}"
        impossible = self._impossible_reading()
        if impossible is not None:
            return impossible
        p = s.pressure_bar
        if float(p.max()) > self.over_bar:
            k = int(p.argmax())
            return (
                f"{self._chambers[k]} reads {p[k]:.3f} bar, above the over-pressure limit of "
                f"{self.over_bar:g} bar: venting every chamber"
            )
        if s.alert.any():
            i = int(np.flatnonzero(s.alert)[0])
            what = {SERVO: "winch servo", VALVE: "valve controller", TRACKER: "tracker", PROBE: "probe"}
            return (
                f"{what[self._roles[i]]} {self._labels[i]} reports a hardware error (alert bit in its "
                "status; Hardware Error Status is read at the next arming)"
            )
        return None

    def limit(
        self, requested: np.ndarray, command: np.ndarray, supervised: np.ndarray, now_ns: int
    ) -> str | None:
        """`command` (the last tick's) moves toward the clamped request by at most the slew."""
        if not math.isfinite(float(np.add.reduce(requested))):
            bad = np.flatnonzero(~np.isfinite(requested))
            if len(bad):
                return f"policy output {requested[bad[0]]!r} for {self.limits.names[bad[0]]}"
            return "policy output overflows (sum of the actions is not finite)"
        lim, rig = self.limits, self.rig
        base, step = self._base, self._step
        np.clip(command, rig.lo, rig.hi, out=base)  # a vented chamber starts from its floor
        np.clip(requested, lim.lo, lim.hi, out=step)
        np.subtract(step, base, out=step)
        np.clip(step, -lim.slew, lim.slew, out=step)
        np.add(base, step, out=command)
        np.clip(command, rig.lo, rig.hi, out=command)
        self.state.hold_deg[:] = command[:3]
        supervised[:3] = 0.0
        if len(supervised) > 3:
            due = 0 <= self._push_at_ns <= now_ns - self._running_since
            supervised[3] = self._depth_mm if due else 0.0
        return None

    def safe_command(self, command: np.ndarray, supervised: np.ndarray) -> None:
        s = self.state
        if not s.torque_on and s.angles_seen:  # nothing holds the winches yet: hold where they are
            np.clip(s.angle_deg, self._deg[0], self._deg[1], out=s.hold_deg)
        command[:3] = s.hold_deg
        command[3:] = 0.0
        supervised[:3] = 1.0
        if len(supervised) > 3:
            supervised[3] = 0.0
