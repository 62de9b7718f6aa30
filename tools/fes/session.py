"""Seed 003's testing session (III-B) on the emulated rig, through the daemon and the wire.

Per subject, the paper's order on one person: 10 repetitions of the low target with RL, 5 minutes'
recovery, 10 with PID, 5 minutes, then the high target with RL and with PID the same way. Each
repetition lasts 2 s from the relaxed arm and ends at the brake trigger (|φ − φᵗ| < 2° with the velocity
near zero: the setting time) or at the repetition timeout; repetitions are 10 s apart. Each repetition
is its own episode on a freshly powered bench, but the subject is the same person: the muscles' fitness
at the end of one repetition, recovered over the rest (`Protocol.rest_s`, or `recovery_s` between
blocks, plus the bench's own start-up), is where the next one starts (`FesArmPlant.carry_fatigue`), so
stimulating without pause costs what it costs. The relaxed angle and the response gain are drawn afresh
for each repetition: repetition k of a task uses emulator seed (session seed, subject, k), so both
controllers meet the same relaxed angles and gain draws, in different states of fatigue.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from spinal.device_sim.episode import Episode
from spinal.device_sim.lockstep import Lockstep, fresh_channels
from spinal.firmware_host.config import DaemonConfig
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.policy_loader import load_for_rig
from spinal.policies.fes_signals import CHANNELS
from spinal.tools.evaluate import fes_metrics
from spinal.tools.fes.rows import Repetition, repetition
from spinal.tools.fes.tasks import Task, fes_spec, task_config

CONTROLLERS = ("RL", "PID")
LEVELS = ("low", "high")


@dataclass(frozen=True)
class Protocol:
    """Seed 003 III-B's testing session: repetitions per block, the rest between repetitions and the
    recovery between blocks (s), and the blocks' order (target level, controller)."""

    repetitions: int = 10
    rest_s: float = 10.0
    recovery_s: float = 300.0
    order: tuple[tuple[str, str], ...] = (("low", "RL"), ("low", "PID"), ("high", "RL"), ("high", "PID"))


Fitness = dict[str, float]


