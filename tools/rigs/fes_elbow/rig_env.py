"""Gymnasium environments around the emulated FES rig itself, through the episode API.

Each episode is one repetition run by the daemon against the emulated bench (policy → limiter →
ScienceMode 4 → stimulator → MuJoCo arm → CANopen board → daemon) in lockstep: `reset` starts
`run_episode` on a worker thread whose policy is a bridge, and each `step` hands the bridge one action
and waits for the reading of the next tick. The daemon's loop runs on one thread at a time (the bridge
blocks it while the agent decides), so an episode is as deterministic as any lockstep run: the same
seed gives the same episode.

Observation: the reading the daemon gives the policy, [φ, φ̇, φ̈] (deg, deg/s, deg/s²), one period old as
on the bench; action: 0 no pulse, 1 a biceps pulse, 2 a triceps pulse, at the channel's current and
width; reward: seed 003's Eq. 2 on the next reading, −(φᵗ − φ)² − α·φ̈ (φ̈ per sample, as the surrogate
environment takes it). The episode terminates when the rig's brake trigger fires (the repetition is
over: stimulation off, elbow braked) and is truncated when the daemon's repetition ends (its timeout)
or after `horizon` steps.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import replace
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from spinal.device_sim.episode import run_episode
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.policy_loader import LoadedPolicy, load_for_rig
from spinal.policies.bundle import Manifest, pack_bundle
from spinal.policies.contract import Contract
from spinal.policies.fes_signals import ACTIONS, CHANNELS, OBSERVATIONS, RATE_HZ, RIG, channel_signals
from spinal.policies.pulse_train import KIND, PulseTrainPayload, encode_payload
from spinal.tools.rigs.fes_elbow.envs import DT
from spinal.tools.sysid.surrogate import STATE_HIGH, STATE_LOW

_END = None  # what the worker puts on the observation queue when the daemon's run is over


def contract_carrier(config: DaemonConfig) -> LoadedPolicy:
    """A verified policy with the FES contract (all three observations, both channels) for the bridge to
    run under: a pulse train that never pulses, loaded as the daemon loads any policy file."""
    spec = config.rig()
    payload = PulseTrainPayload(
        seed=0,
        steps=1,
        channels=CHANNELS,
        current_ma=dict.fromkeys(CHANNELS, 0.0),
        pulse_width_us=dict.fromkeys(CHANNELS, 0.0),
        probability=(0.0, 0.0),
    )
    manifest = Manifest("rig-env-bridge", "1", RIG, RATE_HZ, KIND, OBSERVATIONS, ACTIONS)
    return load_for_rig(pack_bundle(manifest, encode_payload(payload)), spec, config.loop.base_hz)


class _Bridge:
    """The executor the daemon runs: hands each observation out and waits for the agent's action."""

    def __init__(self, contract: Contract, writes: list[tuple[tuple[int, float], ...]]) -> None:
        self.contract = contract
        self.observations: queue.Queue[Any] = queue.Queue(maxsize=1)
        self.actions: queue.Queue[int | None] = queue.Queue(maxsize=1)
        self._writes = writes
        self.detached = False

    def reset(self) -> None:
        """Nothing to reset: the agent holds the episode's state."""

    def step(self, observation: np.ndarray, tick: int, out: np.ndarray) -> None:
        out[:] = 0.0
        if self.detached:
            return
        self.observations.put(np.array(observation, dtype=np.float64))
        action = self.actions.get()
        if action is None:
            self.detached = True
            return
        for i, v in self._writes[action]:
            out[i] = v


