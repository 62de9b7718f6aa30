"""The surrogate environments: Gymnasium's checker, the batched version against the single one, the
extended state as Eq. 8–9 define it, and the reward of Eq. 2."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from fes_synthetic import small_surrogate
from gymnasium.utils.env_checker import check_env

from spinal.tools.rigs.fes_elbow.envs import FesTask, SurrogateEnv, SurrogateVecEnv
from spinal.tools.sysid.surrogate import extended_state, open_loop, transitions, update_history


def test_single_env_passes_gymnasiums_checker() -> None:
    check_env(SurrogateEnv(small_surrogate()), skip_render_check=True)


def test_extended_state_by_hand() -> None:
    """a = 1, 0, 2, 1, 2: running Σa = 1, 1, 3, 4, 6; h¹ holds Σa at the last biceps pulse, h′¹ only then."""
    a = np.array([1, 0, 2, 1, 2])
    s = extended_state(np.zeros(5), np.zeros(5), np.zeros(5), a)
    np.testing.assert_array_equal(s[:, 3], [1, 1, 1, 4, 4])  # h¹
    np.testing.assert_array_equal(s[:, 4], [0, 0, 3, 3, 6])  # h²
    np.testing.assert_array_equal(s[:, 5], [1, 0, 0, 4, 0])  # h′¹
    np.testing.assert_array_equal(s[:, 6], [0, 0, 3, 0, 6])  # h′²
    restarted = extended_state(np.zeros(5), np.zeros(5), np.zeros(5), a, episode=3)
    np.testing.assert_array_equal(restarted[3:, 3:], [[1, 0, 1, 0], [1, 3, 0, 3]])


def test_batched_history_update_equals_extended_state() -> None:
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 3, size=(40, 6))
    history, running = np.zeros((6, 4)), np.zeros(6)
    for n in range(40):
        update_history(history, running, actions[n])
        for k in range(6):
            np.testing.assert_array_equal(
                history[k], extended_state(*np.zeros((3, n + 1)), actions[: n + 1, k])[-1, 3:]
            )


def test_vector_env_equals_single_env_and_the_reward_is_eq2() -> None:
    task = FesTask(start_noise_deg=0.0, horizon=20)
    model = small_surrogate()
    vec = SurrogateVecEnv(model, task, num_envs=4)
    single = SurrogateEnv(model, task)
    rng = np.random.default_rng(1)
    actions = rng.integers(0, 3, size=(20, 4))
    obs, _ = vec.reset(seed=0)
    np.testing.assert_allclose(obs, np.tile([92.0, 0.0, 0.0], (4, 1)))
    singles = []
    for k in range(4):
        o, _ = single.reset(seed=k)
        states = [o]
        for t in range(20):
            o, r, term, trunc, _ = single.step(int(actions[t, k]))
            states.append(o)
            assert not term
            assert trunc == (t == 19)
            # Eq. 2: −(φᵗ − φ)² − α·φ̈, the acceleration per sample (deg/step²).
            assert r == pytest.approx(-((70.0 - o[0]) ** 2) - 10.0 * o[2] * 0.04**2, rel=1e-5)
        singles.append(states)
    for t in range(20):
        obs, reward, term, trunc, info = vec.step(actions[t])
        assert obs.shape == (4, 3) and reward.shape == (4,) and not term.any()
        current = info["final_obs"] if t == 19 else obs
        np.testing.assert_allclose(current, np.array([s[t + 1] for s in singles]), rtol=1e-5, atol=1e-4)
    assert trunc.all()
    np.testing.assert_allclose(obs[:, 0], 92.0)  # reset in the same step (SAME_STEP autoreset)


def test_seeded_starts_are_reproducible_and_the_angle_stays_in_range() -> None:
    model = small_surrogate()
    a = SurrogateVecEnv(model, FesTask(), num_envs=8)
    b = SurrogateVecEnv(model, FesTask(), num_envs=8)
    np.testing.assert_array_equal(a.reset(seed=5)[0], b.reset(seed=5)[0])
    assert not np.array_equal(a.reset(seed=5)[0], a.reset(seed=6)[0])
    a.reset(seed=0)
    for _ in range(50):
        obs, *_ = a.step(np.ones(8, dtype=np.int64))
        assert ((obs[:, 0] >= 50.0) & (obs[:, 0] <= 180.0)).all()


def test_abs_acceleration_term_is_available() -> None:
    model = small_surrogate()
    env = SurrogateEnv(model, replace(FesTask(start_noise_deg=0.0), accel_term="abs"))
    env.reset(seed=0)
    o, r, *_ = env.step(1)
    assert r == pytest.approx(-((70.0 - o[0]) ** 2) - 10.0 * abs(o[2]) * 0.04**2, rel=1e-5)


def test_transitions_pair_states_with_the_next_state() -> None:
    states = np.arange(12, dtype=float).reshape(4, 3)
    x, y = transitions(states, np.array([1, 0, 2]))
    np.testing.assert_array_equal(x[:, :3], states[:3])
    np.testing.assert_array_equal(x[:, 7], [1, 0, 2])
    np.testing.assert_array_equal(y, states[1:])
    with pytest.raises(ValueError):
        transitions(states, np.array([1, 0]))


def test_open_loop_is_the_environments_transition() -> None:
    """Validation rolls the surrogate out through the environments' own step: the same states as the
    vector environment (no delay, no brake) given the same start and actions."""
    model = small_surrogate()
    task = FesTask(start_noise_deg=0.0, horizon=30)
    env = SurrogateVecEnv(model, task, num_envs=5)
    obs, _ = env.reset(seed=0)
    actions = np.random.default_rng(7).integers(0, 3, size=(5, 30))
    states = [obs.astype(np.float64)]
    for t in range(30):
        obs, _, _, _, info = env.step(actions[:, t])
        states.append(info["final_state"] if t == 29 else env._batch.state.copy())
    rolled = open_loop(model, np.tile([92.0, 0.0, 0.0], (5, 1)), actions)
    np.testing.assert_array_equal(rolled, np.stack(states, axis=1))
    with pytest.raises(ValueError, match="need start"):
        open_loop(model, np.zeros((4, 3)), actions)
