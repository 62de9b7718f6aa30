"""Gymnasium environments of the FES elbow around the ANN surrogate (seed 003 II-C, seed 004 II-D).

The observation is s = [φ, φ̇, φ̈] (deg, deg/s, deg/s²); the action is 0 no pulse, 1 a biceps pulse, 2 a
triceps pulse; an episode is I = 50 steps of 40 ms from the rest angle with h = h′ = 0. The reward is
Eq. 2 of seed 003, r = −(φᵗ − φ_{i+1})² − α·φ̈_{i+1} with α = 10, the acceleration as the paper writes it
(signed) and, because the papers do not give its unit, taken per sample (deg/step², `accel_scale` = dt²).
With `observation_delay` = d the policy sees the state d steps old (the rig's readings lag the arm by one
period; the reward is on the state the action produced). With `brake_band_deg` the episode ends as a
repetition on the rig does: once the observed angle is within the band of the target with the observed
speed below `brake_velocity_deg_s`, stimulation stops and the elbow brake holds the arm where it is for
the rest of the episode (the reward goes on, on the held angle). `SurrogateVecEnv` steps a whole batch of
episodes in one numpy call per step; `SurrogateEnv` is one episode. Their transition is the surrogate
module's `next_states`, which its `open_loop` runs on recorded action sequences to validate surrogates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from spinal.tools.sysid.surrogate import STATE_HIGH, STATE_LOW, Surrogate, next_states

DT = 0.04


@dataclass(frozen=True)
class FesTask:
    """One reaching task: from the rest angle to a target, with the papers' reward constants."""

    start_deg: float = 92.0
    target_deg: float = 70.0
    horizon: int = 50
    alpha: float = 10.0
    accel_term: Literal["signed", "abs"] = "signed"
    accel_scale: float = DT**2
    start_noise_deg: float = 0.5
    observation_delay: int = 0
    brake_band_deg: float | None = None
    brake_velocity_deg_s: float = 5.0

    def __post_init__(self) -> None:
        if self.horizon < 1 or not 0 <= self.observation_delay <= self.horizon:
            raise ValueError(f"need horizon ≥ 1 and 0 ≤ observation_delay ≤ horizon, got {self}")


class _SurrogateBatch:
    """The state of a batch of episodes and the surrogate transition; shared by both environments."""

    def __init__(self, surrogate: Surrogate, task: FesTask, n: int) -> None:
        self.surrogate = surrogate
        self.task = task
        self.state = np.zeros((n, 3))
        self.history = np.zeros((n, 4))
        self.running = np.zeros(n)
        self.inputs = np.zeros((n, 8))
        # The last `observation_delay` + 1 states, the newest at `t % len`: what the policy is shown.
        self.past = np.zeros((task.observation_delay + 1, n, 3))
        self.braked = np.zeros(n, dtype=bool)
        self.t = 0

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        n = self.state.shape[0]
        self.state = np.zeros((n, 3))
        self.state[:, 0] = self.task.start_deg + self.task.start_noise_deg * rng.standard_normal(n)
        self.history[:] = 0.0
        self.running[:] = 0.0
        self.past[:] = self.state  # at rest before the first action: every delayed reading is the start
        self.braked[:] = False
        self.t = 0
        return self.observation()

    def observation(self) -> np.ndarray:
        """The state `observation_delay` steps old (the current one without a delay)."""
        d = self.past.shape[0]
        return self.past[(self.t + 1) % d] if d > 1 else self.state

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s_{n+1} = f_w(s_n, a_n) with h, h′ advanced by a_n first (Eq. 8–9 include a_n); returns the
        observation (the state `observation_delay` steps old) and r on s_{n+1}."""
        task = self.task
        braked = self.braked
        if task.brake_band_deg is not None:
            seen = self.observation()
            braked |= (np.abs(seen[:, 0] - task.target_deg) < task.brake_band_deg) & (
                np.abs(seen[:, 1]) < task.brake_velocity_deg_s
            )
            action = np.where(braked, 0, action)
        moved = next_states(self.surrogate, self.state, self.history, self.running, action, self.inputs)
        if braked.any():
            held = self.state.copy()
            held[:, 1:] = 0.0
            moved = np.where(braked[:, None], held, moved)
        self.state = moved
        self.t += 1
        self.past[self.t % self.past.shape[0]] = self.state
        acc = self.state[:, 2] * task.accel_scale
        if task.accel_term == "abs":
            acc = np.abs(acc)
        reward = -((task.target_deg - self.state[:, 0]) ** 2) - task.alpha * acc
        return self.observation(), reward


def _observation_space(shape: tuple[int, ...]) -> spaces.Box:
    low = np.broadcast_to(STATE_LOW, shape).astype(np.float32)
    high = np.broadcast_to(STATE_HIGH, shape).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class SurrogateEnv(gymnasium.Env):
    """One episode at a time (for Gymnasium tooling and Stable-Baselines3)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, surrogate: Surrogate, task: FesTask = FesTask()) -> None:
        self.task = task
        self.observation_space = _observation_space((3,))
        self.action_space = spaces.Discrete(3)
        self._batch = _SurrogateBatch(surrogate, task, 1)
        self.obs_mean, self.obs_std = observation_scale(surrogate)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self._batch.reset(self.np_random)[0].astype(np.float32), {}

    def step(self, action):
        state, reward = self._batch.step(np.array([int(action)], dtype=np.int64))
        truncated = self._batch.t >= self.task.horizon
        return state[0].astype(np.float32), float(reward[0]), False, truncated, {}


class SurrogateVecEnv(VectorEnv):
    """`num_envs` synchronous episodes; all end together at the horizon and reset in the same step
    (the final observation is in `info["final_obs"]`)."""

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, surrogate: Surrogate, task: FesTask = FesTask(), num_envs: int = 100) -> None:
        self.task = task
        self.num_envs = num_envs
        self.single_observation_space = _observation_space((3,))
        self.single_action_space = spaces.Discrete(3)
        self.observation_space = _observation_space((num_envs, 3))
        self.action_space = spaces.MultiDiscrete(np.full(num_envs, 3))
        self._batch = _SurrogateBatch(surrogate, task, num_envs)
        self._rng = np.random.default_rng()
        self.obs_mean, self.obs_std = observation_scale(surrogate)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        return self._batch.reset(self._rng).copy(), {}

    def step(self, actions):
        state, reward = self._batch.step(np.asarray(actions, dtype=np.int64))
        done = self._batch.t >= self.task.horizon
        truncated = np.full(self.num_envs, done)
        terminated = np.zeros(self.num_envs, dtype=bool)
        if not done:
            return state.copy(), reward, terminated, truncated, {}
        info = {"final_obs": state.copy(), "final_state": self._batch.state.copy()}
        return self._batch.reset(self._rng).copy(), reward, terminated, truncated, info


def observation_scale(surrogate: Surrogate) -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread of [φ, φ̇, φ̈] in the surrogate's training data: the policies' input normalisation."""
    return surrogate.in_mean[:3].copy(), surrogate.in_std[:3].copy()
