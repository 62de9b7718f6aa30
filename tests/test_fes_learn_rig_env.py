"""The Gymnasium environment around the emulated rig itself (through the episode API): Gymnasium's
checker, one seed one episode, the actions reaching the daemon, the brake trigger ending the episode,
and the vector form our PPO steps."""

from __future__ import annotations

import numpy as np
from gymnasium.utils.env_checker import check_env

from spinal.tools.fes.tasks import base_config, task_by_name, task_config
from spinal.tools.rigs.fes_elbow.rig_env import FesRigEnv, FesRigVecEnv
from spinal.tools.train.ppo import PPOConfig, train


def _config(name: str = "s1-low"):
    return task_config(base_config(), task_by_name(name))


def test_rig_env_passes_gymnasiums_checker() -> None:
    env = FesRigEnv(_config())
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_one_seed_one_episode_and_the_actions_reach_the_daemon() -> None:
    def play(seed: int) -> tuple[list, list, object]:
        env = FesRigEnv(_config())
        obs, _ = env.reset(seed=seed)
        seen, rewards = [obs], []
        for k in range(12):
            obs, r, terminated, truncated, _ = env.step(2 if k < 8 else 0)  # eight triceps pulses
            seen.append(obs)
            rewards.append(r)
            assert not terminated and not truncated
        env.close()
        return seen, rewards, env.episode

    a, ra, episode = play(5)
    b, rb, _ = play(5)
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert ra == rb
    assert a[-1][0] > a[0][0] + 5.0  # the triceps extended the arm
    assert rb[0] == -((120.0 - b[1][0]) ** 2) - 10.0 * b[1][2] * 0.04**2  # Eq. 2 on the next reading
    widths = episode.signal("triceps.pulse_width_us")
    assert (widths == 400.0).sum() == 8 and episode.metrics()["pulses"]["biceps"] == 0


def test_settling_terminates_and_the_vector_env_runs_ppo() -> None:
    env = FesRigEnv(_config("s6-low"))  # 92° → 90°: the relaxed arm may already be in the brake's band
    done = False
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        for _ in range(50):
            obs, _, terminated, truncated, info = env.step(1)
            if terminated:
                assert info["settled"] and abs(obs[0] - 90.0) < 2.0 and abs(obs[1]) < 5.0
                done = True
            if terminated or truncated:
                break
        if done:
            break
    env.close()
    assert done
    vec = FesRigVecEnv(
        _config(), num_envs=2, obs_mean=np.array([100.0, 0, 0]), obs_std=np.array([10.0, 50, 500]), horizon=6
    )
    cfg = PPOConfig(horizon=6, episodes_per_batch=2, iterations=2, epochs=1, minibatches=1)
    result = train(vec, cfg)
    vec.close()
    assert len(result.history) == 2 and result.env_steps == 24