class FesRigEnv(gymnasium.Env):
    """One repetition of the emulated rig per episode, for the task its config sets ([subject])."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        config: DaemonConfig,
        pulse_width_us: float = 400.0,
        horizon: int = 50,
        alpha: float = 10.0,
        accel_scale: float = DT**2,
    ) -> None:
        self.config = config
        spec = config.rig()
        s, safety = spec.subject, spec.safety
        self.target_deg = float(s["target_deg"])
        self.band_deg = float(safety["brake_tolerance_deg"])
        self.velocity_deg_s = float(safety["brake_velocity_deg_s"])
        self.horizon, self.alpha, self.accel_scale = horizon, alpha, accel_scale
        self._duration = config.warmup_s + spec.arming_timeout_s + (horizon + 3) / spec.rate_hz
        self._carrier = contract_carrier(config)
        actions = self._carrier.bundle.manifest.contract.actions
        names = [a.name for a in actions]
        self._writes: list[tuple[tuple[int, float], ...]] = [()]
        for ch in CHANNELS:
            current, width = (names.index(sig.name) for sig in channel_signals(ch))
            self._writes.append(((current, float(s[f"{ch}_current_max_ma"])), (width, pulse_width_us)))
        self.observation_space = spaces.Box(
            STATE_LOW.astype(np.float32), STATE_HIGH.astype(np.float32), dtype=np.float32
        )
        self.action_space = spaces.Discrete(3)
        self._bridge: _Bridge | None = None
        self._worker: threading.Thread | None = None
        self._error: BaseException | None = None
        self._last = np.zeros(3)
        self._steps = 0
        self.episode: Any = None

    # -- the worker -----------------------------------------------------------------------------

    def _run(self, bridge: _Bridge, seed: int) -> None:
        try:
            self.episode = run_episode(
                self.config, self._duration, seed=seed, policy=replace(self._carrier, policy=bridge)
            )
        except BaseException as exc:  # handed to the agent's thread, raised there
            self._error = exc
        finally:
            bridge.detached = True
            bridge.observations.put(_END)

    def _next(self) -> np.ndarray | None:
        assert self._bridge is not None
        item = self._bridge.observations.get()
        if item is _END:
            self._worker_join()
            return None
        return item

    def _worker_join(self) -> None:
        if self._worker is not None:
            self._worker.join()
            self._worker = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def _stop(self) -> None:
        """End a running episode: the bridge answers no more, the daemon finishes its run alone."""
        bridge = self._bridge
        if bridge is None or self._worker is None:
            return
        bridge.detached = True
        while self._worker is not None:
            try:
                item = bridge.observations.get(timeout=0.01)
            except queue.Empty:
                if not bridge.actions.full():
                    bridge.actions.put_nowait(None)
                continue
            if item is _END:
                self._worker_join()
            elif not bridge.actions.full():
                bridge.actions.put_nowait(None)

    # -- Gymnasium ------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._stop()
        self._bridge = _Bridge(self._carrier.bundle.manifest.contract, self._writes)
        emulator_seed = int(self.np_random.integers(0, 2**62))
        self._worker = threading.Thread(target=self._run, args=(self._bridge, emulator_seed), daemon=True)
        self._worker.start()
        first = self._next()
        if first is None:
            raise RuntimeError("the rig never ran: see the episode's safety transitions")
        self._last = first
        self._steps = 0
        return first.astype(np.float32), {}

    def step(self, action):
        if self._bridge is None:
            raise RuntimeError("call reset() first")
        self._steps += 1
        if self._worker is not None and not self._bridge.detached:
            self._bridge.actions.put(int(action))
            reading = self._next()
        else:
            reading = None
        ended = reading is None
        if reading is not None:
            self._last = reading
        phi, phidot, phiddot = (float(v) for v in self._last)
        acc = phiddot * self.accel_scale if math.isfinite(phiddot) else 0.0
        reward = -((self.target_deg - phi) ** 2) - self.alpha * acc
        settled = abs(phi - self.target_deg) < self.band_deg and abs(phidot) < self.velocity_deg_s
        truncated = not settled and (ended or self._steps >= self.horizon)
        if settled or truncated:
            self._stop()
        info = {"settled": settled}
        return self._last.astype(np.float32), float(reward), settled, truncated, info

    def close(self) -> None:
        self._stop()


class FesRigVecEnv(VectorEnv):
    """`num_envs` rig episodes stepped in turn, for our PPO: all end together at the horizon (an episode
    that settled early holds its last reading), `final_obs` in the info at the end, then all reset."""

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        config: DaemonConfig,
        num_envs: int,
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        pulse_width_us: float = 400.0,
        horizon: int = 50,
    ) -> None:
        self.envs = [FesRigEnv(config, pulse_width_us, horizon) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.horizon = horizon
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = spaces.Box(
            np.tile(STATE_LOW, (num_envs, 1)).astype(np.float32),
            np.tile(STATE_HIGH, (num_envs, 1)).astype(np.float32),
        )
        self.action_space = spaces.MultiDiscrete(np.full(num_envs, 3))
        self.obs_mean, self.obs_std = np.asarray(obs_mean), np.asarray(obs_std)
        self._rng = np.random.default_rng()
        self._done = np.zeros(num_envs, dtype=bool)
        self._obs = np.zeros((num_envs, 3), dtype=np.float32)
        self._reward = np.zeros(num_envs)
        self._t = 0

    def _reset_all(self) -> np.ndarray:
        seeds = self._rng.integers(0, 2**62, size=self.num_envs)
        for k, env in enumerate(self.envs):
            self._obs[k] = env.reset(seed=int(seeds[k]))[0]
        self._done[:] = False
        self._t = 0
        return self._obs.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        return self._reset_all(), {}

    def step(self, actions):
        actions = np.asarray(actions)
        for k, env in enumerate(self.envs):
            if self._done[k]:
                continue  # settled: the arm stays braked at its last reading and reward
            obs, reward, terminated, truncated, _ = env.step(int(actions[k]))
            self._obs[k], self._reward[k] = obs, reward
            self._done[k] = terminated or truncated
        self._t += 1
        at_end = self._t >= self.horizon
        truncated = np.full(self.num_envs, at_end)
        terminated = np.zeros(self.num_envs, dtype=bool)
        reward = self._reward.copy()
        if not at_end:
            return self._obs.copy(), reward, terminated, truncated, {}
        info = {"final_obs": self._obs.copy()}
        return self._reset_all(), reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()
