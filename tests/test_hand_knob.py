"""The emulated hand of seed 001 tasks 2–4: the thumb's eight tendons, the dimmer knob, its task-board
frame on the wire, the 14-tendon config on two buses, and the knob demonstration."""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from pathlib import Path

import cantools
import mujoco
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from spinal.device_sim.episode import run_episode
from spinal.device_sim.rigs.finger.hand_demonstration import knob_demonstration
from spinal.device_sim.rigs.finger.hand_plant import TENDONS, THUMB_TENDONS, HandPlant
from spinal.device_sim.rigs.finger.plant import TENSION_FLOOR_N, TENSION_PER_MA_N, FingerPlant
from spinal.firmware_host.config import ConfigError, load_config, parse_config
from spinal.firmware_host.daemon import DaemonError, check_bus_loads
from spinal.firmware_host.protocols.cansimple import DecodeError, DecodeFault
from spinal.firmware_host.rigs.finger import task_board as tb

ROOT = Path(__file__).resolve().parents[1]
HAND = ROOT / "configs" / "hand.toml"
TASK_DB = cantools.database.load_file(Path(tb.__file__).with_name("task_board.dbc"))
STEPS_PER_TICK = 2


# --- Knob_Angle on the wire ---------------------------------------------------------------------------


def test_knob_angle_known_answer() -> None:
    # id = node 63 << 5 | cmd 1 = 0x7E1; payload f32 LE 0.5 = 00 00 00 3F, u32 LE 7.
    arb_id, payload = tb.encode_knob_angle(0.5, 7)
    assert arb_id == 0x7E1 == tb.KNOB_ANGLE_ID
    assert payload == bytes.fromhex("0000003f07000000")
    assert tb.decode_knob_angle(payload) == tb.KnobAngle(0.5, 7)
    assert tb.encode_knob_angle(-1.0, 2**32 + 3)[1] == struct.pack("<fI", -1.0, 3)  # the counter wraps


@given(angle=st.floats(-10.0, 10.0, width=32), counter=st.integers(0, 2**32 - 1))
def test_knob_angle_against_the_dbc_both_ways(angle: float, counter: int) -> None:
    message = TASK_DB.get_message_by_name("Knob_Angle")
    arb_id, payload = tb.encode_knob_angle(angle, counter)
    assert arb_id == message.frame_id
    assert TASK_DB.decode_message(arb_id, payload) == {"Angle": angle, "Sample_Counter": counter}
    ours = tb.decode_knob_angle(message.encode({"Angle": angle, "Sample_Counter": counter}))
    assert ours == tb.KnobAngle(angle, counter)


@given(st.binary(max_size=16))
def test_knob_angle_decoder_never_raises(data: bytes) -> None:
    result = tb.decode_knob_angle(data)
    assert isinstance(result, tb.KnobAngle | DecodeError)
    if len(data) != 8:
        assert isinstance(result, DecodeError) and result.reason == DecodeFault.WRONG_LENGTH


def test_knob_angle_refuses_non_finite() -> None:
    result = tb.decode_knob_angle(struct.pack("<fI", math.nan, 1))
    assert isinstance(result, DecodeError) and result.reason == DecodeFault.NON_FINITE
    assert isinstance(tb.decode_knob_angle("x"), DecodeError)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        tb.encode_knob_angle(math.inf, 0)


# --- The 14-tendon config -----------------------------------------------------------------------------


def test_hand_config_spreads_fourteen_tendons_over_two_buses_within_budget() -> None:
    cfg = load_config(HAND)
    spec = cfg.rig()
    assert spec.names == TENDONS and len(spec.names) == 14
    assert spec.task_sensor == "knob" and spec.emulator_section()["model"] == "hand"
    loads = {load.bus: load for load in check_bus_loads(cfg)}
    # 450 frames/s per tendon (torque, encoder 200 Hz; heartbeat 50 Hz); the knob's 200 Hz on can0.
    assert loads["can0"].frames_per_s == 6 * 450 + 200
    assert loads["can1"].frames_per_s == 8 * 450
    assert max(load.share for load in loads.values()) < 0.7


def test_fourteen_tendons_on_one_bus_are_refused_by_the_bus_load_check() -> None:
    import tomllib

    raw = tomllib.loads(HAND.read_text())
    raw["bus"] = raw["bus"][:1]
    raw["tendons"] = {name: {**t, "bus": "can0"} for name, t in raw["tendons"].items()}
    cfg = parse_config(raw, HAND.parent)
    with pytest.raises(DaemonError, match="above the allowed 70%"):
        check_bus_loads(cfg)


