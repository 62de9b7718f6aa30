"""PI²: the weighting and Table I by hand, the diffusion of Eq. 11–12, and learning on a toy plant."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
import pytest

from spinal.policies import dmp, schedule, synergy
from spinal.tools.learn.backends import make_backend
from spinal.tools.train import pi2, pi2_dmp, toy
from spinal.tools.train.pi2 import cost_to_go, exp_weights, project_noise, time_average, weighted_noise
from spinal.tools.train.rollout import Rollout


def test_exp_weights_known_answer() -> None:
    # S over K = 3 rollouts at one tick: normalised (S − min)/(max − min) = [0, 1, 0.5], so the
    # weights are e^0, e^−10, e^−5 over their sum.
    s = np.array([[2.0], [6.0], [4.0]])
    e = np.array([1.0, math.exp(-10.0), math.exp(-5.0)])
    np.testing.assert_allclose(exp_weights(s, h=10.0)[:, 0], e / e.sum(), rtol=1e-12)


def test_exp_weights_are_scale_free_and_uniform_on_ties() -> None:
    rng = np.random.default_rng(3)
    s = rng.uniform(0.0, 100.0, (2, 5, 7))
    w = exp_weights(s)
    np.testing.assert_allclose(w.sum(axis=-2), 1.0)
    np.testing.assert_allclose(exp_weights(1e4 * s - 37.0), w, rtol=1e-10)
    np.testing.assert_allclose(exp_weights(np.full((4, 3), 5.0)), 0.25)


def test_cost_to_go_sums_the_remaining_ticks_and_the_terminal() -> None:
    q = np.array([[1.0, 2.0, 3.0], [3.0, 1.0, 1.0]])
    np.testing.assert_array_equal(cost_to_go(q, np.array([1.0, 3.0])), [[7.0, 6.0, 4.0], [8.0, 5.0, 4.0]])


def test_table_by_hand_two_rollouts_three_ticks_two_basis_functions() -> None:
    # Step costs q and terminal costs φ; no control cost (R only shapes M, here R = I).
    #   rollout 0: q = [1, 2, 3], φ = 1  ->  S = [7, 6, 4]
    #   rollout 1: q = [3, 1, 1], φ = 3  ->  S = [8, 5, 4]
    # Weights with a = e^−10, p = 1/(1 + a), r = a/(1 + a):
    #   tick 0: rollout 0 is best -> (p, r);  tick 1: rollout 1 best -> (r, p);  tick 2: tie -> (½, ½).
    # Basis activations g_0 = [1, 0], g_1 = [1, 1], g_2 = [0, 1], so M_t = g gᵀ/(gᵀg):
    #   M_0 = [[1, 0], [0, 0]],  M_1 = ½[[1, 1], [1, 1]],  M_2 = [[0, 0], [0, 1]].
    # Noise held over each rollout: ε_0 = [2, 0], ε_1 = [0, 4]. Projected, M_t ε:
    #   rollout 0: t0 [2, 0], t1 [1, 1], t2 [0, 0];   rollout 1: t0 [0, 0], t1 [2, 2], t2 [0, 4].
    # Per-tick updates δθ_t = Σ_k P_k M_t ε_k:
    #   δθ_0 = [2p, 0],  δθ_1 = [r + 2p, r + 2p],  δθ_2 = [0, 2].
    # Uniform time average (seed 001): [(4p + r)/3, (2p + r + 2)/3].
    # Remaining-horizon weights (N − i)·g_{t_i, j} = (3, 2, 1)·g:
    #   j = 0: weights (3, 2, 0) -> (3·2p + 2(r + 2p))/5 = (10p + 2r)/5
    #   j = 1: weights (0, 2, 1) -> (2(r + 2p) + 1·2)/3 = (4p + 2r + 2)/3
    a = math.exp(-10.0)
    p, r = 1.0 / (1.0 + a), a / (1.0 + a)
    q = np.array([[1.0, 2.0, 3.0], [3.0, 1.0, 1.0]])[None]  # one agent
    phi = np.array([[1.0, 3.0]])
    g = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    eps = np.array([[2.0, 0.0], [0.0, 4.0]])[None, :, None, :]  # (A, K, 1, P): held over the rollout

    s = cost_to_go(q, phi)
    weights = exp_weights(s, h=10.0)
    np.testing.assert_allclose(weights[0], [[p, r, 0.5], [r, p, 0.5]], rtol=1e-12)
    eps_t = project_noise(g, np.ones(2), eps)
    np.testing.assert_allclose(eps_t[0, 0], [[2, 0], [1, 1], [0, 0]])
    np.testing.assert_allclose(eps_t[0, 1], [[0, 0], [2, 2], [0, 4]])
    dtheta_t = weighted_noise(weights, eps_t)
    np.testing.assert_allclose(dtheta_t[0], [[2 * p, 0], [r + 2 * p, r + 2 * p], [0, 2]], rtol=1e-12)
    uniform = time_average(dtheta_t)
    np.testing.assert_allclose(uniform[0], [(4 * p + r) / 3, (2 * p + r + 2) / 3], rtol=1e-12)
    remaining = time_average(dtheta_t, np.array([3.0, 2.0, 1.0])[:, None] * g)
    np.testing.assert_allclose(remaining[0], [(10 * p + 2 * r) / 5, (4 * p + 2 * r + 2) / 3], rtol=1e-12)


def test_projection_follows_r_inverse() -> None:
    # M = R⁻¹ g gᵀ/(gᵀ R⁻¹ g) with g = [1, 1], R⁻¹ = diag(1, 3): gᵀR⁻¹g = 4, R⁻¹g = [1, 3],
    # so M ε for ε = [1, 0] is [1, 3]·(g·ε)/4 = [0.25, 0.75].
    out = project_noise(np.array([[1.0, 1.0]]), np.array([1.0, 3.0]), np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(out, [[0.25, 0.75]])


def test_diffusion_holds_its_target_and_smooths_a_step() -> None:
    dt, alpha = 0.005, 180.0
    u = np.full((5, 2, 2), alpha * 3.0)  # (ticks, tendons, channels)
    u[:, 1, :] = alpha * 7.0
    np.testing.assert_allclose(pi2.integrate(u, alpha, dt)[:, 0], 3.0)
    np.testing.assert_allclose(pi2.integrate(u, alpha, dt)[:, 1], 7.0)
    u[2:, 0, 0] = alpha * 4.0  # a step: each tick closes 90 % of the remaining gap (α·dt = 0.9)
    x = pi2.integrate(np.stack([u, u]), alpha, dt)  # and with a leading rollout axis
    np.testing.assert_allclose(x[1, :, 0, 0], [3.0, 3.0, 3.9, 3.99, 3.999])
    np.testing.assert_allclose(x[1, :, 0, 1], 3.0)
    np.testing.assert_allclose(x[1, :, 1], 7.0)


def test_noise_is_held_for_fifty_ticks() -> None:
    eps = pi2.held_noise(np.random.default_rng(0), (2,), 120, 50)
    assert eps.shape == (2, 120)
    for start, stop in ((0, 50), (50, 100), (100, 120)):
        assert np.all(eps[:, start:stop] == eps[:, start : start + 1])
    assert np.all(eps[:, 0] != eps[:, 50])


def _learner(**changes: object) -> pi2.VariableImpedancePI2:
    cfg = pi2.VariableImpedanceConfig(rollouts=2, hold_ticks=2, **changes)  # type: ignore[arg-type]
    return pi2.VariableImpedancePI2(cfg, np.full((4, 1), 180.0), np.zeros((4, 1)))


def test_update_per_tick_moves_towards_the_cheaper_rollout() -> None:
    learner = _learner(r_gain=0.0)
    u0 = learner.u.copy()
    tasks = learner.explore(0)
    assert [t.kind for t in tasks] == [schedule.KIND] * 2
    noise = learner._noise.copy()
    # Rollout 1 costs less at every tick; a = e^−10 of the weight stays on rollout 0.
    learner.update([Rollout(np.full(4, 10.0), 5.0), Rollout(np.full(4, 1.0), 5.0)])
    a = math.exp(-10.0)
    expected = u0 + (noise[1] + a * noise[0]) / (1.0 + a)
    np.testing.assert_allclose(learner.u, np.clip(expected, learner.u_min, learner.u_max), rtol=1e-9)


def test_experiment_one_learns_gains_only() -> None:
    learner = _learner(learn_references=False)
    learner.explore(0)
    learner.update([Rollout(np.full(4, 10.0), 5.0), Rollout(np.full(4, 1.0), 5.0)])
    np.testing.assert_array_equal(learner.u[..., pi2.REFERENCE], 0.0)
    assert np.any(learner.u[..., pi2.GAIN] != 180.0 * 180.0)


def test_update_rejects_rollouts_of_the_wrong_length() -> None:
    learner = _learner()
    learner.explore(0)
    with pytest.raises(ValueError, match="expected"):
        learner.update([Rollout(np.ones(3), 0.0), Rollout(np.ones(3), 0.0)])


@pytest.mark.parametrize("seed", [0, 1])
def test_variable_impedance_pi2_lowers_the_toy_cost(seed: int) -> None:
    plant = toy.PointMass()
    reference = toy.demo_reference(plant)
    cfg = pi2.VariableImpedanceConfig(trials=9, seed=seed)
    progress: list[pi2.TrialProgress] = []
    with make_backend("local") as backend:
        result = pi2.train(cfg, np.full_like(reference, 180.0), reference, toy.run, backend, progress.append)
    assert [r.trial for r in result.curve] == [0, 3, 6, 9]
    assert [p.trial for p in progress] == list(range(9))
    assert all(len(p.rollout_costs) == 10 for p in progress)
    assert [p.evaluation for p in progress if p.evaluation] == result.curve[:3]
    assert result.curve[-1].mean < 0.75 * result.curve[0].mean
    assert result.rollouts == 9 * 10 + 4 * 3
    assert result.provenance["hyperparameters"] == asdict(cfg)
    assert result.provenance["algorithm"] == pi2.ALGORITHM
    decoded = schedule.decode_payload(schedule.encode_payload(result.payload))
    assert (decoded.gain_ma_per_mm >= 0).all() and decoded.gain_ma_per_mm.shape == reference.shape


def _dmp_template(plant: toy.PointMass) -> dmp.DmpPayload:
    params = dmp.fit(toy.demo_reference(plant), 1.0 / plant.rate_hz)
    return dmp.DmpPayload(params, dmp.PidGains.uniform(1, kp=180.0, ki=1000.0, kd=0.5, integral_limit=1500.0))


@pytest.mark.parametrize(("weighting", "bound"), [("remaining", 0.8), ("uniform", 0.99)])
def test_dmp_pi2_lowers_the_toy_cost(weighting: str, bound: float) -> None:
    plant = toy.PointMass()
    cfg = pi2_dmp.DmpPI2Config(trials=6, seed=0, sigma_theta=100.0, time_weighting=weighting)
    with make_backend("local") as backend:
        result = pi2_dmp.train(cfg, _dmp_template(plant), toy.run, backend)
    costs = [r.mean for r in result.curve]
    assert costs[-1] < bound * costs[0]
    assert result.provenance["hyperparameters"]["time_weighting"] == weighting
    assert isinstance(result.payload, dmp.DmpPayload)


def test_dmp_pi2_keeps_the_start_and_goal() -> None:
    plant = toy.PointMass()
    template = _dmp_template(plant)
    learner = pi2_dmp.DmpPI2(pi2_dmp.DmpPI2Config(rollouts=3), template)
    tasks = learner.explore(0)
    assert len({t.seed for t in tasks}) == 3
    learner.update([toy.run(t, plant) for t in tasks])
    assert not np.array_equal(learner.theta, template.dmp.theta)
    payload = learner.payload()
    np.testing.assert_array_equal(payload.dmp.goal, template.dmp.goal)
    np.testing.assert_array_equal(payload.dmp.y0, template.dmp.y0)


def test_dmp_pi2_refuses_other_kinds_and_weightings() -> None:
    sched = schedule.SchedulePayload(np.ones((3, 1)), np.zeros((3, 1)))
    with pytest.raises(TypeError, match="dmp or synergy"):
        pi2_dmp.DmpPI2(pi2_dmp.DmpPI2Config(), sched)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="time_weighting"):
        pi2_dmp.DmpPI2Config(time_weighting="exponential")


def test_dmp_pi2_drives_a_synergy_payload() -> None:
    params = dmp.fit(np.linspace(0.0, 0.003, 100)[:, None], 0.005)
    template = synergy.SynergyPayload(
        np.array([[0.6, 0.8]]), np.zeros(2), np.eye(2), np.array([[1e-5], [-1e-5]]), params, np.full(2, 250.0)
    )
    learner = pi2_dmp.DmpPI2(pi2_dmp.DmpPI2Config(rollouts=2, seed=4), template)
    tasks = learner.explore(0)
    assert [t.kind for t in tasks] == [synergy.KIND] * 2
    sent = synergy.decode_payload(tasks[1].payload)
    np.testing.assert_array_equal(sent.dmp.theta, learner.theta + learner._noise[:, 1])
    np.testing.assert_array_equal(sent.jacobian, template.jacobian)
