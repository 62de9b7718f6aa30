"""The Gymnasium ids (`spinal.envs`): what `gymnasium.make` gives for each, with its keywords, from a
fresh interpreter, and the module's docstring example run as written."""

from __future__ import annotations

import doctest
import json
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from fes_synthetic import small_surrogate

import spinal.envs
from spinal.tools.fes import store
from spinal.tools.fes.envs import SurrogateEnv, SurrogateVecEnv
from spinal.tools.fes.rig_env import FesRigEnv
from spinal.tools.fes.tasks import task_by_name


def test_the_modules_example_runs() -> None:
    (test,) = [t for t in doctest.DocTestFinder().find(spinal.envs) if t.name == "spinal.envs"]
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    report: list[str] = []
    runner.run(test, out=report.append)
    assert runner.tries == len(test.examples) > 5 and runner.failures == 0, "".join(report)


def test_the_ids_resolve_from_a_fresh_interpreter_and_registering_is_light() -> None:
    code = (
        "import sys, gymnasium\n"
        "import spinal.envs\n"
        "loaded = ('torch', 'mujoco', 'spinal.device_sim', 'spinal.tools')\n"
        "heavy = [m for m in sys.modules if m.startswith(loaded)]\n"
        "assert not heavy, heavy\n"
        "print(sorted(i for i in gymnasium.registry if i.startswith('spinal/')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, timeout=120, capture_output=True, text=True
    )
    assert out.stdout.strip() == str(["spinal/FesElbow-v0", "spinal/FesElbowSurrogate-v0"])
    code = "import gymnasium; env = gymnasium.make('spinal.envs:spinal/FesElbow-v0'); print(env.spec.id)"
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, timeout=120, capture_output=True, text=True
    )
    assert out.stdout.strip() == "spinal/FesElbow-v0"


def test_the_rig_env_takes_a_task_a_config_and_overrides() -> None:
    bench = gymnasium.make("spinal/FesElbow-v0")
    task = gymnasium.make("spinal/FesElbow-v0", task="s6-low")
    shipped = Path(__file__).resolve().parents[1] / "configs" / "fes.toml"
    edited = gymnasium.make(
        "spinal/FesElbow-v0", config=shipped, overrides=["subject.target_deg=100"], horizon=7
    )
    try:
        assert isinstance(bench.unwrapped, FesRigEnv)
        assert bench.unwrapped.target_deg == 120.0 and task.unwrapped.target_deg == 90.0
        assert edited.unwrapped.target_deg == 100.0 and edited.unwrapped.horizon == 7
        assert edited.unwrapped.config.source == shipped.resolve()
        edited.reset(seed=0)
        for _ in range(7):
            *_, terminated, truncated, _ = edited.step(0)
        assert truncated and not terminated, "the horizon keyword reached the environment"
    finally:
        for env in (bench, task, edited):
            env.close()


@pytest.fixture(scope="module")
def surrogates(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A `spinal sysid fes --out` folder for subject 1: a small surrogate of the synthetic elbow."""
    root = tmp_path_factory.mktemp("sysid")
    store.save_surrogate(root, 1, small_surrogate(), {})
    (root / "s1" / "acquisition.json").write_text(json.dumps({"start_deg": [92.0, 0.5]}))
    return root


def test_the_surrogate_env_and_its_vector_form(surrogates: Path) -> None:
    env = gymnasium.make("spinal/FesElbowSurrogate-v0", surrogates=surrogates, task="s1-high")
    assert isinstance(env.unwrapped, SurrogateEnv)
    task = env.unwrapped.task
    assert (task.target_deg, task.start_deg, task.start_noise_deg) == (
        task_by_name("s1-high").target_deg,
        92.0,
        0.5,
    )
    obs, _ = env.reset(seed=1)
    assert abs(obs[0] - 92.0) < 5.0
    obs, reward, *_ = env.step(1)
    assert np.isfinite(reward)
    vec = gymnasium.make_vec(
        "spinal/FesElbowSurrogate-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        surrogates=surrogates,
    )
    assert isinstance(vec.unwrapped, SurrogateVecEnv)
    obs, _ = vec.reset(seed=1)
    assert obs.shape == (4, 3)
    with pytest.raises(FileNotFoundError):
        gymnasium.make("spinal/FesElbowSurrogate-v0", surrogates=surrogates / "none")
