"""MuJoCo plant of the hybrid tendon/pneumatic distal module (seed 002 II, V-A, V-B).

Physics only: the Dynamixel bus devices (winch servos, valve controllers, tracker, probe) sit on top of
this. Winch angles and chamber set pressures go in through first-order servo and valve lags; what comes
out is the tip position (the tracker's reading), the tendon tensions and the probe's force. The physics
and its constants are in model.py (and the generated models/soft_arm.xml). A plant's seed is its build:
the design's constants moved by manufacturing tolerances drawn from the seed (`Build`, `BuildSpread`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from spinal.device_sim.rigs.soft_arm.model import (
    ANGLE_DEG,
    CHAMBERS,
    MODEL_PATH,
    TENDONS,
    BuildSpread,
    ModuleGeometry,
    ModulePhysics,
    build_mjcf,
)

GEOMETRY = ModuleGeometry()
STROKE_M = 0.030  # the slider-crank: 3 cm in 2.2 s (seed 002, Fig. 5)
STROKE_S = 2.2
PROBE_DEPTH_M = 0.010  # stiffness is the force at 1 cm over 1 cm (seed 002 V-C)
SPREAD = BuildSpread()
STRAIGHT_MM = 5.0  # a tip closer than this to the base axis counts as straight for the lateral probe
AXES = ("axial", "lateral")


@dataclass(frozen=True)
class SettleTolerance:
    """When a pose counts as settled: every joint slower than this, every actuator state this close."""

    qvel: float = 2e-3
    act_deg: float = 0.05
    act_bar: float = 1e-4
    max_s: float = 3.0


@dataclass(frozen=True)
class Build:
    """One module as built: the shipped design's constants times these factors, plus these offsets."""

    tendon_length_offset_m: np.ndarray  # (3,) T1-T3 at 0° of winch, against the straight 150 mm
    chamber_area_factor: np.ndarray  # (3,) P1-P3
    elastomer_factor: float
    line_stiffness_factor: np.ndarray  # (3,)
    ring_offset_m: np.ndarray  # (segments + 1, 3, 2) each disc's T1-T3 ring hole, x and y
    plate_friction_factor: float

    @staticmethod
    def draw(seed: int, spread: BuildSpread = SPREAD, segments: int = GEOMETRY.segments) -> Build:
        """The build of an emulator seed: every factor drawn from the seed's own generator."""
        rng = np.random.default_rng(seed)
        bore = 2.0 * ModulePhysics().bore_radius_m
        return Build(
            tendon_length_offset_m=rng.normal(0.0, spread.tendon_length_sd_m, 3),
            chamber_area_factor=(1.0 + rng.normal(0.0, spread.bore_diameter_sd_m, 3) / bore) ** 2,
            elastomer_factor=float(1.0 + rng.normal(0.0, spread.elastomer_modulus_sd)),
            line_stiffness_factor=1.0 + rng.normal(0.0, spread.line_stiffness_sd, 3),
            ring_offset_m=rng.normal(0.0, spread.ring_position_sd_m, (segments + 1, 3, 2)),
            plate_friction_factor=float(1.0 + rng.normal(0.0, spread.plate_friction_sd)),
        )

    def summary(self) -> dict[str, object]:
        """The build's numbers for a report (mm, and factors on the design's constants)."""
        return {
            "tendon_length_offset_mm": np.round(self.tendon_length_offset_m * 1e3, 4).tolist(),
            "chamber_area_factor": np.round(self.chamber_area_factor, 4).tolist(),
            "elastomer_factor": round(self.elastomer_factor, 4),
            "line_stiffness_factor": np.round(self.line_stiffness_factor, 4).tolist(),
            "ring_offset_rms_mm": round(float(np.sqrt(np.mean(self.ring_offset_m**2))) * 1e3, 4),
            "plate_friction_factor": round(self.plate_friction_factor, 4),
        }


