"""The reaching tasks of both FES papers, and the daemon config that runs one of them on the rig.

Seed 003 (Table I): five subjects, each with a low and a high target from its relaxed angle, at the
subject's currents and its calibration width of 400 µs. Seed 004 (Table I): one subject, relaxed at 92°
for two flexions (targets 90° and 70°) and at 125° for two extensions (120° and 140°), at 8 and 10 mA and
350 µs; the emulator has that subject as subjects 6 and 7. Fourteen tasks in all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from spinal.device_sim.rigs.fes_elbow.subjects import SUBJECTS, Subject, subject_by_number
from spinal.firmware_host.config import ControlConfig, DaemonConfig, load_config
from spinal.firmware_host.rigs.fes_elbow.spec import FesSpec
from spinal.tools.paths import CONFIGS

DEFAULT_CONFIG = CONFIGS / "fes.toml"
SEED_003 = (1, 2, 3, 4, 5)
SEED_004 = (6, 7)


@dataclass(frozen=True)
class Task:
    """One subject reaching one target from rest; `level` is the papers' low or high target."""

    subject: int
    level: str
    target_deg: float

    @property
    def name(self) -> str:
        return f"s{self.subject}-{self.level}"

    @property
    def paper(self) -> str:
        return "003" if self.subject in SEED_003 else "004"

    @property
    def info(self) -> Subject:
        return subject_by_number(self.subject)

    @property
    def rest_deg(self) -> float:
        return self.info.rest_angle_deg

    @property
    def agonist(self) -> str:
        """The channel that moves the arm toward the target: the biceps flexes, the triceps extends."""
        return "biceps" if self.target_deg < self.rest_deg else "triceps"

    @property
    def currents(self) -> dict[str, float]:
        s = self.info
        return {"biceps": s.biceps_current_ma, "triceps": s.triceps_current_ma}

    @property
    def widths(self) -> dict[str, float]:
        w = self.info.pulse_width_us
        return {"biceps": w, "triceps": w}


def subject_tasks(number: int) -> tuple[Task, Task]:
    s = subject_by_number(number)
    return Task(number, "low", s.low_target_deg), Task(number, "high", s.high_target_deg)


TASKS: tuple[Task, ...] = tuple(t for n in sorted(SUBJECTS) for t in subject_tasks(n))


def task_by_name(name: str) -> Task:
    for t in TASKS:
        if t.name == name:
            return t
    raise KeyError(f"no task {name!r}; tasks are {[t.name for t in TASKS]}")


def tasks_for(subjects: list[int] | None = None, levels: list[str] | None = None) -> list[Task]:
    """The tasks of these subjects (all seven by default) at these levels (both by default)."""
    chosen = [
        t for t in TASKS if (not subjects or t.subject in subjects) and (not levels or t.level in levels)
    ]
    if not chosen:
        raise ValueError(f"no task for subjects {subjects} and levels {levels}")
    return chosen


def base_config(path: Path | str = DEFAULT_CONFIG, overrides: Sequence[str] | None = None) -> DaemonConfig:
    """A FES config for the episode API (with `--set` overrides): no policy store, no control channel."""
    cfg = load_config(path, overrides)
    return replace(cfg, store_dir=None, control=ControlConfig(enabled=False))


def fes_spec(config: DaemonConfig) -> FesSpec:
    spec = config.rig()
    if not isinstance(spec, FesSpec):
        raise ValueError(f"config's rig is {spec.kind!r}, not fes_elbow")
    return spec


def configure(
    config: DaemonConfig,
    subject: int,
    target_deg: float,
    *,
    pulse_width_max_us: float | None = None,
    safety: dict[str, Any] | None = None,
) -> DaemonConfig:
    """The config with `subject` on the rig (its Table I currents as the caps, its relaxed angle) reaching
    for `target_deg`, the emulator's subject the same; `safety` overrides [safety] keys."""
    spec = fes_spec(config)
    s = subject_by_number(subject)
    subj = {
        **spec.subject,
        "number": subject,
        "target_deg": float(target_deg),
        "rest_deg": s.rest_angle_deg,
        "biceps_current_max_ma": s.biceps_current_ma,
        "triceps_current_max_ma": s.triceps_current_ma,
    }
    if pulse_width_max_us is not None:
        subj["pulse_width_max_us"] = float(pulse_width_max_us)
    return config.with_rig(
        replace(
            spec,
            subject=subj,
            emulator={**spec.emulator, "subject": subject},
            safety={**spec.safety, **(safety or {})},
        )
    )


def task_config(config: DaemonConfig, task: Task) -> DaemonConfig:
    return configure(config, task.subject, task.target_deg)
