"""The kinesthetic demonstration of seed 000 III: a human moves the unloaded finger through the push.

The finger is moved kinematically along a minimum-jerk joint-space path (rest, flex through the push,
hold) and the six tendon lengths are recorded, as the encoders would during a hand-held demonstration.
The knob is not simulated dynamically: it is pushed ahead of the pad, i.e. at each sample it sits at the
highest position (never above where it already is) at which the pad does not penetrate it. That is
where the human's push leaves it, because the switch's friction holds it wherever the finger stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from spinal.device_sim.rigs.finger.plant import JOINTS, TENDONS, FingerPlant

REST_S = 0.3
PUSH_S = 1.2
# Joint angles (MCP ab/ad, MCP, PIP, DIP; rad) at the end of the push: the pad has pushed the knob
# 2.15 cm (78 % of its travel), just short of where a flexing finger slides off the knob's edge.
DEMO_END_POSE = np.array([0.0, 0.37, 0.47, 0.30])
_BISECT_STEPS = 30


@dataclass(frozen=True, eq=False)
class Demonstration:
    """Recorded reference: what PI^2's initial policy replays; lengths in TENDONS order."""

    rate_hz: float
    tendon_names: tuple[str, ...]
    lengths_m: np.ndarray
    switch_m: np.ndarray


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Smooth 0-to-1 profile with zero velocity and acceleration at both ends, like a human reach."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def demo_joint_path(start: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Joint angles (T, 4) of the demonstration: rest, minimum-jerk push, hold."""
    s = min_jerk((t_s - REST_S) / PUSH_S)
    return start[None, :] + s[:, None] * (DEMO_END_POSE - start)[None, :]


def _pushed_knob(
    m: mujoco.MjModel, d: mujoco.MjData, qadr: int, x_now: float, pad: int, knob: int, x_min: float
) -> float:
    """Highest knob position <= x_now at which the pad does not penetrate the knob."""
    d.qpos[qadr] = x_now
    mujoco.mj_kinematics(m, d)
    if mujoco.mj_geomDistance(m, d, pad, knob, 0.01, None) >= 0.0:
        return x_now
    lo, hi = x_min, x_now
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        d.qpos[qadr] = mid
        mujoco.mj_kinematics(m, d)
        if mujoco.mj_geomDistance(m, d, pad, knob, 0.01, None) >= 0.0:
            lo = mid
        else:
            hi = mid
    return lo


def record_demonstration(
    plant: FingerPlant, rate_hz: float = 200.0, duration_s: float = 2.0
) -> Demonstration:
    """Record the unloaded demonstration from the plant's settled start pose (plant state untouched)."""
    m = plant.model
    d = mujoco.MjData(m)
    n = round(duration_s * rate_hz)
    t_s = np.arange(n) / rate_hz
    q_path = demo_joint_path(plant.start_pose, t_s)
    finger_qadr = [m.jnt_qposadr[m.joint(j).id] for j in JOINTS]
    switch_qadr = int(m.jnt_qposadr[m.joint("switch").id])
    pad, knob = m.geom("pad").id, m.geom("knob").id
    lengths = np.empty((n, len(TENDONS)))
    switch = np.empty(n)
    x = plant.X_MAX
    for i in range(n):
        d.qpos[finger_qadr] = q_path[i]
        x = _pushed_knob(m, d, switch_qadr, x, pad, knob, plant.X_MIN)
        d.qpos[switch_qadr] = x
        mujoco.mj_fwdPosition(m, d)
        lengths[i] = d.ten_length
        switch[i] = x
    lengths.flags.writeable = False
    switch.flags.writeable = False
    return Demonstration(rate_hz=rate_hz, tendon_names=TENDONS, lengths_m=lengths, switch_m=switch)


def reach_limit(plant: FingerPlant) -> float:
    """x_reach of the demonstration's flexion (seed 000 Fig. 3): the lowest switch position its pose path,
    continued past the demonstration's end, keeps the pad on the knob before sliding off its free end."""
    m = plant.model
    d = mujoco.MjData(m)
    qadr = [m.jnt_qposadr[m.joint(j).id] for j in JOINTS]
    switch = int(m.jnt_qposadr[m.joint("switch").id])
    pad, knob = m.geom("pad").id, m.geom("knob").id
    start, x = plant.start_pose, plant.X_MAX
    for s in np.linspace(0.0, 2.5, 2000):
        d.qpos[qadr] = start + s * (DEMO_END_POSE - start)
        x = _pushed_knob(m, d, switch, x, pad, knob, plant.X_MIN)
    return x
