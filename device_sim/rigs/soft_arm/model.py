"""The distal module of the bathing manipulator (seed 002: "a soft hybrid-actuated manipulator for
assistive bathing", Section II) as MJCF: geometry and physical constants in one place, written out to
`models/soft_arm.xml` by `python -m spinal.device_sim.rigs.soft_arm.model`.

Frame (the module's): the base plate's centre is the origin and z runs from the base to the tip. The
module hangs from its base, as the distal segment of the bathing arm does, so gravity points along +z.
Around the 30 mm circle the actuators alternate every 60°: P1 0°, T3 60°, P2 120°, T1 180°, P3 240°,
T2 300° (T2 and T3 flank P1, T3 lies between P1 and P2, as in the paper's Fig. 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

MODEL_PATH = Path(__file__).with_name("models") / "soft_arm.xml"

TENDONS: tuple[str, ...] = ("T1", "T2", "T3")
CHAMBERS: tuple[str, ...] = ("P1", "P2", "P3")
ANGLE_DEG: dict[str, float] = {"P1": 0.0, "T3": 60.0, "P2": 120.0, "T1": 180.0, "P3": 240.0, "T2": 300.0}
PROBE_LEVER_M = 1.0  # the probe springs' far ends: this far out, the plate's push stays along its own axis


@dataclass(frozen=True)
class ModuleGeometry:
    """What the paper gives: 150 mm between the acrylic plates, a reinforcement layer every 10 mm, actuators
    on r = 30 mm, about 120 g with water and soap, 10° of winch = 0.3 cm of tendon, valves rated 0–3 bar."""

    segments: int = 15
    segment_m: float = 0.010
    radius_m: float = 0.030
    disc_radius_m: float = 0.038
    module_mass_kg: float = 0.120
    tip_plate_mass_kg: float = 0.008
    release_m_per_deg: float = 0.003 / 10.0
    servo_max_deg: float = 90.0
    valve_max_bar: float = 3.0


@dataclass(frozen=True)
class ModulePhysics:
    """Our values where the paper is silent. The elastic constants are calibrated so that the probe lands in
    the paper's 0.3–7.2 N/cm with its trends (bench/soft_plant_stiffness.py prints them); the rest are
    part data."""

    bore_radius_m: float = 0.0022  # chamber bore inside the ~10 mm actuator: pressure area π r² = 15.2 mm²
    cell_reach_m: float = 0.005  # a 10 mm cell's pushing area falls to 0 at this elongation (bulge flattens)
    pressure_bending_nm_per_rad_bar: float = 0.2  # inflated-chamber bending stiffness per bar (module)
    axial_n_per_m: float = 50.0  # elastomer, whole module, chambers vented
    bending_nm_per_rad: float = 0.05  # elastomer, whole module, chambers vented
    axial_damping: float = 3.0  # N·s/m, whole module: near-critical for the 120 g module
    bending_damping: float = 0.02  # N·m·s/rad, whole module
    hinge_armature: float = 2e-5  # keeps the disc-scale modes below 1/dt at the 2 ms step
    slide_armature: float = 0.002
    line_n_per_m: float = 1000.0  # ~150 mm of 0.5 mm nylon line (EA ≈ 400 N) with winch compliance
    line_damping: float = 20.0
    winch_max_n: float = 63.0  # HS-785HB, 11 kg·cm on the 17.2 mm drum that 0.3 mm per degree implies
    servo_tau_s: float = 0.10  # first-order stand-in for the winch's ~0.4 s per 90°
    valve_tau_s: float = 0.05  # proportional valve and tubing
    sponge_radius_m: float = 0.035
    sponge_thickness_m: float = 0.020
    sponge_mass_kg: float = 0.005
    sponge_n_per_m: float = 2000.0  # polyurethane bath sponge under the probe plate
    grip_n_per_m: float = 500.0  # the sponge's shear stiffness while the plate holds it
    plate_friction: float = 0.6  # sponge on the acrylic plate: the grip slips beyond μ·N
    timestep_s: float = 0.002


@dataclass(frozen=True)
class BuildSpread:
    """Manufacturing tolerances of one module, as standard deviations (ours: the paper gives none but the
    tilt of its Fig. 6). Each emulator seed is one build drawn from them: what a lab's second module is.
    A tolerance written ±t is taken as 3σ. The lines' friction in their rings is not modelled: MuJoCo's
    tendon friction also holds a slack line, so it would add to the probe's force after the lines slacken
    (about 0.5 N/cm at 0.2 N of friction)."""

    tendon_length_sd_m: float = 0.0003  # a line tied to length at 0° of winch: the tilt of Fig. 6
    bore_diameter_sd_m: float = 0.00005  # each chamber's moulded 4.4 mm bore, ±0.15 mm: its p·A
    elastomer_modulus_sd: float = 0.05  # silicone cure batch to batch: axial, bending, pressure stiffening
    line_stiffness_sd: float = 0.05  # each line and its winch mount
    ring_position_sd_m: float = 0.00005  # each laser-cut ring hole, ±0.15 mm in x and y: the tendons' path
    plate_friction_sd: float = 0.05  # the sponge on the probe's plate (μ)


def _fmt(*values: float) -> str:
    return " ".join(f"{0.0 if abs(v) < 1e-12 else v:.10g}" for v in values)


def _ring_sites(prefix: str, radius: float) -> list[str]:
    """The tendon rings and chamber centres on one disc."""
    out = []
    for name in (*TENDONS, *CHAMBERS):
        a = math.radians(ANGLE_DEG[name])
        pos = _fmt(radius * math.cos(a), radius * math.sin(a), 0)
        out.append(f'<site name="{prefix}_{name}" pos="{pos}"/>')
    return out


_HEADER = """<!-- Generated by `python -m spinal.device_sim.rigs.soft_arm.model`: edit model.py, not this.

  Distal module of seed 002 II: {n} discs {h:g} mm apart ({length:g} mm), actuators on r = {r:g} mm; the
  module hangs from its base (module frame: z from base to tip, gravity +z).
  Each disc hangs on the one below by two bending hinges about the gap's middle and an axial slide; the
  joint springs in series give the vented module {k_ax:g} N/m axially and {k_b:g} N·m/rad in bending.
  Tendons T1-T3 are spatial tendons threaded through a ring site on every disc. Their winches are
  position servos on tendon length that can only pull: ctrl is the winch angle (deg), act the angle
  behind the servo lag, force = k (L0 + {mm_deg:g} mm/deg · act - L) - c dL/dt, clipped to [-{f_max:g}, 0] N.
  Chamber Pi is {n} cells, one per gap: fixed tendon Pi_k is that cell's length change (the slide plus
  the chamber's offset times the two hinge angles), so its actuator's force p·A is pressure × area
  acting on the two discs as a force and a moment, exactly the gas's virtual work p·dV. The gain falls
  with the cell's stretch, A(1 - e/{reach_mm:g} mm): the cell's bulge flattens as it lengthens, which gives
  each cell a stiffness proportional to pressure. stiffen_bx/by_k add the inflated chambers' bending
  stiffness, {beta:g} N·m/rad per bar over the module; their ctrl is the chambers' pressure weighted by
  their lever (the plant sets it). ctrl of all pressure actuators is the valve set point (bar gauge), act
  the chamber pressure behind the valve lag.
  The probe is a mocap body: the slider-crank is not back-drivable. The sponge between its plate and the
  tip is probe_push, a one-sided spring (deadband above the contact length); the plate's frictional grip
  is probe_grip_x/y. All three have stiffness 0 until the plant starts a probe.
