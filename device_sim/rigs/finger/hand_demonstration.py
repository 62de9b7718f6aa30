"""The kinesthetic knob demonstration of seed 001 tasks 2–4: a person turns the knob with the hand.

The unloaded digits are moved along a pad path and the 14 tendon lengths recorded, as the encoders
would during a hand-held demonstration: the index pad comes down onto the knob's top face (pressed in
1.5 mm, as a person presses), then is dragged back across it; in task 4 the thumb's pad also presses
onto the knob's rim and curls around it. Each digit's stroke turns the knob `DEMO_TURN_DEG` without
slipping, the order of seed 001's learned maximum (≈ 35°), which the paper puts down to the kinematics
of the pose. The joint angles follow the pad path by damped least squares on the pads' Jacobians. The
knob is not simulated: its demonstrated angle is the rotation the pads' tangential motion would give it
without slipping.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from spinal.device_sim.rigs.finger.demonstration import min_jerk
from spinal.device_sim.rigs.finger.hand_plant import JOINTS, TENDONS, HandPlant

RATE_HZ = 200.0
REST_S, PRESS_S, SWEEP_S, DURATION_S = 0.3, 0.3, 1.0, 2.0
PRESS_M = 0.0015  # how far the person presses a pad into the knob
# The no-slip turn of each digit's stroke: it sets where the index drag stops (about 2 mm behind the
# shaft) and how far round the rim the thumb's pad curls.
DEMO_TURN_DEG = 35.0
_IK_ITERS, _IK_DAMPING = 30, 1e-4


@dataclass(frozen=True, eq=False)
class KnobDemonstration:
    """What PI²'s initial policy replays: tendon lengths and excursions from home (m), in TENDONS order."""

    rate_hz: float
    tendon_names: tuple[str, ...]
    lengths_m: np.ndarray
    excursions_m: np.ndarray
    joints_rad: np.ndarray
    knob_rad: np.ndarray


def _pad_targets(plant: HandPlant, t_s: np.ndarray, thumb: bool) -> tuple[np.ndarray, np.ndarray]:
    """Index and thumb pad centre paths (T, 3): rest, press, sweep, hold."""
    m, d = plant.model, plant.data
    plant.reset()
    knob = d.xpos[m.body("knob").id].copy()
    top = knob[2]
    radius = float(m.geom_size[m.geom("knob").id][0])
    index0 = d.geom_xpos[m.geom("pad").id].copy()
    thumb0 = d.geom_xpos[m.geom("thumb_pad").id].copy()
    r_index = float(m.geom_size[m.geom("pad").id][0])
    r_thumb = float(m.geom_size[m.geom("thumb_pad").id][0])
    press = min_jerk((t_s - REST_S) / PRESS_S)[:, None]
    sweep = min_jerk((t_s - REST_S - PRESS_S) / SWEEP_S)[:, None]
    index = np.repeat(index0[None], len(t_s), axis=0)
    index[:, 2] += press[:, 0] * (top + r_index - PRESS_M - index0[2])
    # The index pad runs back along x at a fixed offset from the shaft: it stops where its bearing from
    # the shaft has turned DEMO_TURN_DEG.
    offset = index0[:2] - knob[:2]
    end_bearing = float(np.arctan2(offset[1], offset[0])) + np.radians(DEMO_TURN_DEG)
    index_end_x = knob[0] + offset[1] / np.tan(end_bearing)
    index[:, 0] += sweep[:, 0] * (index_end_x - index0[0])
    rest = thumb0.copy()
    if thumb:
        rel = thumb0[:2] - knob[:2]
        a0 = float(np.arctan2(rel[1], rel[0]))
        ring = radius + r_thumb - PRESS_M
        angle = a0 + sweep[:, 0] * np.radians(DEMO_TURN_DEG)
        on_rim = knob[:2] + ring * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        xy = rest[:2] + press * (on_rim - rest[:2])  # onto the rim, then round it
        thumb_path = np.column_stack([xy, np.full(len(t_s), rest[2])])
    else:
        thumb_path = np.repeat(rest[None], len(t_s), axis=0)
    return index, thumb_path