class SoftArmPlant:
    """The MuJoCo module; physics only, no wire protocol. Indices 0, 1, 2 are T1-T3 and P1-P3."""

    def __init__(
        self, seed: int = 0, timestep: float | None = None, physics: ModulePhysics | None = None
    ) -> None:
        self.seed = seed
        if physics is None:
            self.model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
        else:  # a variant of the shipped constants (calibration, sensitivity studies)
            self.model = mujoco.MjModel.from_xml_string(build_mjcf(GEOMETRY, physics))
        m = self.model
        n = GEOMETRY.segments
        names = tuple(m.actuator(i).name for i in range(m.nu))
        expected = (
            *TENDONS,
            *(f"{c}_{k}" for c in CHAMBERS for k in range(1, n + 1)),
            *(f"stiffen_{a}_{k}" for a in ("bx", "by") for k in range(1, n + 1)),
        )
        if names != expected:
            raise ValueError(f"model actuators {names} != {expected}")
        if timestep is not None:
            m.opt.timestep = timestep
        self.timestep_s = float(m.opt.timestep)
        self._dt_ns = round(self.timestep_s * 1e9)
        self._servo = np.arange(3)
        self._valve = np.arange(3, 3 + 3 * n).reshape(3, n)  # one cell actuator per chamber per gap
        self._stiffen = np.arange(3 + 3 * n, 3 + 5 * n).reshape(2, n)  # bending about x, about y
        psi = np.radians([ANGLE_DEG[c] for c in CHAMBERS])
        # Each chamber stiffens bending about x by its share sin²ψ and about y by cos²ψ (sums 1.5 → ×2/3).
        self._stiffen_w = np.array([np.sin(psi) ** 2, np.cos(psi) ** 2]) * (2.0 / 3.0)
        self._ten = np.array([m.tendon(n).id for n in TENDONS])
        self._tip = m.site("tip").id
        self._sponge = m.site("sponge_c").id
        sponge = m.geom("sponge").id
        self._sponge_reach = (float(m.geom_size[sponge, 1]), float(m.geom_size[sponge, 0]))  # face, side
        self._probe_mocap = int(m.body_mocapid[m.body("probe").id])
        self._probe_ten = np.array([m.tendon(n).id for n in ("probe_push", "probe_grip_x", "probe_grip_y")])
        self._push_k, self._grip_k, self._mu = (
            float(m.numeric(name).data[0]) for name in ("sponge_n_per_m", "grip_n_per_m", "plate_friction")
        )
        m.tendon_stiffness[self._probe_ten] = 0.0
        self.build = Build.draw(seed)
        self._apply(self.build)
        self.data = mujoco.MjData(m)
        self._steps = 0
        self._probe: _Probe | None = None
        self.tol = SettleTolerance()
        self._rest = self._settle_rest()
        self.reset()

    def _apply(self, b: Build) -> None:
        """Make the compiled design this build: scale its constants and move its ring holes."""
        m, n = self.model, GEOMETRY.segments
        servo = self._servo
        kp = b.line_stiffness_factor
        m.actuator_gainprm[servo, 0] *= kp
        m.actuator_biasprm[servo, 0] *= kp
        m.actuator_biasprm[servo, 1] *= kp
        # A line longer at 0° by δ: the winch's rest length grows by δ (biasprm[0] = k·L0, biasprm[1] = −k).
        m.actuator_biasprm[servo, 0] += m.actuator_biasprm[servo, 1] * -b.tendon_length_offset_m
        for i in range(3):
            cells = self._valve[i]
            m.actuator_gainprm[cells, :2] *= b.chamber_area_factor[i]
            m.actuator_forcerange[cells, 1] *= b.chamber_area_factor[i]
        m.actuator_gainprm[self._stiffen.ravel(), 1] *= b.elastomer_factor
        joints = [m.joint(f"d{k}_{a}").id for k in range(1, n + 1) for a in ("bx", "by", "ax")]
        m.jnt_stiffness[joints] *= b.elastomer_factor
        for k in range(n + 1):
            for t, name in enumerate(TENDONS):
                m.site_pos[m.site(f"d{k}_{name}").id, :2] += b.ring_offset_m[k, t]
        self._mu *= b.plate_friction_factor

    # -- state -----------------------------------------------------------------------------------------

    def _settle_rest(self) -> tuple[np.ndarray, np.ndarray]:
        """Let the module come to rest once with winches at 0° and chambers vented, so reset is a copy."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._settle()
        return d.qpos.copy(), d.act.copy()

    def reset(self) -> None:
        """Back to the settled rest: winches at 0°, chambers vented, probe parked, clock at 0."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = self._rest[0]
        d.act[:] = self._rest[1]
        d.ctrl[:] = 0.0
        self.probe_stop()
        self._steps = 0
        mujoco.mj_forward(m, d)

    def restore(self, state: np.ndarray) -> None:
        """Load a state taken with `snapshot()` (an equilibrium cache for sweeps); the probe is lifted."""
        self.probe_stop()
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        self._steps = round(self.data.time / self.timestep_s)
        mujoco.mj_forward(self.model, self.data)

    def snapshot(self) -> np.ndarray:
        """The integration state (time, qpos, qvel, act, mocap) and the set points as one array."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    # -- commands --------------------------------------------------------------------------------------

    def set_servo_deg(self, i: int, deg: float) -> None:
        """Winch angle set point of T1-T3 (0° wound, 90° = 2.7 cm released); the servo follows with a lag."""
        self.data.ctrl[self._servo[i]] = min(max(deg, 0.0), GEOMETRY.servo_max_deg)

    def set_pressure_bar(self, i: int, bar: float) -> None:
        """Valve set pressure of P1-P3 (bar gauge, clipped to the valve's 0-3 bar); the chamber lags it."""
        ctrl = self.data.ctrl
        ctrl[self._valve[i]] = min(max(bar, 0.0), GEOMETRY.valve_max_bar)
        set_bar = ctrl[self._valve[:, 0]]
        ctrl[self._stiffen[0]] = self._stiffen_w[0] @ set_bar
        ctrl[self._stiffen[1]] = self._stiffen_w[1] @ set_bar

    def set_actuation(self, servo_deg: np.ndarray, pressures_bar: np.ndarray) -> None:
        """All six set points at once (T1-T3 in degrees, P1-P3 in bar)."""
        for i in range(3):
            self.set_servo_deg(i, float(servo_deg[i]))
            self.set_pressure_bar(i, float(pressures_bar[i]))

    # -- time ------------------------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance n physics steps (one call into MuJoCo unless the probe is moving)."""
        if self._probe is None:
            mujoco.mj_step(self.model, self.data, n)
            self._steps += n
            return
        for _ in range(n):
            self._probe.place(self.data, self._probe_mocap, self._steps + 1)
            mujoco.mj_step(self.model, self.data)
            self._steps += 1
            self._slip()

    def advance_to(self, t_ns: int) -> None:
        """Step until the simulated clock reaches t_ns (whole steps; never steps backwards)."""
        n = t_ns // self._dt_ns - self._steps
        if n > 0:
            self.step(int(n))

    @property
    def time_ns(self) -> int:
        """Simulated time since reset: whole steps, so lockstep clocks never drift."""
        return self._steps * self._dt_ns

    def _settle(self) -> float:
        """Step in short chunks until joints are still and the lags have caught up; returns the time taken."""
        m, d, tol = self.model, self.data, self.tol
        chunk = max(1, round(0.01 / self.timestep_s))
        t0 = d.time
        while d.time - t0 < tol.max_s:
            mujoco.mj_step(m, d, chunk)
            self._steps += chunk
            if (
                np.abs(d.qvel).max() < tol.qvel
                and np.abs(d.act[self._servo] - d.ctrl[self._servo]).max() < tol.act_deg
                and np.abs(d.act[self._valve] - d.ctrl[self._valve]).max() < tol.act_bar
            ):
                break
        return d.time - t0

    def settle(self) -> float:
        """Run until the module is at rest under the current set points, at most `tol.max_s` simulated
        seconds (the probe must be idle); returns the simulated time it took."""
        if self._probe is not None:
            raise RuntimeError("settle() with the probe moving")
        return self._settle()

    def equilibrium_tip_mm(self, servo_deg: np.ndarray, pressures_bar: np.ndarray) -> np.ndarray:
        """Tip position at rest under these set points, from the current state with the lags skipped.

        The workspace sweep's fast path: the rest pose does not depend on the lags, so the servos and
        valves jump to their set points and only the structure has to come to rest.
        """
        self.set_actuation(servo_deg, pressures_bar)
        self.data.act[:] = self.data.ctrl
        self.settle()
        return self.tip_position_mm()

    # -- readings --------------------------------------------------------------------------------------

    def tip_position_mm(self) -> np.ndarray:
        """Centre of the tip plate (where the paper's tracker sits) in the module frame, mm.

        MuJoCo computes it at the start of the last step, so it lags by one timestep.
        """
        return self.data.site_xpos[self._tip] * 1e3

    def tip_axis(self) -> np.ndarray:
        """Unit normal of the tip plate (the module's axis at the tip)."""
        return self.data.site_xmat[self._tip].reshape(3, 3)[:, 2].copy()

    def present_servo_deg(self) -> np.ndarray:
        """Winch angles after the servo lag (deg), T1-T3."""
        return self.data.act[self._servo].copy()

    def present_pressure_bar(self) -> np.ndarray:
        """Chamber pressures after the valve lag (bar gauge), P1-P3."""
        return self.data.act[self._valve[:, 0]].copy()

    def tendon_tension_n(self) -> np.ndarray:
        """Line tension of T1-T3 (N, >= 0): the winch servos' load."""
        return -self.data.actuator_force[self._servo]

    def tendon_length_mm(self) -> np.ndarray:
        """Path length of T1-T3 through the disc rings (mm)."""
        return self.data.ten_length[self._ten] * 1e3

    # -- probe -----------------------------------------------------------------------------------------

    def probe_start(self, axis: str, depth_m: float = PROBE_DEPTH_M) -> None:
        """Bring the probe plate onto the sponge and start the slider-crank push of `depth_m`.

        axial: along the tip's axis toward the base; lateral: across it, back toward the base axis
        (along +x when the tip is straight).
        """
        if axis not in AXES:
            raise ValueError(f"probe axis {axis!r} not in {AXES}")
        if not 0.0 < depth_m <= STROKE_M:
            raise ValueError(f"probe depth {depth_m} m outside the {STROKE_M} m stroke")
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        normal = self.tip_axis()
        if axis == "axial":
            push = -normal
        else:
            offset = d.site_xpos[self._tip].copy()
            offset[2] = 0.0
            toward = -offset if np.linalg.norm(offset) * 1e3 > STRAIGHT_MM else np.array([1.0, 0.0, 0.0])
            push = toward - normal * (toward @ normal)
            push /= np.linalg.norm(push)
        reach = self._sponge_reach[0] if axis == "axial" else self._sponge_reach[1]
        origin = d.site_xpos[self._sponge] - push * reach
        self._probe = _Probe(origin, push, depth_m, self._steps, self.timestep_s)
        self._probe.place(d, self._probe_mocap, self._steps)
        mujoco.mj_forward(m, d)
        ids = self._probe_ten
        m.tendon_lengthspring[ids[0]] = (d.ten_length[ids[0]], 1e3)
        m.tendon_lengthspring[ids[1]] = d.ten_length[ids[1]]
        m.tendon_lengthspring[ids[2]] = d.ten_length[ids[2]]
        m.tendon_stiffness[ids[0]] = self._push_k
        m.tendon_stiffness[ids[1:]] = self._grip_k

    def _slip(self) -> None:
        """Coulomb friction at the plate: the sponge's shear spring holds up to μ·N, beyond that it slides."""
        m, d = self.model, self.data
        grip = self._probe_ten[1:]
        stretch = d.ten_length[grip] - m.tendon_lengthspring[grip, 0]
        shear = self._grip_k * np.hypot(*stretch)
        limit = self._mu * self.probe_force_n()
        if shear > limit:
            anchor = d.ten_length[grip] - stretch * (limit / shear)
            m.tendon_lengthspring[grip, 0] = anchor
            m.tendon_lengthspring[grip, 1] = anchor

    def probe_stop(self) -> None:
        """Lift the probe off: no force on the tip from then on."""
        self._probe = None
        self.model.tendon_stiffness[self._probe_ten] = 0.0
        self.data.mocap_pos[self._probe_mocap] = (0.0, 0.0, 1.0)

    @property
    def probe_done(self) -> bool:
        """Whether the probe has reached its depth (it then holds there)."""
        return self._probe is not None and self._steps >= self._probe.end_step

    def probe_force_n(self) -> float:
        """Load-cell force (N, >= 0): the sponge pressed between the probe plate and the tip."""
        if self._probe is None:
            return 0.0
        i = self._probe_ten[0]
        squeeze = self.model.tendon_lengthspring[i, 0] - self.data.ten_length[i]
        return float(self._push_k * max(squeeze, 0.0))

    def probe_displacement_mm(self) -> float:
        """Probe travel since it touched the sponge (mm)."""
        if self._probe is None:
            return 0.0
        return self._probe.travel(self._steps) * 1e3

    def probe_curve(self, axis: str, depth_m: float = PROBE_DEPTH_M) -> tuple[np.ndarray, np.ndarray]:
        """Run one push from the current (settled) pose; displacement (mm) and force (N) at every step."""
        self.probe_start(axis, depth_m)
        n = self._probe.end_step - self._steps
        x, f = np.empty(n + 1), np.empty(n + 1)
        x[0], f[0] = 0.0, 0.0
        for k in range(1, n + 1):
            self.step()
            x[k], f[k] = self.probe_displacement_mm(), self.probe_force_n()
        self.probe_stop()
        return x, f

    def stiffness_n_per_cm(self, servo_deg: np.ndarray, pressures_bar: np.ndarray, axis: str) -> float:
        """The paper's protocol from reset: come to rest under these set points (lags skipped, as in
        `equilibrium_tip_mm`), push the tip 1 cm with the slider-crank, force at 1 cm / 1 cm (N/cm)."""
        self.reset()
        self.equilibrium_tip_mm(servo_deg, pressures_bar)
        x, f = self.probe_curve(axis)
        return float(f[-1] / (x[-1] / 10.0))


class _Probe:
    """The slider-crank's stroke along a fixed line, x(t) = S/2 · (1 − cos(π t / T)), held at the depth.

    Times are in whole physics steps, so the stroke is the same whatever the caller's chunking.
    """

    def __init__(self, origin: np.ndarray, push: np.ndarray, depth: float, start_step: int, dt: float):
        self.origin = origin.copy()
        self.push = push.copy()
        self.quat = np.empty(4)
        mujoco.mju_quatZ2Vec(self.quat, push)
        self.depth = depth
        self.start_step = start_step
        self.dt = dt
        duration_s = float(np.arccos(1.0 - 2.0 * depth / STROKE_M) * STROKE_S / np.pi)
        self.end_step = start_step + int(np.ceil(duration_s / dt))

    def travel(self, step: int) -> float:
        """Plate travel (m) since contact at this step."""
        if step >= self.end_step:
            return self.depth
        t = max(step - self.start_step, 0) * self.dt
        return float(0.5 * STROKE_M * (1.0 - np.cos(np.pi * t / STROKE_S)))

    def place(self, d: mujoco.MjData, mocap: int, step: int) -> None:
        d.mocap_pos[mocap] = self.origin + self.push * self.travel(step)
        d.mocap_quat[mocap] = self.quat


@lru_cache(maxsize=4)
def _plant(seed: int) -> SoftArmPlant:
    return SoftArmPlant(seed)


def stiffness_n_per_cm(servo_deg: np.ndarray, pressures_bar: np.ndarray, axis: str, seed: int = 0) -> float:
    """The probe protocol on a shared plant of this seed (see `SoftArmPlant.stiffness_n_per_cm`)."""
    plant = _plant(seed)
    return plant.stiffness_n_per_cm(np.asarray(servo_deg, float), np.asarray(pressures_bar, float), axis)
