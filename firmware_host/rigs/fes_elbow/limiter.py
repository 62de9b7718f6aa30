"""The FES limiter: which pulses may reach the stimulator while RUNNING, and the safe state otherwise.

The safe state is stimulation off and every brake on. Any of these latches it on the tick it is seen
(so within one 40 ms period, and the offending pulse never reaches the wire): a pulse whose current
is above the subject's cap or whose width is above its cap; two pulses on a channel closer than the
minimum interval; biceps and triceps on one tick unless the policy's envelope allows it; more pulses
per minute on a channel than the config allows; the elbow outside its range; a goniometer reading
older than its age limit (by default: a tick without the reading that answers the last tick's SYNC),
or still while pulses that should move the elbow are delivered; an acknowledgement not in time, a
refusal, an error or a reply nobody asked for from the stimulator; an EMCY or a lost or
non-operational exoskeleton board; a repetition running longer than its timeout. The brake trigger
ends a repetition instead: within the tolerance of the target with the velocity near zero, the elbow
brake engages and stimulation stops for the rest of the repetition; that tick is the setting time.
"""

from __future__ import annotations

import math

import numpy as np

from spinal.firmware_host.protocols import canopen_codec as co
from spinal.firmware_host.rigs.fes_elbow.spec import CHANNELS, FesLimits, FesSpec
from spinal.firmware_host.rigs.fes_elbow.state import NEVER, ElbowState

_OPERATIONAL = int(co.NmtState.OPERATIONAL)
_MINUTE_NS = 60_000_000_000


def _nmt_name(state: int) -> str:
    try:
        return co.NmtState(state).name.lower().replace("_", "-")
    except ValueError:
        return "never heard" if state < 0 else f"state 0x{state:02X}"


