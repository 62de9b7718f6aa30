"""PI² rollouts on the emulated hand through the episode API: every rollout runs the daemon's stack.

A rollout packs the task's payload into a policy file exactly as the daemon would load it, runs one
lockstep episode from the task's seed (policy → supervisor → CANSimple frames → emulated ODrives →
MuJoCo) and scores the task board's readings from the telemetry rows: the switch by seed 000 Eq. 13,
the knob by seed 001 Eq. 15. A rollout that trips (the supervisor left RUNNING, or a tendon left the
training window, `EXCURSION_MARGIN_M` inside the supervisor's) costs more than any rollout that does
not. Each process builds its `EpisodeRollout` once (the backend's initializer) and runs as many
episodes as it is handed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.firmware_host.config import DaemonConfig, load_config
from spinal.firmware_host.supervisor import RUNNING
from spinal.policies.bundle import Manifest, pack_bundle
from spinal.policies.contract import Signal
from spinal.tools.train.rollout import Rollout, RolloutTask, switch_costs

SWITCH, KNOB, KNOB_TERMINAL = "switch", "knob", "knob-terminal"
TASKS = (SWITCH, KNOB, KNOB_TERMINAL)
# The rig's envelope for every rollout: the seeds' 250 mA floor and 1800 mA cap.
ENVELOPE = {"floor_ma": 250.0, "cap_ma": 1800.0}
_ARMING_SLACK_S = 0.06  # warm-up is the config's; arming takes 3 ticks plus a heartbeat (20 ms)
# Training keeps every tendon this far inside the supervisor's excursion window (the window is the
# config's and is never widened): a real-time run moves a tendon further than its lockstep episode
# (the task 1 synergy policy learned at the window's edge reached −28.4 mm in lockstep and −30.03 mm,
# SAFE, in real time). A rollout that crosses the narrower window is scored as one the supervisor stopped.
EXCURSION_MARGIN_M = 0.003
# The highest readings a rollout's task board can give (the switch's top stop, the knob's home) plus
# a margin far beyond the readings' noise (20 µm, 1 mrad): what bounds the state cost of a rollout.
SWITCH_CEILING_M = 0.0275 + 0.001
KNOB_FLOOR_RAD = -math.radians(1.0)


class RolloutError(RuntimeError):
    """An episode that never let the policy run for the ticks its cost needs."""


@dataclass(frozen=True)
class KnobCost:
    """Seed 001 Eq. 15, q0 = q·v_t² + q_term·v_{t_N}, on the dimmer's wiper voltage v.

    The seed gives neither coefficient nor the pot's wiring; here the wiper reads `supply_v` at home
    and falls linearly to 0 over the pot's `travel_deg` of clockwise rotation, `q` makes the home
    reading cost 500 per tick (the switch's 550 at home) and `q_term` makes the terminal reading as
    costly as 300 such ticks (seed 000's q_terminal = 300·q). Task 3 sets `running = False` (v_t = 0).
    """

    supply_v: float = 5.0
    travel_deg: float = 270.0
    q: float = 20.0
    q_term: float = 300.0 * 20.0 * 5.0
    running: bool = True

    def voltage(self, angle_rad: np.ndarray) -> np.ndarray:
        return self.supply_v * (1.0 - np.degrees(angle_rad) / self.travel_deg)

    def costs(self, angle_rad: np.ndarray) -> tuple[np.ndarray, float]:
        v = self.voltage(np.asarray(angle_rad, dtype=np.float64))
        running = self.q * v**2 if self.running else np.zeros_like(v)
        return running, self.q_term * float(v[-1])


@dataclass(frozen=True)
class RigTask:
    """The world a trainer learns in, picklable for every backend: a daemon config, `[emulator]`
    overrides (experiment 3's spring), what a rollout scores and for how many policy ticks."""

    config: str
    task: str = SWITCH
    ticks: int = 400
    emulator: tuple[tuple[str, Any], ...] = ()
    knob: KnobCost = KnobCost()
    excursion_margin_m: float = EXCURSION_MARGIN_M

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task {self.task!r}: use one of {TASKS}")
        if self.ticks < 1:
            raise ValueError(f"a rollout needs at least one tick, got {self.ticks}")
        if self.excursion_margin_m < 0.0:
            raise ValueError(f"the excursion margin narrows the window, got {self.excursion_margin_m}")


def task_config(task: RigTask) -> DaemonConfig:
    """The daemon config a rollout runs: the file, its `[emulator]` overrides, no store or control."""
    cfg = load_config(Path(task.config))
    spec = cfg.rig()
    if task.emulator:
        spec = replace(spec, emulator={**spec.emulator_section(), **dict(task.emulator)})
        cfg = cfg.with_rig(spec)
    return replace(cfg, store_dir=None)


def contract_signals(kind: str, tendons: tuple[str, ...]) -> tuple[tuple[Signal, ...], tuple[Signal, ...]]:
    """What each policy kind reads and writes on the tendon rig: lengths (and velocities for a PID)."""
    obs = [Signal(f"{t}.length_m", "m") for t in tendons]
    if kind == "dmp":
        obs += [Signal(f"{t}.velocity_m_s", "m/s") for t in tendons]
    return tuple(obs), tuple(Signal(f"{t}.current_mA", "mA") for t in tendons)


def manifest_for(
    kind: str,
    tendons: tuple[str, ...],
    rate_hz: float,
    *,
    name: str = "pi2-rollout",
    version: str = "0",
    provenance: dict[str, Any] | None = None,
) -> Manifest:
    """The manifest a rollout's (or a trained) policy file carries on the finger rig kind."""
    obs, act = contract_signals(kind, tendons)
    return Manifest(name, version, "finger", rate_hz, kind, obs, act, dict(ENVELOPE), dict(provenance or {}))


class EpisodeRollout:
    """`__call__(task) -> Rollout`: one episode of the task's policy on this process's emulator."""

    def __init__(self, task: RigTask) -> None:
        self.task = task
        self.config = task_config(task)
        spec = self.config.rig()
        self.rig = spec.name
        self.tendons: tuple[str, ...] = spec.names  # type: ignore[attr-defined]
        self.rate_hz = spec.rate_hz
        self._manifests: dict[str, Manifest] = {}
        self.window_m = training_window(self.config, task.excursion_margin_m)
        self.duration_s = self.config.warmup_s + _ARMING_SLACK_S + task.ticks / self.rate_hz

    def bundle(self, kind: str, payload: bytes) -> bytes:
        """The policy file a rollout runs: what `spinal upload` would send for this payload."""
        manifest = self._manifests.get(kind)
        if manifest is None:
            manifest = self._manifests[kind] = manifest_for(kind, self.tendons, self.rate_hz)
        return pack_bundle(manifest, payload)

    def __call__(self, task: RolloutTask) -> Rollout:
        episode = run_episode(
            self.config, self.duration_s, seed=task.seed, policy=self.bundle(task.kind, task.payload)
        )
        return score(self.task, episode.headers[self.rig], episode.rows[self.rig], self.window_m)


def training_window(config: DaemonConfig, margin_m: float) -> tuple[float, float]:
    """The excursion window training keeps to: the supervisor's, `margin_m` narrower at both ends."""
    safety = config.rig().safety  # type: ignore[attr-defined]
    lo, hi = float(safety["excursion_min_m"]) + margin_m, float(safety["excursion_max_m"]) - margin_m
    if not lo < hi:
        raise ValueError(
            f"an excursion margin of {margin_m} m leaves no window inside [{lo - margin_m}, "
            f"{hi + margin_m}] m"
        )
    return lo, hi


def running_window(rows: np.ndarray, ticks: int) -> slice:
    """The `ticks` rows from the first RUNNING one: policy ticks 0..ticks−1."""
    running = np.flatnonzero(rows["state"] == RUNNING)
    if not len(running) or running[0] + ticks > len(rows):
        got = 0 if not len(running) else len(rows) - running[0]
        raise RolloutError(f"the policy ran {got} of the {ticks} ticks a rollout scores")
    return slice(int(running[0]), int(running[0]) + ticks)


def score(task: RigTask, header: dict[str, Any], rows: np.ndarray, window_m: tuple[float, float]) -> Rollout:
    """Costs and traces of one episode's rows.

    From the first tick the supervisor took out of RUNNING, or a tendon left `window_m`, the rollout
    has tripped: its remaining ticks are scored as if the task were back at home, and its terminal cost
    gains the most a rollout that never trips can cost (every tick and the terminal at the ceiling), so
    a tripped rollout's state cost exceeds any clean one's.
    """
    window = rows[running_window(rows, task.ticks)]
    names = [n for n, _ in header["meta"]["signals"]["observed"]]
    n = len([x for x in names if x.endswith(".length_m")])
    lengths = window["observed"][:, :n]
    faulted = window["state"] != RUNNING
    outside = ((lengths < window_m[0]) | (lengths > window_m[1])).any(axis=1)
    tripped = np.maximum.accumulate(faulted | outside)
    trace: dict[str, np.ndarray] = {
        "command_mA": window["command"].copy(),
        "length_m": lengths.copy(),
        "faulted": faulted,
        "tripped": tripped,
    }
    if task.task == SWITCH:
        x = window["switch_m"].astype(np.float64)
        x = np.where(tripped, x[0], x)
        costs = switch_costs(x)
        trace["switch_m"] = x
        running, terminal = costs.state_cost, costs.terminal_cost
        ceiling = switch_costs(np.full(task.ticks, SWITCH_CEILING_M))
        most = float(np.sum(ceiling.state_cost)) + ceiling.terminal_cost
    else:
        angle = window["knob_rad"].astype(np.float64)
        angle = np.where(tripped, float(angle[0]), angle)
        knob = replace(task.knob, running=task.task == KNOB)
        running, terminal = knob.costs(angle)
        trace["knob_rad"] = angle
        ceiling_run, ceiling_term = knob.costs(np.full(task.ticks, KNOB_FLOOR_RAD))
        most = float(np.sum(ceiling_run)) + ceiling_term
    if tripped[-1]:
        terminal += most
    return Rollout(running, terminal, trace, tripped=bool(tripped[-1]))


def travel(task: RigTask, trace: dict[str, np.ndarray]) -> float:
    """The task's headline of one rollout: switch travel (cm) or knob rotation (degrees) from its start."""
    if task.task == SWITCH:
        x = trace["switch_m"]
        return 100.0 * float(x[0] - np.min(x))
    a = trace["knob_rad"]
    return math.degrees(float(np.max(a) - a[0]))


def at_end(task: RigTask, trace: dict[str, np.ndarray]) -> float:
    """The headline at the rollout's last tick: where the switch or knob was left."""
    if task.task == SWITCH:
        x = trace["switch_m"]
        return 100.0 * float(x[0] - x[-1])
    a = trace["knob_rad"]
    return math.degrees(float(a[-1] - a[0]))


_worker: EpisodeRollout | None = None


def init_worker(task: RigTask) -> None:
    """Per-process state for a backend's initializer: the config and its emulator's model, warmed by one
    short episode so the first timed rollout does not pay for compiling the model."""
    global _worker
    _worker = EpisodeRollout(task)
    run_episode(_worker.config, _worker.config.warmup_s + 0.05, seed=0)


def run_in_worker(task: RolloutTask) -> Rollout:
    """The rollout function every backend maps: `EpisodeRollout` of this process's initializer."""
    if _worker is None:
        raise RuntimeError("init_worker() has not run in this process")
    return _worker(task)
