"""A surface-stimulated muscle driven by discrete pulses: recruitment, twitch summation, fatigue and the
trial-to-trial variability of FES-induced movements.

Each pulse recruits a share of the muscle that is a sigmoid of its charge (current × width) between a
threshold and a saturation. The recruited share, scaled by the muscle's fitness and its variability,
adds to two first-order twitch states (a fast and a slow one); the force is F·(slow − fast), a twitch
that rises with the fast time constant and decays with the slow one, so pulses closer together sum to
more force. The two states live in the MuJoCo model (actuators with filterexact dynamics decay them
exactly between pulses); this class only computes what a pulse adds. Fitness falls with every pulse
and recovers at rest (after the fatigue model of Riener, Quintern and Schmidt, 1996); the response
gain drifts as a slow log-normal random process, as electrode contact and the subject's tone do, so
repetitions of the same stimulation differ by a few degrees, as the FES papers report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RATE_HZ = 25.0  # the rig's I/O rate: at most one pulse per channel per 40 ms step
REFRACTORY_S = 0.002  # a second pulse this soon after the last finds the axons refractory
_NOISE_BLOCK = 1024


@dataclass(frozen=True)
class MuscleParams:
    """One muscle of one subject under its electrodes (units in the names)."""

    max_force_n: float  # tendon force of a fused contraction with every fibre recruited
    charge_threshold_nc: float  # a pulse below this charge (mA × µs) recruits nothing
    charge_saturation_nc: float  # above this every fibre under the electrodes is recruited
    twitch_rise_s: float  # fast state's time constant: how quickly a twitch builds
    twitch_decay_s: float  # slow state's time constant: how long a twitch lasts
    pulse_increment: float  # share of the remaining force capacity one fully recruiting pulse adds
    fatigue_tau_s: float  # fitness time constant under fully recruiting pulses at RATE_HZ
    recovery_tau_s: float  # fitness recovery time constant at rest
    fitness_min: float  # what fitness tends to under endless stimulation
    gain_sd: float  # standard deviation of the log response gain (between repetitions)
    gain_tau_s: float  # its correlation time
    pulse_sd: float  # pulse-to-pulse relative variability of the recruited share

    def __post_init__(self) -> None:
        if not 0.0 < self.charge_threshold_nc < self.charge_saturation_nc:
            raise ValueError("need 0 < charge threshold < charge saturation")
        if not 0.0 < self.twitch_rise_s < self.twitch_decay_s:
            raise ValueError("need 0 < twitch rise < twitch decay")
        if not 0.0 < self.pulse_increment <= 1.0 or not 0.0 <= self.fitness_min < 1.0:
            raise ValueError("pulse increment in (0, 1] and fitness minimum in [0, 1) required")


class Muscle:
    """Pulse bookkeeping for one channel; writes into its two twitch states (a view of MuJoCo's act)."""

    def __init__(self, params: MuscleParams, twitch: np.ndarray) -> None:
        if twitch.shape != (2,):
            raise ValueError("twitch must be a view of the (slow, fast) activation pair")
        self.params = params
        self._twitch = twitch
        p = params
        # The sigmoid's midpoint and slope put its 1 % and 99 % points at threshold and saturation;
        # the ends are then rescaled to exactly 0 and 1 there.
        self._q_mid = 0.5 * (p.charge_threshold_nc + p.charge_saturation_nc)
        self._q_scale = (p.charge_saturation_nc - p.charge_threshold_nc) / (2.0 * math.log(99.0))
        lo = self._logistic(p.charge_threshold_nc)
        self._lo, self._span = lo, self._logistic(p.charge_saturation_nc) - lo
        self._fatigue_per_pulse = 1.0 / (RATE_HZ * p.fatigue_tau_s)
        self._rng = np.random.default_rng(0)
        self._noise = np.zeros(_NOISE_BLOCK)
        self.reset(self._rng)

    def _logistic(self, q: float) -> float:
        return 1.0 / (1.0 + math.exp(-(q - self._q_mid) / self._q_scale))

    def recruitment(self, current_ma: float, width_us: float) -> float:
        """Share of the muscle one pulse of this current and width recruits, 0 to 1."""
        q = current_ma * width_us
        p = self.params
        if not q > p.charge_threshold_nc:  # also catches NaN and negative currents or widths
            return 0.0
        if q >= p.charge_saturation_nc:
            return 1.0
        return (self._logistic(q) - self._lo) / self._span

    def reset(self, rng: np.random.Generator) -> None:
        """A rested muscle at time 0 with a freshly drawn response gain (a new repetition; `carry` makes it
        the fatigued muscle of an earlier one)."""
        self._rng = rng
        self._noise = rng.standard_normal(_NOISE_BLOCK)
        self._next = 0
        self._twitch[:] = 0.0
        self._fitness = 1.0
        self._log_gain = self.params.gain_sd * self._draw()
        self._t_s = self._gain_t_s = 0.0
        self._last_pulse_s = -math.inf
        self.pulses = 0

    def carry(self, fitness: float, rest_s: float) -> None:
        """Start from the fitness an earlier stimulation left (`fitness` at its end), recovered over
        `rest_s` seconds at rest: the same person's muscle in the next repetition. Call after `reset`."""
        if not 0.0 <= fitness <= 1.0 or not rest_s >= 0.0:
            raise ValueError(f"need fitness in [0, 1] and rest ≥ 0 s, got {fitness} and {rest_s}")
        self._fitness = 1.0 - (1.0 - fitness) * math.exp(-rest_s / self.params.recovery_tau_s)
        self._t_s = 0.0

    def _draw(self) -> float:
        if self._next == _NOISE_BLOCK:
            self._noise = self._rng.standard_normal(_NOISE_BLOCK)
            self._next = 0
        value = float(self._noise[self._next])
        self._next += 1
        return value

    def _drift_gain(self, t_s: float) -> None:
        """Advance the log response gain, an Ornstein–Uhlenbeck process, from the last pulse to t_s."""
        p = self.params
        rho = math.exp(-(t_s - self._gain_t_s) / p.gain_tau_s)
        self._log_gain = rho * self._log_gain + p.gain_sd * math.sqrt(1.0 - rho * rho) * self._draw()
        self._gain_t_s = t_s

    def fitness(self, t_s: float) -> float:
        """Share of the rested force the muscle can give at t_s (1 rested, fitness_min exhausted): the
        last pulse's value recovered over the rest since, exact at rest. Reading it changes nothing."""
        dt = t_s - self._t_s
        if dt <= 0.0:
            return self._fitness
        return 1.0 - (1.0 - self._fitness) * math.exp(-dt / self.params.recovery_tau_s)

    def pulse(self, t_s: float, current_ma: float, width_us: float) -> float:
        """One biphasic pulse at t_s: adds its twitch and fatigues the muscle; returns the recruited share."""
        recruited = self.recruitment(current_ma, width_us)
        if recruited == 0.0 or t_s - self._last_pulse_s < REFRACTORY_S:
            return 0.0
        self._fitness = self.fitness(t_s)
        self._t_s = t_s
        self._drift_gain(t_s)
        self._last_pulse_s = t_s
        self.pulses += 1
        p = self.params
        jitter = max(0.0, 1.0 + p.pulse_sd * self._draw())
        share = p.pulse_increment * recruited * self._fitness * math.exp(self._log_gain) * jitter
        twitch = self._twitch
        added = min(share, 1.0) * (1.0 - twitch[0])  # saturating: a fused contraction tends to F
        twitch[0] += added
        twitch[1] += added
        self._fitness = p.fitness_min + (self._fitness - p.fitness_min) * math.exp(
            -recruited * self._fatigue_per_pulse
        )
        return recruited

    def force_n(self) -> float:
        """Tendon force now (N, pulling), from the twitch states."""
        return self.params.max_force_n * float(self._twitch[0] - self._twitch[1])
