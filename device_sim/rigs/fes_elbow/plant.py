"""MuJoCo plant of the FES elbow rig: a subject's right arm on the passive exoskeleton, biceps and triceps
driven by stimulation pulses, the elbow brake, and the goniometer.

Physics only: the ScienceMode 4 stimulator emulator calls `pulse`, the CANopen exoskeleton board reads
the angle and velocity and sets the brakes. Between pulses nothing runs in Python: one `mj_step` call
advances the arm and decays the twitch states. Time is an integer count of physics steps.
"""

from __future__ import annotations

import copy
import functools
import math
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from spinal.device_sim.rigs.fes_elbow.muscle import Muscle
from spinal.device_sim.rigs.fes_elbow.subjects import Subject, subject_by_number

MODEL_PATH = Path(__file__).with_name("models") / "fes_elbow.xml"
CHANNELS: tuple[str, ...] = ("biceps", "triceps")
ANGLE_MIN_DEG = 50.0
ANGLE_MAX_DEG = 180.0
GONIOMETER_RESOLUTION_DEG = 0.1  # goniometer_deg rounds to one decimal
GONIOMETER_NOISE_DEG = 0.05  # white noise before quantisation
MAX_TIMESTEP_S = 0.005  # the limit and brake constraints' 10 ms time constant needs 2 steps in it
_GONIO_BLOCK = 4096  # goniometer noise is drawn per block of physics steps, keyed on the block index


class Brakes(NamedTuple):
    """Engaged (True) or released, per exoskeleton joint."""

    elbow: bool
    shoulder_rotation: bool
    shoulder_elevation: bool


@functools.cache
def _parsed_model() -> mujoco.MjModel:
    """The model file parsed once per process (a copy costs a fifth of a parse; an episode makes one)."""
    return mujoco.MjModel.from_xml_path(str(MODEL_PATH))


