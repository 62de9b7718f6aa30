"""spinal's Gymnasium environments under ids, registered when this module is imported.

Gymnasium 1.x loads no plug-ins by itself, so either import this module first or name it in the id,
which makes Gymnasium import it: `gymnasium.make("spinal.envs:spinal/FesElbow-v0")`.

- `spinal/FesElbow-v0`: one repetition of the emulated FES elbow per episode, run by the daemon's own
  stack in lockstep (policy → limiter → ScienceMode 4 → stimulator → MuJoCo arm → CANopen board) through
  the episode API. Observation [φ, φ̇, φ̈] (deg, deg/s, deg/s²), one period old as on the bench; action 0
  no pulse, 1 biceps, 2 triceps; reward seed 003's Eq. 2. Keywords: `config` (a config file or a
  DaemonConfig; default the emulator's own bench, subject 1 reaching from 92° to 120°), `task` (a task
  of `spinal train ppo`, e.g. "s1-low", for its subject and target), `overrides` (`--set` texts), and
  FesRigEnv's own (`pulse_width_us`, `horizon`, `alpha`).
- `spinal/FesElbowSurrogate-v0`: the same task on a subject's ANN surrogate (what `spinal train ppo`
  trains on; thousands of episodes a second). Keywords: `surrogates` (the `spinal sysid fes --out`
  folder, default "out/fes"), `task` (default "s1-low"), `horizon`. `gymnasium.make_vec` with
  `vectorization_mode="vector_entry_point"` gives the batched SurrogateVecEnv.

The finger and the soft arm have the episode API (`spinal.run_episode`) but no Gymnasium environment.

>>> import gymnasium
>>> import spinal.envs
>>> env = gymnasium.make("spinal/FesElbow-v0")
>>> obs, info = env.reset(seed=3)
>>> obs.shape, env.action_space
((3,), Discrete(3))
>>> for _ in range(8):
...     obs, reward, terminated, truncated, info = env.step(2)  # eight triceps pulses
>>> bool(obs[0] > 95.0), terminated, truncated  # the arm extended past its rest angle
(True, False, False)
>>> env.close()
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium

FES_ELBOW = "spinal/FesElbow-v0"
FES_ELBOW_SURROGATE = "spinal/FesElbowSurrogate-v0"

# Where each environment class lives: a move of its module is a change of one of these lines.
FES_RIG_ENV = "spinal.tools.fes.rig_env:FesRigEnv"
FES_SURROGATE_ENV = "spinal.tools.fes.envs:SurrogateEnv"
FES_SURROGATE_VEC_ENV = "spinal.tools.fes.envs:SurrogateVecEnv"


def fes_elbow(
    config: str | Path | Any = None,
    task: str | None = None,
    overrides: Sequence[str] = (),
    **env_kwargs: Any,
) -> gymnasium.Env:
    """The emulated rig's environment for a config (default: the emulator's FES bench)."""
    from dataclasses import replace

    from spinal.device_sim.rigs import bench_config
    from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config

    if isinstance(config, DaemonConfig):
        cfg = config
    else:
        cfg = load_config(config, overrides) if config is not None else bench_config("fes_elbow", overrides)
    cfg = replace(cfg, store_dir=None, control=ControlConfig(enabled=False))  # episodes keep nothing
    if task is not None:
        from spinal.tools.fes.tasks import task_by_name, task_config

        cfg = task_config(cfg, task_by_name(task))
    return gymnasium.envs.registration.load_env_creator(FES_RIG_ENV)(cfg, **env_kwargs)


def _surrogate_task(surrogates: str | Path, task: str, horizon: int) -> tuple[Any, Any]:
    """A subject's surrogate and its task as `spinal train ppo` sets it (start angle and spread from
    the subject's acquisition)."""
    from spinal.tools.fes import store
    from spinal.tools.fes.tasks import task_by_name
    from spinal.tools.fes.train_policies import fes_task

    chosen = task_by_name(task)
    folder = store.subject_dir(Path(surrogates), chosen.subject)
    start, spread = store.read_json(folder / "acquisition.json")["start_deg"]
    return store.load_surrogate(Path(surrogates), chosen.subject), fes_task(chosen, start, spread, horizon)


def fes_elbow_surrogate(surrogates: str | Path = "out/fes", task: str = "s1-low", horizon: int = 50) -> Any:
    """One episode at a time on the subject's surrogate."""
    surrogate, env_task = _surrogate_task(surrogates, task, horizon)
    return gymnasium.envs.registration.load_env_creator(FES_SURROGATE_ENV)(surrogate, env_task)


def fes_elbow_surrogate_vec(
    num_envs: int, surrogates: str | Path = "out/fes", task: str = "s1-low", horizon: int = 50
) -> Any:
    """`num_envs` episodes in one numpy call per step on the subject's surrogate."""
    surrogate, env_task = _surrogate_task(surrogates, task, horizon)
    return gymnasium.envs.registration.load_env_creator(FES_SURROGATE_VEC_ENV)(surrogate, env_task, num_envs)


def register() -> None:
    """Register every id (again after `gymnasium.registry` was cleared; a no-op otherwise)."""
    if FES_ELBOW not in gymnasium.registry:
        gymnasium.register(FES_ELBOW, entry_point=f"{__name__}:fes_elbow")
    if FES_ELBOW_SURROGATE not in gymnasium.registry:
        gymnasium.register(
            FES_ELBOW_SURROGATE,
            entry_point=f"{__name__}:fes_elbow_surrogate",
            vector_entry_point=f"{__name__}:fes_elbow_surrogate_vec",
        )


register()