def test_a_task_board_that_does_not_match_the_emulated_model_is_refused() -> None:
    import tomllib

    raw = tomllib.loads(HAND.read_text())
    raw["task_board"]["sensor"] = "switch"
    with pytest.raises(ConfigError, match="reads the knob"):
        parse_config(raw, HAND.parent)


# --- The plant: thumb, knob -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hand() -> HandPlant:
    return HandPlant()


def _moment_arms(plant: HandPlant) -> dict[tuple[str, str], float]:
    """r = −∂L/∂q (m) at the start pose: positive means pulling the tendon turns the joint positive."""
    m = plant.model
    d = mujoco.MjData(m)
    d.qpos[:] = plant.data.qpos
    mujoco.mj_fwdPosition(m, d)
    base = d.ten_length.copy()
    arms = {}
    for j in ("CMC_abd", "CMC_flex", "TMCP", "TIP"):
        q = d.qpos.copy()
        d.qpos[m.jnt_qposadr[m.joint(j).id]] += 1e-6
        mujoco.mj_fwdPosition(m, d)
        for i, t in enumerate(TENDONS):
            arms[(t, j)] = -(d.ten_length[i] - base[i]) / 1e-6
        d.qpos[:] = q
    return arms


def test_the_thumbs_eight_tendons_flex_extend_abduct_and_adduct(hand: HandPlant) -> None:
    arms = _moment_arms(hand)
    mm = 1e-3
    for flexor in ("FPL", "FPB"):
        assert arms[(flexor, "CMC_flex")] > 5 * mm and arms[(flexor, "TMCP")] > 5 * mm
    for extensor in ("EPL", "EPB"):
        assert arms[(extensor, "CMC_flex")] < -5 * mm and arms[(extensor, "TMCP")] < -5 * mm
    assert arms[("FPL", "TIP")] > 5 * mm and arms[("EPL", "TIP")] < -5 * mm  # only the long ones reach IP
    assert abs(arms[("FPB", "TIP")]) < 1e-6 and abs(arms[("EPB", "TIP")]) < 1e-6
    for abductor in ("APL", "APB"):
        assert arms[(abductor, "CMC_abd")] > 5 * mm
    assert arms[("ADP", "CMC_abd")] < -5 * mm and arms[("OPP", "CMC_abd")] < -5 * mm
    assert arms[("OPP", "CMC_flex")] > 5 * mm  # opposition: flexes and adducts the metacarpal
    for t in TENDONS[:6]:  # the index's tendons do not cross the thumb
        assert all(abs(arms[(t, j)]) < 1e-9 for j in ("CMC_abd", "CMC_flex", "TMCP", "TIP"))


def test_the_index_is_the_fingers_and_the_start_is_at_rest_off_the_knob(hand: HandPlant) -> None:
    finger = FingerPlant()
    np.testing.assert_allclose(hand.tendon_lengths()[:6], finger.tendon_lengths(), atol=1e-9)
    hand.reset()
    start = hand.joint_angles()
    hand.set_tensions(np.full(14, TENSION_FLOOR_N))
    hand.step(400)  # one second at the floor tension
    np.testing.assert_allclose(hand.joint_angles(), start, atol=2e-3)
    assert hand.knob_angle() == pytest.approx(0.0, abs=1e-6)
    assert hand.contacts() == (False, False)


def _hold(plant: HandPlant, *phases: tuple[dict[str, float], float]) -> list[float]:
    """Knob angles while the given currents (mA, by tendon) are held, phase after phase (s)."""
    plant.reset()
    angles = []
    for currents_ma, seconds in phases:
        tension = np.full(14, TENSION_FLOOR_N)
        for name, ma in currents_ma.items():
            tension[TENDONS.index(name)] = ma * TENSION_PER_MA_N
        for _ in range(round(seconds * 200)):
            plant.set_tensions(tension)
            plant.step(STEPS_PER_TICK)
            angles.append(plant.knob_angle())
    return angles


def test_the_index_pad_pressed_and_dragged_turns_the_knob_clockwise(hand: HandPlant) -> None:
    # Pressed onto the face with every tendon loaded, then dragged back by the flexors and the lumbrical.
    press = {"FDP": 1077.0, "FDS": 533.0, "EI": 1452.0, "RI": 876.0, "PI": 1221.0, "LUM": 1245.0}
    drag = {"FDP": 1595.0, "FDS": 1686.0, "EI": 1083.0, "RI": 569.0, "PI": 1064.0, "LUM": 1799.0}
    angles = _hold(hand, (press, 0.3), (drag, 0.5))
    assert np.degrees(max(angles)) > 5.0
    assert min(angles) >= -1e-6  # never anticlockwise past home (its end stop)
    weak = _hold(hand, ({"FDP": 600.0, "FDS": 600.0}, 0.4))  # a light pull slips across the face
    assert np.degrees(max(weak)) < 0.01