def _follow(plant: HandPlant, index: np.ndarray, thumb: np.ndarray) -> np.ndarray:
    """Joint paths (T, 8) whose pads follow the targets; abduction joints held at the start pose."""
    m = plant.model
    d = mujoco.MjData(m)
    d.qpos[:] = plant.data.qpos
    qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in JOINTS])
    dofs = np.array([m.jnt_dofadr[m.joint(j).id] for j in JOINTS])
    moving = [j not in ("MCP_abd", "CMC_abd") for j in JOINTS]
    pads = [(m.geom("pad").id, slice(0, 4)), (m.geom("thumb_pad").id, slice(4, 8))]
    jacp = np.zeros((3, m.nv))
    out = np.empty((len(index), len(JOINTS)))
    for i in range(len(index)):
        for _ in range(_IK_ITERS):
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            step = np.zeros(len(JOINTS))
            for (geom, cols), target in ((pads[0], index[i]), (pads[1], thumb[i])):
                err = target - d.geom_xpos[geom]
                mujoco.mj_jacGeom(m, d, jacp, None, geom)
                jac = jacp[:, dofs[cols]] * np.array(moving[cols])
                step[cols] = jac.T @ np.linalg.solve(jac @ jac.T + _IK_DAMPING * np.eye(3), err)
            d.qpos[qadr] += step
            lo, hi = m.jnt_range[[m.joint(j).id for j in JOINTS]].T
            d.qpos[qadr] = np.clip(d.qpos[qadr], lo, hi)
            if np.abs(step).max() < 1e-7:
                break
        out[i] = d.qpos[qadr]
    return out


def _no_slip_angle(plant: HandPlant, index: np.ndarray, thumb: np.ndarray, pressed: np.ndarray) -> np.ndarray:
    """The knob angle the pads' motion gives it without slipping: dθ = (r × dp)_z / |r|² while pressed."""
    knob = plant.data.xpos[plant.model.body("knob").id][:2]
    angle = np.zeros(len(index))
    for i in range(1, len(index)):
        turns = []
        for path in (index, thumb):
            r = path[i - 1, :2] - knob
            dp = path[i, :2] - path[i - 1, :2]
            turns.append((r[0] * dp[1] - r[1] * dp[0]) / float(r @ r))
        angle[i] = angle[i - 1] + (max(turns, key=abs) if pressed[i] else 0.0)
    return angle


@lru_cache(maxsize=2)
def knob_demonstration(thumb: bool) -> KnobDemonstration:
    """Record the unloaded demonstration (task 4 with the thumb, tasks 2–3 without) from the settled start."""
    plant = HandPlant()
    t_s = np.arange(round(DURATION_S * RATE_HZ)) / RATE_HZ
    index, thumb_path = _pad_targets(plant, t_s, thumb)
    joints = _follow(plant, index, thumb_path)
    m = plant.model
    d = mujoco.MjData(m)
    d.qpos[:] = plant.data.qpos
    qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in JOINTS])
    lengths = np.empty((len(t_s), len(TENDONS)))
    for i, q in enumerate(joints):
        d.qpos[qadr] = q
        mujoco.mj_fwdPosition(m, d)
        lengths[i] = d.ten_length
    plant.reset()
    home = plant.tendon_lengths().copy()
    pressed = t_s >= REST_S + PRESS_S
    knob = _no_slip_angle(plant, index, thumb_path, pressed)
    excursions = lengths - home  # as the daemon reads them: negative = pulled in
    for a in (lengths, excursions, joints, knob):
        a.flags.writeable = False
    return KnobDemonstration(RATE_HZ, TENDONS, lengths, excursions, joints, knob)
