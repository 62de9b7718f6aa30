"""What this issue added to the learners and the synergy controller: frozen DMP dimensions, the synergy
controller's lookahead and RLS excitation, the Jacobian identified on the emulator, the knob's cost."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spinal.policies import dmp, synergy
from spinal.policies.contract import Contract, Signal
from spinal.tools.train import experiments, pi2_dmp
from spinal.tools.train.finger_rollout import KnobCost
from spinal.tools.train.rollout import Rollout

TENDONS = ("FDP", "FDS", "EI", "RI", "PI", "LUM")


def _contract() -> Contract:
    return Contract(
        "finger",
        200.0,
        tuple(Signal(f"{t}.length_m", "m") for t in TENDONS),
        tuple(Signal(f"{t}.current_mA", "mA") for t in TENDONS),
    )


def test_frozen_dimensions_are_neither_explored_nor_updated() -> None:
    demo = np.zeros((100, 3))
    demo[:, 0] = np.linspace(0.0, -0.004, 100)
    template = dmp.DmpPayload(dmp.fit(demo, 0.005), dmp.PidGains.uniform(3, kp=180.0))
    learner = pi2_dmp.DmpPI2(pi2_dmp.DmpPI2Config(rollouts=4, frozen=(1, 2), seed=3), template)
    tasks = learner.explore(0)
    for t in tasks:
        sent = dmp.decode_payload(t.payload).dmp.theta
        np.testing.assert_array_equal(sent[1:], template.dmp.theta[1:])
    costs = [Rollout(np.full(100, float(k)), 0.0) for k in range(4)]
    dtheta = learner.update(costs)
    assert np.abs(dtheta[0]).max() > 0 and not dtheta[1:].any()


def _one_synergy_world() -> tuple[synergy.SynergyPayload, np.ndarray]:
    """Six tendons moved by one latent (s = 1) with flexor and extensor activation synergies (w = 2) and
    a tendon-space plant L ← L + B(T − bias) whose synergy Jacobian is J."""
    s = np.linspace(0.0, 1.0, 400)
    latent = (0.004 * s**3 * (10 - 15 * s + 6 * s**2))[:, None]
    demo = latent @ np.array([[-1.0, -0.9, 0.6, 0.3, 0.3, -0.1]])
    obs, mean, _ = synergy.observation_synergies(demo)
    w = np.array([[1.0, 0.0], [0.9, 0.0], [0.0, 1.0], [0.0, 0.5], [0.0, 0.5], [0.1, 0.0]])
    sign = 1.0 if obs[0, 0] < 0 else -1.0  # the flexors pull the latent its own way
    jac = np.array([[sign * 2e-6], [-sign * 1.5e-6]])
    b = obs.T @ jac.T @ np.linalg.pinv(w)
    payload = synergy.SynergyPayload(
        obs, mean, w, jac, dmp.fit(synergy.synergy_positions(demo, obs, mean), 0.005), np.full(6, 250.0)
    )
    return payload, b


def _drive(policy: synergy.SynergyPolicy, b: np.ndarray, ticks: int = 400) -> np.ndarray:
    p = policy.payload
    lengths = p.mean_m + p.obs_synergies.T @ p.dmp.y0
    out = np.zeros(6)
    outs = np.empty((ticks, 6))
    for tick in range(ticks):
        policy.step(lengths, tick, out)
        outs[tick] = out
        lengths = lengths + b @ (out - 250.0)
    return outs


def test_rls_with_one_synergy_skips_its_batches_unless_excited() -> None:
    payload, b = _one_synergy_world()
    wrong = replace(payload, jacobian=payload.jacobian * 0.5, rls_damping=0.5, rls_horizon=20)
    plain = synergy.SynergyPolicy(_contract(), wrong)
    _drive(plain, b)
    assert plain.rls.skipped > plain.rls.updates  # one activation at a time: UUᵀ singular
    excited = synergy.SynergyPolicy(_contract(), replace(wrong, rls_dither=5.0))
    currents = _drive(excited, b)
    assert excited.rls.skipped == 0 and excited.rls.updates == 400 // 20 - 1
    # On an exactly linear plant every accepted batch fits the true J: it converges from half of it.
    np.testing.assert_allclose(excited.controller.jacobian, payload.jacobian, rtol=1e-3)
    assert (currents >= 250.0 - 1e-9).all()


def test_the_dither_is_seeded_and_only_runs_with_rls() -> None:
    payload, b = _one_synergy_world()
    a = _drive(synergy.SynergyPolicy(_contract(), replace(payload, rls_damping=0.5, rls_dither=5.0)), b)
    c = _drive(synergy.SynergyPolicy(_contract(), replace(payload, rls_damping=0.5, rls_dither=5.0)), b)
    np.testing.assert_array_equal(a, c)
    off = _drive(synergy.SynergyPolicy(_contract(), replace(payload, rls_dither=5.0)), b)
    plain = _drive(synergy.SynergyPolicy(_contract(), payload), b)
    np.testing.assert_array_equal(off, plain)


def test_lookahead_closes_the_gap_over_k_ticks_and_round_trips() -> None:
    payload, b = _one_synergy_world()
    one = _drive(synergy.SynergyPolicy(_contract(), payload), b, 60)
    ten = _drive(synergy.SynergyPolicy(_contract(), replace(payload, lookahead=10)), b, 60)
    assert np.abs(np.diff(ten, axis=0)).max() < np.abs(np.diff(one, axis=0)).max()
    back = synergy.decode_payload(synergy.encode_payload(replace(payload, lookahead=10, rls_dither=2.5)))
    assert (back.lookahead, back.rls_dither) == (10, 2.5)
    with pytest.raises(synergy.SynergyError):
        replace(payload, lookahead=0)


def test_the_switch_jacobian_identified_on_the_emulator_spans_both_directions() -> None:
    setup = experiments.dmp_task(1, "synergy", trials=1, subsample=4)
    notes = setup.notes
    assert (notes["s"], notes["w"]) == (1, 2)
    assert notes["positively_spans"] and notes["jacobian_fit_r2"] > 0.2
    # Fitted where the controller uses it: its lookahead ahead, up to the cap, in contact.
    assert notes["jacobian_fit_horizon_ticks"] == setup.initial.lookahead == experiments.SYNERGY_LOOKAHEAD
    assert notes["jacobian_fit_peak_command_ma"] > 1500.0
    assert notes["jacobian_fit_samples"] > 600
    jac = setup.initial.jacobian
    flexor = int(np.argmax(setup.initial.act_synergies[0]))  # the synergy that pulls FDP
    assert np.sign(jac[flexor, 0]) != np.sign(jac[1 - flexor, 0])  # one flexes, the other extends


def test_the_identification_player_drops_its_activations_outside_its_window() -> None:
    from spinal.tools.train.identify import ActivationPlayer

    contract = Contract("t", 200.0, (Signal("A.length_m", "m"),), (Signal("A.current_mA", "mA"),))
    u = np.full((40, 1), 100.0)
    player = ActivationPlayer(contract, np.array([[2.0]]), np.array([250.0]), u, [0], (-0.02, 0.02), hold=10)
    out = np.zeros(1)
    lengths = [0.0] * 12 + [-0.021] + [-0.01] * 27  # outside at tick 12: dropped to the end of the next hold
    for tick, length in enumerate(lengths):
        player.step(np.array([length]), tick, out)
        assert out[0] == (450.0 if player.played[tick] else 250.0)
    assert list(np.flatnonzero(~player.played)) == list(range(12, 30))
    np.testing.assert_array_equal(player.applied[:, 0], np.where(player.played, 100.0, 0.0))
    # Headed out: 5 ticks on at 3 mm a tick it would be 15 mm further, past the window.
    player.reset()
    for tick, length in enumerate([0.0, 0.003, 0.006]):
        player.step(np.array([length]), tick, out)
    assert list(player.played[:3]) == [True, True, False]


def test_knob_cost_falls_with_rotation_and_task_three_keeps_only_the_terminal() -> None:
    angle = np.radians(np.array([0.0, 10.0, 35.0]))
    cost = KnobCost()
    running, terminal = cost.costs(angle)
    assert running[0] == pytest.approx(500.0) and np.all(np.diff(running) < 0)
    assert terminal == pytest.approx(300.0 * 20.0 * 5.0 * 5.0 * (1 - 35.0 / 270.0))
    running3, terminal3 = replace(cost, running=False).costs(angle)
    assert not running3.any() and terminal3 == terminal