def test_the_thumbs_flexors_turn_the_knob_the_same_way(hand: HandPlant) -> None:
    angles = _hold(hand, ({"FPL": 1400.0, "FPB": 1400.0}, 0.5))
    assert np.degrees(max(angles)) > 5.0


@pytest.mark.parametrize(("torque_mnm", "turns"), [(8.0, False), (15.0, True)])
def test_the_knobs_friction_is_a_dimmers(hand: HandPlant, torque_mnm: float, turns: bool) -> None:
    # 10 mN·m of friction (a rotary dimmer's 10–30), held without creep: 8 mN·m on the shaft for 0.2 s
    # leaves it where it was, 15 mN·m turns it.
    hand.reset()
    dof = hand.model.jnt_dofadr[hand.model.joint("knob").id]
    for _ in range(40):
        hand.data.qfrc_applied[dof] = torque_mnm * 1e-3
        hand.step(STEPS_PER_TICK)
    hand.data.qfrc_applied[dof] = 0.0
    assert bool(np.degrees(hand.knob_angle()) > 5.0) == turns
    assert np.degrees(hand.knob_angle()) < 0.5 or turns


def test_the_knobs_friction_holds_it_where_it_was_left(hand: HandPlant) -> None:
    hand.reset()
    d = hand.data
    d.qpos[hand._knob_qadr] = 0.3
    mujoco.mj_forward(hand.model, d)
    for _ in range(200):
        hand.step(STEPS_PER_TICK)
    assert hand.knob_angle() == pytest.approx(0.3, abs=1e-4)


# --- The demonstration ---------------------------------------------------------------------------------


def test_the_knob_demonstration_moves_the_thumb_only_in_task_four() -> None:
    index_only = knob_demonstration(thumb=False)
    both = knob_demonstration(thumb=True)
    thumb = [TENDONS.index(t) for t in THUMB_TENDONS]
    assert index_only.excursions_m.shape == (400, 14)
    assert np.abs(index_only.excursions_m[:, thumb]).max() < 1e-12
    assert np.abs(both.excursions_m[:, thumb]).max() > 3e-3
    np.testing.assert_allclose(both.excursions_m[:, :6], index_only.excursions_m[:, :6], atol=1e-7)
    flexors = [TENDONS.index(t) for t in ("FDP", "FDS")]
    assert (index_only.excursions_m[-1, flexors] < -1.5e-3).all()  # pulled in to drag the pad back
    np.testing.assert_allclose(index_only.excursions_m[0], 0.0, atol=1e-9)
    # The no-slip turn a person gives it is the order of seed 001's ≈ 35° learned maximum, for the index
    # (tasks 2–3) and with the thumb (task 4).
    assert 25.0 < np.degrees(index_only.knob_rad[-1]) < 50.0
    assert 25.0 < np.degrees(both.knob_rad[-1]) < 50.0


# --- Through the daemon ------------------------------------------------------------------------------


def test_the_daemon_reads_the_knob_off_the_task_board_through_the_whole_stack() -> None:
    cfg = replace(load_config(HAND), store_dir=None)
    episode = run_episode(cfg, 2.5, seed=3)  # the config's policy: the knob demonstration played back
    metrics = episode.metrics()
    assert metrics["knob_readings"] > 400 and metrics["knob_decode"]["decoded"] == metrics["knob_readings"]
    # The playback presses too lightly to turn a dimmer's 10 mN·m (seed 001's turned it ~1-5°): what it
    # reads is the pot's noise (1 mrad).
    assert metrics["knob_rotation_deg"] < 0.5
    knob = episode.signal("knob_rad")
    assert np.isfinite(knob[-100:]).all() and np.abs(knob[-100:]).max() < 0.005
    assert 0.5e-3 < np.std(knob[-100:]) < 2e-3  # live readings of a knob at rest: the pot's 1 mrad noise
    assert episode.rig_summary()["final_state"] == "IDLE"
    assert [t["to"] for t in episode.rig_summary()["safety_transitions"]] == ["ARMING", "RUNNING", "IDLE"]
