"""An ONNX policy trained by Stable-Baselines3 on our surrogate environment, exported by SB3's documented
route and given a manifest, runs in the daemon on the FES rig like ours: through the episode API (the
actions the daemon asks are SB3's deterministic actions on the readings it was given) and through
`spinal run --lockstep` on a config that names the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sb3_export import train_and_export
from stable_baselines3 import PPO

from spinal.device_sim.episode import run_episode
from spinal.firmware_host.supervisor import SafetyState
from spinal.tools.cli import main
from spinal.tools.fes.tasks import base_config, task_by_name, task_config
from spinal.tools.rigs.fes_elbow.envs import FesTask

ROOT = Path(__file__).resolve().parents[1]
CURRENT = {"biceps": 8.0, "triceps": 9.0}
WIDTH = {"biceps": 400.0, "triceps": 400.0}


@pytest.fixture(scope="module")
def sb3_policy() -> tuple[PPO, bytes, np.ndarray, np.ndarray]:
    model, data, env = train_and_export(
        FesTask(start_deg=92.0, target_deg=120.0),
        seed=1,
        timesteps=400,
        current_ma=CURRENT,
        pulse_width_us=WIDTH,
        name="sb3-ppo-s1-low",
    )
    return model, data, env.mean, env.std


def test_sb3_policy_through_the_episode_api(sb3_policy) -> None:
    model, data, mean, std = sb3_policy
    config = task_config(base_config(), task_by_name("s1-low"))
    episode = run_episode(config, 3.0, seed=4, policy=data)
    rows = episode.rows["fes"]
    stepped = np.flatnonzero(rows["state"][:-1] == SafetyState.RUNNING) + 1
    obs = rows["observed"][stepped, :3]
    actions, _ = model.predict(((obs - mean) / std).astype(np.float32), deterministic=True)
    expected = np.zeros((len(stepped), 4))
    expected[actions == 1, :2] = CURRENT["biceps"], WIDTH["biceps"]
    expected[actions == 2, 2:] = CURRENT["triceps"], WIDTH["triceps"]
    np.testing.assert_array_equal(rows["requested"][stepped], expected)
    assert len(stepped) > 10 and episode.summary["rigs"]["fes"]["policy"]["name"] == "sb3-ppo-s1-low"


def test_sb3_policy_through_spinal_run(sb3_policy, tmp_path: Path, capsys) -> None:
    _, data, _, _ = sb3_policy
    policy = tmp_path / "sb3.spol"
    policy.write_bytes(data)
    text = (ROOT / "configs" / "fes.toml").read_text()
    text = text.replace('file = "policies/fes_pid_default.spol"', f'file = "{policy}"')
    text = text.replace("inproc://fes-stimulator", "inproc://sb3-run-stim").replace(
        "inproc:fes-exo", "inproc:sb3-exo"
    )
    cfg = tmp_path / "fes_sb3.toml"
    cfg.write_text(text)
    code = main(["run", str(cfg), "--lockstep", "--duration", "3", "--json", "--no-control"])
    summary = json.loads(capsys.readouterr().out)
    assert summary["rigs"]["fes"]["policy"]["name"] == "sb3-ppo-s1-low"
    assert summary["rigs"]["fes"]["policy"]["kind"] == "onnx"
    assert code in (0, 3)  # 3: the repetition timed out without settling (SAFE), as a 2 s repetition may
