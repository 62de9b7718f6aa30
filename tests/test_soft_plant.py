"""The emulated distal module of seed 002: geometry, actuation, the probe, and the paper's trends.

The trend checks follow the stiffness protocol of V-B: for each base configuration, release the
tendons by 30° or 50°, inflate the chambers from 0.9 to 1.7 bar, push the tip 1 cm with the slider-crank
and take force / displacement (V-C). The workspace check is against constant-curvature kinematics of the
module itself (the paper's 29 × 27.6 × 20 cm is out of reach of a 150 mm module with 2.7 cm of tendon
release; see `test_workspace_is_the_modules_own`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from spinal.device_sim.rigs.soft_arm import workspace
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
from spinal.device_sim.rigs.soft_arm.plant import (
    STROKE_M,
    STROKE_S,
    Build,
    SoftArmPlant,
    stiffness_n_per_cm,
)

GEO = ModuleGeometry()
PHY = ModulePhysics()
CONFIGS = ("I", "II", "III")
RELEASES = (30.0, 50.0)
AXES = ("axial", "lateral")


def base_config(name: str, release_deg: float, bar: float) -> tuple[np.ndarray, np.ndarray]:
    """Seed 002 V-B: which tendons are released and which chambers inflated (others at 0° and 0 bar).

    I: T2 and T3 released, P1 between them inflated; II: T3 released, P1 and P2 either side of it
    inflated; III: all three of each.
    """
    servo = {"I": (0, release_deg, release_deg), "II": (0, 0, release_deg), "III": (release_deg,) * 3}[name]
    pressure = {"I": (bar, 0, 0), "II": (bar, bar, 0), "III": (bar,) * 3}[name]
    return np.array(servo, float), np.array(pressure, float)


@pytest.fixture(scope="module")
def plant() -> SoftArmPlant:
    return SoftArmPlant(seed=0)


@pytest.fixture(scope="module")
def fig7(plant: SoftArmPlant) -> dict[tuple[str, str, float, float], float]:
    """Stiffness (N/cm) for every configuration, release, axis, at 0.9 and 1.7 bar."""
    out = {}
    for name in CONFIGS:
        for rel in RELEASES:
            for axis in AXES:
                for bar in (0.9, 1.7):
                    out[name, axis, rel, bar] = plant.stiffness_n_per_cm(*base_config(name, rel, bar), axis)
    return out


def test_shipped_model_is_the_builders_output() -> None:
    assert MODEL_PATH.read_text() == build_mjcf()


def test_geometry_is_the_papers() -> None:
    """The design as shipped (a seed's build moves it by its tolerances: `test_a_seed_is_one_build`)."""
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # the unloaded, straight module
    assert [m.body(f"d{k}").pos[2] for k in range(1, 16)] == [pytest.approx(0.010)] * 15
    for name in TENDONS:
        assert d.ten_length[m.tendon(name).id] == pytest.approx(0.150)
    for k in (0, 7, 15):
        for name, angle in ANGLE_DEG.items():
            xyz = m.site(f"d{k}_{name}").pos
            assert math.hypot(xyz[0], xyz[1]) == pytest.approx(0.030)
            assert math.degrees(math.atan2(xyz[1], xyz[0])) % 360 == pytest.approx(angle, abs=1e-6)
    around = sorted(ANGLE_DEG, key=ANGLE_DEG.get)
    assert [n[0] for n in around] == ["P", "T"] * 3  # alternating every 60°
    module = sum(m.body_mass[m.body(f"d{k}").id] for k in range(1, 16))
    assert module - PHY.sponge_mass_kg == pytest.approx(GEO.module_mass_kg)


def test_winch_releases_three_millimetres_per_ten_degrees(plant: SoftArmPlant) -> None:
    lengths = []
    for deg in (0.0, 30.0):
        plant.reset()
        plant.equilibrium_tip_mm(np.full(3, deg), np.full(3, 1.3))
        assert (plant.tendon_tension_n() > 0.1).all()  # the chambers keep the lines taut
        lengths.append(plant.tendon_length_mm())
    # 9 mm, less the line's stretch under the tension change (a fraction of a millimetre at 1000 N/m).
    assert lengths[1] - lengths[0] == pytest.approx(np.full(3, 9.0), abs=0.5)


def test_chamber_pressure_is_pressure_times_area(plant: SoftArmPlant) -> None:
    m, d = plant.model, mujoco.MjData(plant.model)
    i = CHAMBERS.index("P1")
    d.act[plant._valve[i]] = 1.0  # 1 bar in P1, everything else vented, module straight and unstretched
    d.act[:3] = GEO.servo_max_deg  # lines slack
    mujoco.mj_forward(m, d)
    area = math.pi * PHY.bore_radius_m**2
    for k in (1, 8, 15):
        ax, by = m.joint(f"d{k}_ax").dofadr[0], m.joint(f"d{k}_by").dofadr[0]
        built = area * plant.build.chamber_area_factor[i]  # this build's bore
        assert d.qfrc_actuator[ax] == pytest.approx(1e5 * built)  # force on the gap: p × A
        assert d.qfrc_actuator[by] == pytest.approx(-0.030 * 1e5 * built)  # moment: p × A × lever


def test_valve_and_servo_lags_are_first_order(plant: SoftArmPlant) -> None:
    plant.reset()
    plant.set_pressure_bar(1, 1.5)
    plant.set_servo_deg(2, 60.0)
    plant.step(round(PHY.valve_tau_s / plant.timestep_s))
    assert plant.present_pressure_bar()[1] == pytest.approx(1.5 * (1 - math.exp(-1)), rel=1e-6)
    plant.step(round((PHY.servo_tau_s - PHY.valve_tau_s) / plant.timestep_s))
    assert plant.present_servo_deg()[2] == pytest.approx(60.0 * (1 - math.exp(-1)), rel=1e-6)
    plant.set_pressure_bar(0, 9.0)
    plant.set_servo_deg(0, 200.0)
    assert plant.data.ctrl[plant._valve[0, 0]] == GEO.valve_max_bar
    assert plant.data.ctrl[0] == GEO.servo_max_deg


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("release", RELEASES)
@pytest.mark.parametrize("name", CONFIGS)
def test_stiffness_rises_with_pressure(fig7: dict, name: str, release: float, axis: str) -> None:
    """V-B: "pressurizing the chambers for a given tendon actuation results in an increase in stiffness"."""
    assert fig7[name, axis, release, 1.7] > 1.15 * fig7[name, axis, release, 0.9]


@pytest.mark.parametrize("name", CONFIGS)
def test_larger_release_is_softer(fig7: dict, name: str) -> None:
    """V-B: at 50° "the actual force values are overall lower" than at 30°."""
    for bar in (0.9, 1.7):
        assert fig7[name, "axial", 50.0, bar] < fig7[name, "axial", 30.0, bar]
    assert fig7[name, "lateral", 50.0, 0.9] < fig7[name, "lateral", 30.0, 0.9]


def test_stiffness_is_of_the_papers_order(fig7: dict) -> None:
    """VI: the overall range is 0.3 to 7.2 N/cm."""
    values = np.array(list(fig7.values()))
    assert 0.15 < values.min() < 0.6
    assert 3.6 < values.max() < 14.4
    assert values.max() / values.min() > 8


def test_probe_follows_the_slider_crank_and_reads_the_sponge(plant: SoftArmPlant) -> None:
    plant.reset()
    plant.set_actuation(np.full(3, 30.0), np.full(3, 1.3))
    plant.settle()
    assert plant.probe_force_n() == 0.0
    plant.probe_start("axial", depth_m=STROKE_M)
    steps = round(STROKE_S / plant.timestep_s)
    plant.step(steps // 2)
    assert plant.probe_displacement_mm() == pytest.approx(15.0)  # half the time, half the stroke
    force_half = plant.probe_force_n()
    plant.step(steps - steps // 2)
    assert plant.probe_done
    assert plant.probe_displacement_mm() == pytest.approx(30.0)
    assert plant.probe_force_n() > force_half > 0.0
    plant.probe_stop()
    assert plant.probe_force_n() == 0.0
    with pytest.raises(ValueError, match="axis"):
        plant.probe_start("diagonal")
    with pytest.raises(ValueError, match="stroke"):
        plant.probe_start("axial", depth_m=0.04)


def test_one_centimetre_takes_the_cranks_time(plant: SoftArmPlant) -> None:
    plant.reset()
    plant.settle()
    x, f = plant.probe_curve("lateral")
    duration = (len(x) - 1) * plant.timestep_s
    assert duration == pytest.approx(math.acos(1 - 2 / 3) * STROKE_S / math.pi, abs=plant.timestep_s)
    assert x[-1] == pytest.approx(10.0)
    assert (np.diff(x) >= 0).all() and f[-1] > 0.0


def test_clock_is_whole_steps(plant: SoftArmPlant) -> None:
    plant.reset()
    dt_ns = round(plant.timestep_s * 1e9)
    plant.advance_to(20_000_000 + dt_ns // 2)
    assert plant.time_ns == 20_000_000
    plant.advance_to(10_000_000)  # never backwards
    assert plant.time_ns == 20_000_000


def test_snapshot_restores_exactly(plant: SoftArmPlant) -> None:
    plant.reset()
    plant.set_actuation(np.array([10.0, 40.0, 70.0]), np.array([1.7, 0.9, 1.3]))
    plant.step(50)
    state = plant.snapshot()
    plant.step(100)
    after = plant.tip_position_mm().copy()
    plant.restore(state)
    plant.step(100)
    assert np.array_equal(plant.tip_position_mm(), after)


def run_script(seed: int) -> np.ndarray:
    """A short session: lags, a bend, a probe; every reading concatenated."""
    plant = SoftArmPlant(seed=seed)
    plant.set_actuation(np.array([0.0, 50.0, 50.0]), np.array([1.5, 0.0, 0.0]))
    plant.step(200)
    tip = plant.tip_position_mm().copy()
    x, f = plant.probe_curve("axial")
    return np.concatenate([tip, plant.tendon_tension_n(), x, f, plant.build.tendon_length_offset_m])


def test_a_seed_is_one_build() -> None:
    """Each emulator seed draws one module from the documented tolerances (BuildSpread), and the plant is
    that module: its bores, lines, elastomer, ring holes and frictions, not the design's."""
    design = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    builds = [Build.draw(seed) for seed in range(400)]
    spread = BuildSpread()
    bore = 2 * PHY.bore_radius_m
    area_sd = np.std([b.chamber_area_factor for b in builds])
    assert area_sd == pytest.approx(2 * spread.bore_diameter_sd_m / bore, rel=0.15)
    assert np.std([b.tendon_length_offset_m for b in builds]) == pytest.approx(
        spread.tendon_length_sd_m, rel=0.1
    )
    assert np.std([b.elastomer_factor for b in builds]) == pytest.approx(
        spread.elastomer_modulus_sd, rel=0.15
    )
    assert np.std([b.ring_offset_m for b in builds]) == pytest.approx(spread.ring_position_sd_m, rel=0.05)
    plant = SoftArmPlant(seed=3)
    b = plant.build
    assert b.summary() == Build.draw(3).summary() and b.summary() != Build.draw(4).summary()
    m = plant.model
    cell = plant._valve[1, 4]
    assert m.actuator_gainprm[cell, 0] == pytest.approx(
        design.actuator_gainprm[cell, 0] * b.chamber_area_factor[1]
    )
    hinge = m.joint("d7_bx").id
    assert m.jnt_stiffness[hinge] == pytest.approx(design.jnt_stiffness[hinge] * b.elastomer_factor)
    ring = m.site("d9_T2").id
    assert m.site_pos[ring, :2] == pytest.approx(design.site_pos[ring, :2] + b.ring_offset_m[9, 1])
    assert plant._mu == pytest.approx(PHY.plate_friction * b.plate_friction_factor)
    assert m.actuator_biasprm[0, 1] == pytest.approx(
        design.actuator_biasprm[0, 1] * b.line_stiffness_factor[0]
    )


def test_same_seed_same_results() -> None:
    a, b, c = run_script(7), run_script(7), run_script(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_rest_pose_fast_path_is_the_rest_pose(plant: SoftArmPlant) -> None:
    servo, pressure = np.array([90.0, 0.0, 45.0]), np.array([1.7, 0.9, 1.3])
    plant.reset()
    fast = plant.equilibrium_tip_mm(servo, pressure).copy()
    plant.reset()
    plant.set_actuation(servo, pressure)
    plant.step(round(3.0 / plant.timestep_s))  # lags and all, left alone for 3 s
    assert np.linalg.norm(plant.tip_position_mm() - fast) < 0.1


def test_snake_order_visits_each_point_once_by_single_steps() -> None:
    order = workspace.snake_order()
    assert order.shape == (6**6, 6)
    assert len(np.unique(order, axis=0)) == 6**6
    steps = np.abs(np.diff(order, axis=0))
    assert (steps.sum(axis=1) == 1).all()


def cc_tip_mm(lengths_mm: np.ndarray, radius_mm: float = 30.0) -> np.ndarray:
    """Constant-curvature kinematics: the tip from the three tendon path lengths alone."""
    psi = np.radians([ANGLE_DEG[t] for t in TENDONS])
    a, b = -(2 / (3 * radius_mm)) * np.array([lengths_mm @ np.cos(psi), lengths_mm @ np.sin(psi)])
    theta, phi, arc = math.hypot(a, b), math.atan2(b, a), lengths_mm.mean()
    if theta < 1e-9:
        return np.array([0.0, 0.0, arc])
    rho = arc / theta
    side = rho * (1 - math.cos(theta))
    return np.array([side * math.cos(phi), side * math.sin(phi), rho * math.sin(theta)])


def test_workspace_is_the_modules_own(plant: SoftArmPlant) -> None:
    """The grid's corners and midpoints (3⁶ points): the module bends with constant curvature (II), and its
    reach is what its 2.7 cm of tendon release allows, not the paper's 29 × 27.6 × 20 cm.

    A constant-curvature arc no longer than 150 + 27 mm reaches at most 0.724 × 177 mm sideways (at a 133°
    bend) and never above its length: 25.6 cm across, 17.7 cm deep, even before the tendons limit the bend.
    """
    order = workspace.snake_order(levels=3)
    servo, pressure = np.linspace(0, 90, 3)[order[:, :3]], np.linspace(0.9, 1.7, 3)[order[:, 3:]]
    tips, cc, commanded = [], [], []
    plant.reset()
    for s, p in zip(servo, pressure, strict=True):
        tips.append(plant.equilibrium_tip_mm(s, p).copy())
        cc.append(cc_tip_mm(plant.tendon_length_mm()))
        commanded.append(cc_tip_mm(150.0 + 0.3 * s))
    tips, cc, commanded = np.array(tips), np.array(cc), np.array(commanded)
    assert np.linalg.norm(tips - cc, axis=1).max() < 2.0
    size = workspace.extent_mm(tips)
    # Elongation: the release itself (27 mm) less what pressure cannot push out.
    assert 20.0 < size[2] < 30.0
    # Bending: below what fully taut tendons at their commanded lengths would allow, but of that order.
    bound = workspace.extent_mm(commanded)
    assert (size[:2] < bound[:2]).all() and (size[:2] > 0.5 * bound[:2]).all()
    assert (size < np.array([290.0, 276.0, 200.0]) / 3).all()


def test_module_level_helper_matches_the_method() -> None:
    servo, pressure = base_config("II", 50.0, 1.3)
    own = SoftArmPlant(0).stiffness_n_per_cm(servo, pressure, "axial")
    assert stiffness_n_per_cm(servo, pressure, "axial") == own
