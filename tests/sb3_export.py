"""Stable-Baselines3 PPO (the papers' network) on our FES surrogate environment, exported by SB3's
documented ONNX route into one of our policy files: what the SB3 tests run through the daemon."""

from __future__ import annotations

import io
import warnings

import gymnasium
import numpy as np
import torch
from fes_synthetic import small_surrogate
from stable_baselines3 import PPO

from spinal.tools.export.onnx_export import fes_discrete_policy
from spinal.tools.rigs.fes_elbow.envs import FesTask, SurrogateEnv


class Normalised(gymnasium.ObservationWrapper):
    """Fixed (obs − mean) / std, the normalisation the policy file then carries."""

    def __init__(self, env: SurrogateEnv) -> None:
        super().__init__(env)
        self.mean, self.std = env.obs_mean, env.obs_std
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (3,), np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return ((observation - self.mean) / self.std).astype(np.float32)


class OnnxableSB3Policy(torch.nn.Module):
    """SB3's export guide: forward with deterministic=True returns (actions, values, log_prob)."""

    def __init__(self, policy: torch.nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.policy(observation, deterministic=True)


def train_and_export(
    task: FesTask,
    *,
    seed: int,
    timesteps: int,
    current_ma: dict[str, float],
    pulse_width_us: dict[str, float],
    name: str,
) -> tuple[PPO, bytes, Normalised]:
    """A short SB3 PPO run, then the guide's export (opset 17, input named "input") in a policy file.
    dynamo=False: torch's newer exporter needs onnxscript, which is not installed. The tracer warns
    about the distribution's argument validation, which it records as a constant: harmless here."""
    env = Normalised(SurrogateEnv(small_surrogate(), task))
    kwargs = {"net_arch": {"pi": [26, 26], "vf": [26, 26]}, "activation_fn": torch.nn.Tanh}
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=100,
        batch_size=50,
        n_epochs=2,
        policy_kwargs=kwargs,
        seed=seed,
        device="cpu",
    )
    model.learn(total_timesteps=timesteps)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            OnnxableSB3Policy(model.policy),
            torch.randn(1, 3),
            buf,
            opset_version=17,
            input_names=["input"],
            dynamo=False,
        )
    data = fes_discrete_policy(
        buf.getvalue(),
        env.mean,
        env.std,
        current_ma=current_ma,
        pulse_width_us=pulse_width_us,
        name=name,
        provenance={"algorithm": "stable-baselines3 PPO"},
        scores="index",
        input_name="input",
        output_name=None,  # the first output: the actions
    )
    return model, data, env
