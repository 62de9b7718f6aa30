"""PPO for the FES tasks (seeds 003 III-A.3 and 004 II-D): one policy per subject and target, trained on
the subject's surrogate and written as an `onnx` policy file.

Each task is one job: the surrogate environment of its subject, started where the subject's
acquisition repetitions started (mean and spread of the relaxed angle), showing the policy the state
one period old as the rig does, with the rig's brake at the target (the repetition ends there on the
rig), and the paper's reward; our PPO at the papers' budget; the export. The jobs run on a rollout
backend (`local`, `process` or `ray`: `spinal.tools.learn.backends`), the same function everywhere, so
the fourteen policies are the same files on any backend.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from spinal.tools.export.onnx_export import ppo_policy_file
from spinal.tools.fes.acquire import OBSERVATION_DELAY
from spinal.tools.fes.tasks import Task, task_by_name
from spinal.tools.learn.backends import make_backend
from spinal.tools.rigs.fes_elbow.envs import FesTask, SurrogateVecEnv
from spinal.tools.sysid.surrogate import Surrogate
from spinal.tools.train.ppo import PPOConfig, train

BRAKE_BAND_DEG = 2.0
BRAKE_VELOCITY_DEG_S = 5.0


@dataclass(frozen=True)
class PolicyJob:
    """Everything one training needs, as plain data (it crosses process and Ray boundaries)."""

    task: str
    surrogate: bytes
    start_deg: float
    start_sd_deg: float
    ppo: PPOConfig = field(default_factory=PPOConfig)
    version: str = "1"


@dataclass(frozen=True)
class PolicyResult:
    task: str
    policy: bytes
    history: list[dict[str, float]]
    wall_s: float
    cpu_s: float

    def record(self) -> dict[str, Any]:
        last = self.history[-1] if self.history else {}
        return {
            "task": self.task,
            "wall_s": round(self.wall_s, 2),
            "cpu_s": round(self.cpu_s, 2),
            "final_mean_return": last.get("mean_return"),
            "history": self.history,
        }


def fes_task(task: Task, start_deg: float, start_sd_deg: float, horizon: int = 50) -> FesTask:
    return FesTask(
        start_deg=start_deg,
        target_deg=task.target_deg,
        horizon=horizon,
        start_noise_deg=start_sd_deg,
        observation_delay=OBSERVATION_DELAY,
        brake_band_deg=BRAKE_BAND_DEG,
        brake_velocity_deg_s=BRAKE_VELOCITY_DEG_S,
    )


def policy_jobs(root: Path, tasks: Sequence[Task], ppo: PPOConfig) -> list[PolicyJob]:
    """One job per task from a `spinal sysid fes --out` directory (OSError where a subject's is missing)."""
    from spinal.tools.fes import store

    jobs = []
    for t in tasks:
        d = store.subject_dir(root, t.subject)
        start, sd = store.read_json(d / "acquisition.json")["start_deg"]
        jobs.append(PolicyJob(t.name, (d / "surrogate.msgpack").read_bytes(), float(start), float(sd), ppo))
    return jobs


def train_policy(
    job: PolicyJob, progress: Callable[[int, dict[str, float]], None] | None = None
) -> PolicyResult:
    """One task's PPO on its subject's surrogate, and its policy file."""
    start, cpu = time.perf_counter(), time.process_time()
    task = task_by_name(job.task)
    surrogate = Surrogate.from_bytes(job.surrogate)
    env_task = fes_task(task, job.start_deg, job.start_sd_deg, job.ppo.horizon)
    env = SurrogateVecEnv(surrogate, env_task, job.ppo.episodes_per_batch)
    result = train(env, job.ppo, progress)
    data = ppo_policy_file(
        result,
        name=f"fes-ppo-{task.name}",
        current_ma=task.currents,
        pulse_width_us=task.widths,
        provenance={
            "task": task.name,
            "subject": task.subject,
            "paper": task.paper,
            "target_deg": task.target_deg,
            "environment": asdict(env_task),
            "surrogate_data_sha256": surrogate.data_sha256,
            "surrogate_heldout_mse": surrogate.heldout_mse,
            "seed": job.ppo.seed,
        },
    )
    return PolicyResult(
        task.name, data, result.history, time.perf_counter() - start, time.process_time() - cpu
    )


def train_policies(
    jobs: Sequence[PolicyJob],
    backend: str = "process",
    workers: int | None = None,
    address: str | None = None,
) -> list[PolicyResult]:
    """All jobs on one backend, results in job order."""
    with make_backend(backend, workers=workers, address=address) as pool:
        return pool.map(train_policy, list(jobs))