@dataclass(frozen=True)
class Trial:
    """One repetition's trajectory over the 2 s span and its measures."""

    controller: str
    task: str
    subject: int
    level: str
    target_deg: float
    index: int
    seed: int
    phi: list[float]
    phidot: list[float]
    phiddot: list[float]
    codes: list[int]
    signed_width_us: list[float]
    e_abs_deg: float
    smoothness: float
    i_set_s: float | None
    overshoot: bool
    overshoot_deg: float
    pulses: dict[str, int]
    agonist_fitness: float = 1.0  # the agonist's fitness as the repetition began (1: rested)

    def as_row(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("phi", "phidot", "phiddot", "codes", "signed_width_us"):
            d.pop(k)
        d.update(d.pop("pulses"))
        d["settled"] = self.i_set_s is not None
        return d


@dataclass
class TaskResult:
    controller: str
    task: Task
    trials: list[Trial] = field(default_factory=list)
    fitness_end: Fitness = field(default_factory=dict)  # each muscle's fitness after the last repetition

    @property
    def dissimilarity_deg(self) -> float:
        """Eq. 12 over the repetitions' angles."""
        return fes_metrics.dissimilarity(np.array([t.phi for t in self.trials]))


def span_ticks(config: DaemonConfig) -> int:
    spec = fes_spec(config)
    return round(float(spec.safety["episode_timeout_s"]) * spec.rate_hz)


def _episode(
    config: DaemonConfig, duration_s: float, seed: int, policy: bytes, fitness: Fitness | None, rest_s: float
) -> tuple[Episode, Fitness, Fitness]:
    """`run_episode` with the subject's fatigue carried in (`fitness` after `rest_s` at rest) and each
    muscle's fitness read at the start and at the end: the lockstep harness run directly, so that its
    plant can be reached before and after the run."""
    cfg = fresh_channels(config, "fes-session")
    spec = cfg.rig()
    harness = Lockstep(
        cfg,
        RunOptions(duration_s=duration_s, lockstep=True, use_store=False, phase_timing=False),
        initial={spec.name: load_for_rig(policy, spec, cfg.loop.base_hz)},
        seeds={spec.name: seed},
    )
    plant = harness.emulators[spec.name].plant
    if fitness is not None:
        plant.carry_fatigue(fitness, rest_s)
    start = {ch: plant.fitness(ch) for ch in CHANNELS}
    summary = harness.run()
    header, rows = harness.daemon.telemetry(spec.name)
    end = {ch: plant.fitness(ch) for ch in CHANNELS}
    return Episode(summary, {spec.name: header}, {spec.name: rows}), start, end


def trial(
    config: DaemonConfig,
    policy: bytes,
    task: Task,
    controller: str,
    index: int,
    seed: int,
    fitness: Fitness | None = None,
    rest_s: float = 0.0,
) -> tuple[Trial, Fitness]:
    """One repetition through the daemon, the subject `rest_s` after leaving `fitness` (None: rested):
    the readings of the 2 s span, the rig's own measures, and each muscle's fitness at the episode's end."""
    spec = fes_spec(config)
    span = span_ticks(config)
    duration = config.warmup_s + spec.arming_timeout_s + (span + 2) / spec.rate_hz
    episode, began, after = _episode(config, duration, seed, policy, fitness, rest_s)
    rep: Repetition = repetition(episode)
    m = rep.metrics
    # The span's samples: the reading as running began (tick p0 − 1 is the start) to the last one in it.
    phi = rep.readings[:span, 0]
    phidot = rep.readings[:span, 1]
    rules = fes_metrics.MetricRules(
        band_deg=float(spec.safety["brake_tolerance_deg"]),
        velocity_tol_deg_s=float(spec.safety["brake_velocity_deg_s"]),
    )
    settled = m.get("setting_time_s")
    i_set = None if settled is None else round(settled * spec.rate_hz) - 1
    smooth = fes_metrics.smoothness(phidot, i_set)
    start = float(m["start_angle_deg"]) if m.get("start_angle_deg") is not None else float(phi[0])
    result = Trial(
        controller=controller,
        task=task.name,
        subject=task.subject,
        level=task.level,
        target_deg=task.target_deg,
        index=index,
        seed=seed,
        phi=phi.tolist(),
        phidot=phidot.tolist(),
        phiddot=rep.readings[:span, 2].tolist(),
        codes=rep.codes[:span].tolist(),
        signed_width_us=rep.signed_width_us[:span].tolist(),
        e_abs_deg=float(m["final_error_deg"]) if m.get("final_error_deg") is not None else math.nan,
        smoothness=smooth,
        i_set_s=None if settled is None else float(settled),
        overshoot=fes_metrics.overshoots(phi, start, task.target_deg, rules),
        overshoot_deg=float(m.get("overshoot_deg") or 0.0),
        pulses=dict(m.get("pulses", {})),
        agonist_fitness=float(began[task.agonist]),
    )
    return result, after


def repetition_seed(session_seed: int, subject: int, index: int) -> int:
    return int(np.random.SeedSequence([session_seed, subject, index]).generate_state(1, np.uint64)[0] >> 1)


def run_task(
    config: DaemonConfig,
    task: Task,
    controller: str,
    policy: bytes,
    repetitions: int = 10,
    seed: int = 0,
    progress: Callable[[], None] | None = None,
    *,
    fitness: Fitness | None = None,
    first_rest_s: float = 0.0,
    rest_s: float = Protocol.rest_s,
) -> TaskResult:
    """One block: `repetitions` of a task, `rest_s` apart, on the subject as `fitness` left them
    `first_rest_s` before the first (None: rested)."""
    cfg = task_config(config, task)
    out = TaskResult(controller, task)
    rest = first_rest_s
    for k in range(repetitions):
        rep_seed = repetition_seed(seed, task.subject, k)
        t, fitness = trial(cfg, policy, task, controller, k, rep_seed, fitness, rest)
        out.trials.append(t)
        rest = rest_s
        if progress is not None:
            progress()
    out.fitness_end = dict(fitness or {})
    return out


def run_session(
    config: DaemonConfig,
    subject: int,
    tasks: dict[str, Task],
    policies: dict[tuple[str, str], bytes],
    protocol: Protocol = Protocol(),
    seed: int = 0,
    progress: Callable[[], None] | None = None,
) -> list[TaskResult]:
    """One subject's testing session: the protocol's blocks in order on one person, starting rested;
    `tasks` by level, `policies` by (level, controller); blocks without a policy are skipped."""
    results = []
    fitness: Fitness | None = None
    for level, controller in protocol.order:
        if level not in tasks or (level, controller) not in policies:
            continue
        task = tasks[level]
        if task.subject != subject:
            raise ValueError(f"task {task.name} is not subject {subject}'s")
        block = run_task(
            config,
            task,
            controller,
            policies[(level, controller)],
            protocol.repetitions,
            seed,
            progress,
            fitness=fitness,
            first_rest_s=protocol.recovery_s,
            rest_s=protocol.rest_s,
        )
        fitness = block.fitness_end
        results.append(block)
    return results
