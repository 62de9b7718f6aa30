"""A Stable-Baselines3 PPO policy (the papers' network, on our surrogate environment), exported by SB3's
documented ONNX route, runs through our `onnx` executor and gives SB3's deterministic actions."""

from __future__ import annotations

import numpy as np
from sb3_export import train_and_export

from spinal.policies.bundle import unpack_bundle
from spinal.policies.kinds import build_policy
from spinal.policies.onnx_policy import OnnxPolicy
from spinal.tools.rigs.fes_elbow.envs import FesTask


def test_sb3_policy_runs_through_our_executor() -> None:
    model, policy_file, env = train_and_export(
        FesTask(),
        seed=0,
        timesteps=300,
        current_ma={"biceps": 8.0, "triceps": 10.0},
        pulse_width_us={"biceps": 350.0, "triceps": 350.0},
        name="sb3-ppo",
    )
    policy = build_policy(unpack_bundle(policy_file))
    assert isinstance(policy, OnnxPolicy)

    rng = np.random.default_rng(0)
    raw = env.mean + env.std * 1.5 * rng.standard_normal((200, 3))
    sb3_actions, _ = model.predict(((raw - env.mean) / env.std).astype(np.float32), deterministic=True)
    assert len(set(sb3_actions.tolist())) >= 2  # a policy that always says the same proves little
    ours = [policy.choose(o) for o in raw]
    assert ours == sb3_actions.tolist()
    out = np.zeros(4)
    policy.step(raw[0], 0, out)
    expected = {0: [0, 0, 0, 0], 1: [8.0, 350.0, 0, 0], 2: [0, 0, 10.0, 350.0]}[int(sb3_actions[0])]
    assert out.tolist() == expected