-->"""


def _joints_and_body(k: int, n: int, geo: ModuleGeometry, phy: ModulePhysics, indent: str) -> list[str]:
    disc_mass = (geo.module_mass_kg - geo.tip_plate_mass_kg) / n
    lines = [
        f'{indent}<body name="d{k}" pos="0 0 {geo.segment_m:g}">',
        f'{indent}  <joint name="d{k}_bx" class="bend" axis="1 0 0"/>',
        f'{indent}  <joint name="d{k}_by" class="bend" axis="0 1 0"/>',
        f'{indent}  <joint name="d{k}_ax" class="axial"/>',
        f'{indent}  <geom name="d{k}" type="cylinder" size="{geo.disc_radius_m:g} 0.001" '
        f'mass="{disc_mass:.6g}"/>',
        *(f"{indent}  {s}" for s in _ring_sites(f"d{k}", geo.radius_m)),
    ]
    if k == n:
        t = phy.sponge_thickness_m
        lines += [
            f'{indent}  <geom name="tip_plate" type="cylinder" size="0.045 0.002" pos="0 0 0.002" '
            f'mass="{geo.tip_plate_mass_kg:g}" rgba="0.7 0.8 0.9 0.6"/>',
            f'{indent}  <site name="tip" pos="0 0 0"/>',
            f'{indent}  <geom name="sponge" type="cylinder" size="{phy.sponge_radius_m:g} {t / 2:g}" '
            f'pos="0 0 {0.004 + t / 2:g}" mass="{phy.sponge_mass_kg:g}" rgba="0.95 0.85 0.3 1"/>',
            f'{indent}  <site name="sponge_c" pos="0 0 {0.004 + t / 2:g}"/>',
        ]
    return lines


def _tendons(geo: ModuleGeometry) -> list[str]:
    n = geo.segments
    lines = ["  <tendon>"]
    for name in TENDONS:
        rings = [f'      <site site="d{k}_{name}"/>' for k in range(n + 1)]
        lines += [f'    <spatial name="{name}">', *rings, "    </spatial>"]
    for name in CHAMBERS:
        a = math.radians(ANGLE_DEG[name])
        x, y = geo.radius_m * math.cos(a), geo.radius_m * math.sin(a)
        for k in range(1, n + 1):
            lines += [
                f'    <fixed name="{name}_{k}">',
                f'      <joint joint="d{k}_ax" coef="1"/>',
                f'      <joint joint="d{k}_bx" coef="{_fmt(y)}"/>',
                f'      <joint joint="d{k}_by" coef="{_fmt(-x)}"/>',
                "    </fixed>",
            ]
    rest = _fmt(PROBE_LEVER_M, PROBE_LEVER_M)
    for name, site in (("push", "probe_back"), ("grip_x", "probe_side_x"), ("grip_y", "probe_side_y")):
        lines += [
            f'    <spatial name="probe_{name}" stiffness="0" springlength="{rest}">',
            f'      <site site="{site}"/>',
            '      <site site="sponge_c"/>',
            "    </spatial>",
        ]
    return [*lines, "  </tendon>"]


def _actuators(geo: ModuleGeometry, phy: ModulePhysics) -> list[str]:
    n = geo.segments
    kp, kv = phy.line_n_per_m, phy.line_damping
    length = n * geo.segment_m
    lines = ["  <actuator>"]
    for name in TENDONS:
        lines.append(
            f'    <general name="{name}" tendon="{name}" dyntype="filterexact" dynprm="{phy.servo_tau_s:g}" '
            f'gainprm="{kp * geo.release_m_per_deg:.6g}" biastype="affine" '
            f'biasprm="{_fmt(kp * length, -kp, -kv)}" ctrlrange="0 {geo.servo_max_deg:g}" '
            f'forcerange="{-phy.winch_max_n:g} 0"/>'
        )
    g = math.pi * phy.bore_radius_m**2 * 1e5  # N per bar
    for name in CHAMBERS:
        for k in range(1, n + 1):
            lines.append(
                f'    <general name="{name}_{k}" tendon="{name}_{k}" dyntype="filterexact" '
                f'dynprm="{phy.valve_tau_s:g}" gaintype="affine" '
                f'gainprm="{_fmt(g, -g / phy.cell_reach_m, 0)}" '
                f'ctrlrange="0 {geo.valve_max_bar:g}" forcerange="0 {g * geo.valve_max_bar:.6g}"/>'
            )
    beta = phy.pressure_bending_nm_per_rad_bar * n
    for axis in ("bx", "by"):
        for k in range(1, n + 1):
            lines.append(
                f'    <general name="stiffen_{axis}_{k}" joint="d{k}_{axis}" dyntype="filterexact" '
                f'dynprm="{phy.valve_tau_s:g}" gaintype="affine" gainprm="{_fmt(0, -beta, 0)}" '
                f'ctrlrange="0 {geo.valve_max_bar:g}"/>'
            )
    return [*lines, "  </actuator>"]


def build_mjcf(geo: ModuleGeometry = ModuleGeometry(), phy: ModulePhysics = ModulePhysics()) -> str:
    """The MJCF text of the module; deterministic, so the shipped file can be checked against it."""
    n, h = geo.segments, geo.segment_m
    header = _HEADER.format(
        n=n, h=h * 1e3, length=n * h * 1e3, r=geo.radius_m * 1e3, k_ax=phy.axial_n_per_m,
        k_b=phy.bending_nm_per_rad, mm_deg=geo.release_m_per_deg * 1e3, f_max=phy.winch_max_n,
        reach_mm=phy.cell_reach_m * 1e3, beta=phy.pressure_bending_nm_per_rad_bar,
    )  # fmt: skip
    lines = [
        header,
        '<mujoco model="soft_arm_distal_module">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{phy.timestep_s:g}" integrator="implicitfast" gravity="0 0 9.81">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <default>",
        '    <geom contype="0" conaffinity="0" rgba="0.9 0.85 0.75 1"/>',
        '    <site size="0.0015" rgba="0.2 0.2 0.9 1"/>',
        '    <tendon width="0.0008" rgba="0.8 0.2 0.2 1"/>',
        '    <default class="bend">',
        f'      <joint type="hinge" pos="0 0 {-h / 2:g}" stiffness="{phy.bending_nm_per_rad * n:.6g}" '
        f'damping="{phy.bending_damping * n:.6g}" armature="{phy.hinge_armature:g}" range="-0.35 0.35"/>',
        "    </default>",
        '    <default class="axial">',
        f'      <joint type="slide" axis="0 0 1" stiffness="{phy.axial_n_per_m * n:.6g}" '
        f'damping="{phy.axial_damping * n:.6g}" armature="{phy.slide_armature:g}" range="-0.004 0.006"/>',
        "    </default>",
        "  </default>",
        "  <custom>",
        f'    <numeric name="sponge_n_per_m" data="{phy.sponge_n_per_m:g}"/>',
        f'    <numeric name="grip_n_per_m" data="{phy.grip_n_per_m:g}"/>',
        f'    <numeric name="plate_friction" data="{phy.plate_friction:g}"/>',
        "  </custom>",
        "  <worldbody>",
        '    <geom name="base_plate" type="cylinder" size="0.045 0.003" pos="0 0 -0.003" '
        'rgba="0.7 0.8 0.9 0.6"/>',
        *("    " + s for s in _ring_sites("d0", geo.radius_m)),
    ]
    indent = "    "
    for k in range(1, n + 1):
        lines += _joints_and_body(k, n, geo, phy, indent)
        indent += "  "
    for _ in range(n):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lever = PROBE_LEVER_M
    lines += [
        '    <body name="probe" mocap="true" pos="0 0 1">',
        '      <geom name="probe_plate" type="box" size="0.02 0.02 0.004" pos="0 0 -0.004" '
        'rgba="0.4 0.4 0.4 1"/>',
        f'      <site name="probe_back" pos="0 0 {-lever:g}"/>',
        f'      <site name="probe_side_x" pos="{-lever:g} 0 0"/>',
        f'      <site name="probe_side_y" pos="0 {-lever:g} 0"/>',
        "    </body>",
        "  </worldbody>",
        *_tendons(geo),
        *_actuators(geo, phy),
        "</mujoco>",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    """Write the shipped model file from the constants above."""
    MODEL_PATH.write_text(build_mjcf())


if __name__ == "__main__":
    main()