class FesArmPlant:
    """One subject's arm on the exoskeleton; physics only, no wire protocol.

    The shoulder is welded in the model, as the papers lock both shoulder joints in every protocol; the
    shoulder brake commands are kept as the brakes' state (the board reports them), but releasing one
    frees nothing. The elbow brake is a joint lock at the angle where it engaged.
    """

    def __init__(self, subject: int | Subject = 1, seed: int = 0, timestep: float | None = None) -> None:
        self.subject = subject if isinstance(subject, Subject) else subject_by_number(subject)
        s = self.subject
        self.model = m = copy.copy(_parsed_model())  # its own copy: the subject's values go into it
        if timestep is not None:
            if not 0.0 < timestep <= MAX_TIMESTEP_S:
                raise ValueError(f"timestep {timestep} s outside (0, {MAX_TIMESTEP_S}]")
            m.opt.timestep = timestep
        self.timestep_s = float(m.opt.timestep)
        self.timestep_ns = round(self.timestep_s * 1e9)
        elbow = m.joint("elbow")
        self._qadr = int(m.jnt_qposadr[elbow.id])
        self._dadr = int(m.jnt_dofadr[elbow.id])
        if m.nv != 1 or not np.allclose(np.degrees(m.jnt_range[elbow.id]), (ANGLE_MIN_DEG, ANGLE_MAX_DEG)):
            raise ValueError("model must have the elbow as its only joint, with range 50–180 deg")
        m.jnt_stiffness[elbow.id] = s.stiffness_nm_per_rad
        m.dof_damping[self._dadr] = s.damping_nms_per_rad
        self._brake_eq = m.equality("elbow_brake").id
        act_names = tuple(m.actuator(i).name for i in range(m.nu))
        expected = tuple(f"{ch}_{state}" for ch in CHANNELS for state in ("slow", "fast"))
        if act_names != expected or m.na != m.nu:
            raise ValueError(f"model actuators {act_names} != {expected}")
        self.data = d = mujoco.MjData(m)
        self.muscles: dict[str, Muscle] = {}
        for i, ch in enumerate(CHANNELS):
            p = s.muscle(ch)
            slow, fast = 2 * i, 2 * i + 1
            m.actuator_dynprm[slow, 0] = p.twitch_decay_s
            m.actuator_dynprm[fast, 0] = p.twitch_rise_s
            m.actuator_gainprm[slow, 0] = -p.max_force_n
            m.actuator_gainprm[fast, 0] = p.max_force_n
            self.muscles[ch] = Muscle(p, d.act[slow : fast + 1])
        self._seeds = np.random.SeedSequence(seed)
        self._steps = 0
        self._shoulder = (True, True)
        self.reset()

    def reset(self, seed: int | None = None, start_angle_deg: float | None = None) -> None:
        """A new repetition: the rested subject relaxed at time 0, brakes as the papers start (shoulder
        locked, elbow free). Without a seed the next repetition of the plant's own seed stream is drawn;
        the relaxed angle varies by the subject's rest_sd_deg, unless start_angle_deg places the arm."""
        if start_angle_deg is not None and not ANGLE_MIN_DEG <= start_angle_deg <= ANGLE_MAX_DEG:
            raise ValueError(f"start angle {start_angle_deg} deg outside [{ANGLE_MIN_DEG}, {ANGLE_MAX_DEG}]")
        seeds = np.random.SeedSequence(seed) if seed is not None else self._seeds.spawn(1)[0]
        rest_seed, gonio_seed, *muscle_seeds = seeds.spawn(2 + len(CHANNELS))
        m, d, s = self.model, self.data, self.subject
        mujoco.mj_resetData(m, d)
        spread = s.rest_sd_deg * float(np.random.default_rng(rest_seed).standard_normal())
        rest_deg = min(max(s.rest_angle_deg + spread, ANGLE_MIN_DEG), ANGLE_MAX_DEG)
        m.qpos_spring[self._qadr] = math.radians(rest_deg)
        d.qpos[self._qadr] = math.radians(rest_deg if start_angle_deg is None else start_angle_deg)
        for ch, ms in zip(CHANNELS, muscle_seeds, strict=True):
            self.muscles[ch].reset(np.random.default_rng(ms))
        self._gonio_key = int(gonio_seed.generate_state(1, np.uint64)[0])
        self._gonio_block = -1
        self._gonio_noise = np.zeros(_GONIO_BLOCK)
        self._steps = 0
        self._shoulder = (True, True)
        d.eq_active[self._brake_eq] = 0
        mujoco.mj_forward(m, d)

    def carry_fatigue(self, fitness: dict[str, float], rest_s: float) -> None:
        """The subject as an earlier repetition left them, after `rest_s` seconds at rest: each channel's
        fitness (what `fitness` read at that repetition's end) recovered over the rest. The response gain
        and the relaxed angle stay this repetition's own draws. Call after `reset`, at time 0."""
        if self._steps:
            raise RuntimeError("carry fatigue into a repetition before it starts")
        for ch, value in fitness.items():
            self.muscles[ch].carry(value, rest_s)

    def pulse(self, channel: str, current_ma: float, width_us: float) -> float:
        """One biphasic pulse on a channel now: current_ma and width_us are its stimulating phase's amplitude
        and duration. Returns the share of the muscle it recruited (0 below threshold or when refractory)."""
        return self.muscles[channel].pulse(self._steps * self.timestep_s, current_ma, width_us)

    def set_brakes(self, elbow: bool, shoulder_rotation: bool, shoulder_elevation: bool) -> None:
        """Engage or release each brake; an engaging elbow brake locks the joint where it is now."""
        d = self.data
        if elbow and not d.eq_active[self._brake_eq]:
            self.model.eq_data[self._brake_eq, 0] = d.qpos[self._qadr] - self.model.qpos0[self._qadr]
        d.eq_active[self._brake_eq] = bool(elbow)
        self._shoulder = (bool(shoulder_rotation), bool(shoulder_elevation))

    def brakes(self) -> Brakes:
        return Brakes(bool(self.data.eq_active[self._brake_eq]), *self._shoulder)

    def step(self, n: int = 1) -> None:
        """Advance n physics steps in one call into MuJoCo."""
        if n > 0:
            mujoco.mj_step(self.model, self.data, n)
            self._steps += n

    def advance_to(self, t_ns: int) -> None:
        """Advance to the last physics step at or before t_ns (plant time, ns since reset)."""
        self.step(t_ns // self.timestep_ns - self._steps)

    @property
    def time_ns(self) -> int:
        """Simulated time since reset (ns), a whole number of physics steps."""
        return self._steps * self.timestep_ns

    @property
    def relaxed_angle_deg(self) -> float:
        """This repetition's relaxed angle (deg): the subject's, shifted by its repetition spread."""
        return math.degrees(self.model.qpos_spring[self._qadr])

    def angle_deg(self) -> float:
        """True elbow angle (deg): 180 straight, 50 complete flexion."""
        return math.degrees(self.data.qpos[self._qadr])

    def velocity_deg_s(self) -> float:
        """True elbow angular velocity (deg/s, + = extending)."""
        return math.degrees(self.data.qvel[self._dadr])

    def goniometer_deg(self) -> float:
        """The goniometer's reading now: the angle plus noise, in 0.1° steps. Reading twice in one step
        gives the same value; the noise is a function of the seed and the step only."""
        block, index = divmod(self._steps, _GONIO_BLOCK)
        if block != self._gonio_block:
            bit = np.random.Philox(key=self._gonio_key, counter=block)
            self._gonio_noise = np.random.Generator(bit).standard_normal(_GONIO_BLOCK)
            self._gonio_block = block
        return round(self.angle_deg() + GONIOMETER_NOISE_DEG * float(self._gonio_noise[index]), 1)

    def muscle_force_n(self, channel: str) -> float:
        """Tendon force of a channel's muscle now (N): ground truth the controller never sees."""
        return self.muscles[channel].force_n()

    def fitness(self, channel: str) -> float:
        """Share of its rested force a channel's muscle can give now (fatigue ground truth)."""
        return self.muscles[channel].fitness(self._steps * self.timestep_s)