class FesLimiter:
    """Caps, timing and co-stimulation rules for every pulse; brakes and the brake trigger."""

    def __init__(self, spec: FesSpec, state: ElbowState, period_ns: int) -> None:
        s = spec.safety
        self.state = state
        self.rig = spec.rig_limits()
        self.hi = self.rig.actions.hi.copy()
        self.co_stimulation = False
        self.target_deg = float(spec.subject["target_deg"])
        self.tolerance_deg = float(s["brake_tolerance_deg"])
        self.settle_velocity = float(s["brake_velocity_deg_s"])
        self.angle_lo = float(s["angle_min_deg"])
        self.angle_hi = float(s["angle_max_deg"])
        # Readings are stamped with the wake time of the rig tick that first saw them: half a period of
        # tolerance keeps wake jitter from deciding how many ticks old one is (in lockstep it changes
        # nothing). With the default 0, a tick without a new reading goes SAFE.
        self.max_age_ns = round((s["goniometer_max_age_periods"] + 0.5) * period_ns)
        self.period_ns = period_ns
        self.heartbeat_max_ns = round(2.5 * spec.exoskeleton["heartbeat_ms"] * 1e6)
        # A pulse should move the elbow when it is on one channel alone with at least this charge (a
        # share of the subject's largest: current cap × width cap); this many of them with the angle not
        # changing mean the goniometer is stuck.
        self.still_pulses = int(s["goniometer_still_pulses"])
        width_cap = float(spec.subject["pulse_width_max_us"])
        share = float(s["moving_pulse_charge"])
        self.moving_charge = tuple(
            share * float(spec.subject[f"{ch}_current_max_ma"]) * width_cap for ch in CHANNELS
        )
        self._seen_tpdos = 0
        self._still_counts = 0  # the angle those pulses did not move
        self._unmoved = 0  # pulses the reading should reflect that did not move the angle
        self._drove = False  # the last tick's pulse should move the elbow (its reading comes next tick)
        self.timeout_ns = round(s["episode_timeout_s"] * 1e9)
        self.interval_ns = round(s["min_pulse_interval_s"] * 1e9) - period_ns // 2
        self.min_interval_ms = s["min_pulse_interval_s"] * 1e3
        self.per_minute = int(s["max_pulses_per_minute"])
        # The last `per_minute` pulse times per channel, oldest at `_ring_at`: one more pulse while the
        # oldest is under a minute old would be one too many.
        self._rings = [[NEVER] * self.per_minute for _ in CHANNELS]
        self._ring_at = [0, 0]
        self._last_pulse_ns = [NEVER, NEVER]
        self._episode = False

    # -- limits ---------------------------------------------------------------------------------

    def set_envelope(self, limits: FesLimits, running: bool) -> None:
        """A policy's caps and co-stimulation permission, at once (a pulse has no slew to walk)."""
        self.hi[:] = limits.actions.hi
        self.co_stimulation = limits.co_stimulation

    def start_running(self, now_ns: int) -> None:
        """A repetition begins: its clock starts, the brake trigger is armed."""
        s = self.state
        s.episode_start_ns = now_ns
        s.settled_ns = NEVER
        self._seen_tpdos = s.tpdos
        self._still_counts = s.angle_counts
        self._unmoved = 0
        self._drove = False
        self._episode = True

    # -- the Limiter interface ------------------------------------------------------------------

    def check(self, now_ns: int) -> str | None:
        """The first device, sensor or repetition fault that forbids running, as a cause a person reads."""
        s = self.state
        if s.stim_fault is not None:
            return s.stim_fault
        if s.ack_late is not None:
            return s.ack_late
        if not s.stim_ready:
            return f"stimulator start-up: {s.stim_startup}"
        if s.exo_fault is not None:
            return s.exo_fault
        if not s.exo_ready:
            return f"exoskeleton start-up: {s.exo_startup}"
        if s.exo_state != _OPERATIONAL:
            return f"exoskeleton board is {_nmt_name(s.exo_state)}, not operational"
        if now_ns - s.exo_heartbeat_ns > self.heartbeat_max_ns:
            return f"exoskeleton heartbeat lost: {(now_ns - s.exo_heartbeat_ns) / 1e6:.0f} ms old"
        age = now_ns - s.reading_tick_ns
        if age > self.max_age_ns:
            if s.reading_tick_ns == NEVER:
                return "goniometer never received"
            ticks = round(age / self.period_ns)
            return f"goniometer stale: no reading for {ticks} tick(s) ({age / 1e6:.1f} ms)"
        angle = float(s.observed[0])
        if not self.angle_lo <= angle <= self.angle_hi:
            return f"elbow at {angle:.1f}° outside [{self.angle_lo:g}, {self.angle_hi:g}]°"
        if self._episode and self._still(s):
            return (
                f"goniometer stuck: {self._unmoved} pulses that should move the elbow left it at {angle:.1f}°"
            )
        if self._episode and s.settled_ns == NEVER and now_ns - s.episode_start_ns >= self.timeout_ns:
            return f"repetition timeout: not settled within {self.timeout_ns / 1e9:g} s"
        return None

    def limit(
        self, requested: np.ndarray, command: np.ndarray, supervised: np.ndarray, now_ns: int
    ) -> str | None:
        """This tick's pulses from the request (currents to the 0.5 mA step below, widths to the µs
        below), or a cause; the brake trigger and a settled repetition send nothing."""
        s = self.state
        if s.settled_ns != NEVER:
            self._hold(command, supervised)
            return None
        bc, bw, tc, tw = requested.tolist()
        if not math.isfinite(bc + bw + tc + tw):
            bad = next((i for i, v in enumerate((bc, bw, tc, tw)) if not math.isfinite(v)), None)
            if bad is None:  # every value finite, their sum not
                return "policy output overflows (sum of the actions is not finite)"
            return f"policy output {float(requested[bad])!r} for {self.rig.actions.names[bad]}"
        obs = s.observed
        if (
            abs(float(obs[0]) - self.target_deg) < self.tolerance_deg
            and abs(float(obs[1])) < self.settle_velocity
        ):
            s.settled_ns = now_ns
            self._hold(command, supervised)
            return None
        hi = self.hi
        pulses = (bw >= 1.0, tw >= 1.0)
        for i, (current, width) in enumerate(((bc, bw), (tc, tw))):
            name = CHANNELS[i]
            if width > hi[2 * i + 1]:
                return f"{name} pulse width {width:g} µs above its cap {hi[2 * i + 1]:g} µs"
            if not pulses[i]:
                continue
            if current > hi[2 * i]:
                return f"{name} current {current:g} mA above its cap {hi[2 * i]:g} mA"
            if current < 0.0:
                return f"{name} current {current:g} mA is negative"
            since = now_ns - self._last_pulse_ns[i]
            if since < self.interval_ns:
                return (
                    f"two {name} pulses {since / 1e6:.0f} ms apart: at most one per "
                    f"{self.min_interval_ms:g} ms"
                )
            if now_ns - self._rings[i][self._ring_at[i]] < _MINUTE_NS:
                return f"{name}: more than {self.per_minute} pulses in a minute"
        if pulses[0] and pulses[1] and not self.co_stimulation:
            return "biceps and triceps pulses on one tick: this policy does not allow co-stimulation"
        for i, (current, width) in enumerate(((bc, bw), (tc, tw))):
            if pulses[i]:
                command[2 * i] = math.floor(current * 2.0) / 2.0
                command[2 * i + 1] = math.floor(width)
                self._last_pulse_ns[i] = now_ns
                ring, at = self._rings[i], self._ring_at[i]
                ring[at] = now_ns
                self._ring_at[i] = (at + 1) % self.per_minute
            else:
                command[2 * i] = 0.0
                command[2 * i + 1] = 0.0
        supervised[0] = 0.0
        supervised[1] = 1.0
        supervised[2] = 1.0
        return None

    def _still(self, s: ElbowState) -> bool:
        """Count, with each new reading, the driving pulse it is the first to reflect (a reading samples
        the arm just after the tick's pulses, so it shows the pulses of the tick before) while the angle
        stays where it was; True once there are too many."""
        if s.tpdos == self._seen_tpdos:
            return False
        self._seen_tpdos = s.tpdos
        if s.angle_counts != self._still_counts or s.brake_engaged[0] >= 0.5:
            self._still_counts = s.angle_counts
            self._unmoved = 0
        elif self._drove:
            self._unmoved += 1
        charge = s.charge_last_tick
        moving = self.moving_charge
        self._drove = (charge[0] >= moving[0]) != (charge[1] >= moving[1])
        return self._unmoved >= self.still_pulses

    @staticmethod
    def _hold(command: np.ndarray, supervised: np.ndarray) -> None:
        command.fill(0.0)
        supervised.fill(1.0)

    def safe_command(self, command: np.ndarray, supervised: np.ndarray) -> None:
        """Stimulation off, every brake on; the repetition (if any) is over."""
        self._episode = False
        command.fill(0.0)
        supervised.fill(1.0)
