"""Workspace identification of seed 002 V-A: the tip over the six-dimensional actuation grid (Fig. 6).

The grid is 6 values per actuator, evenly over 0–90° for the winches and 0.9–1.7 bar for the chambers
(6⁶ = 46,656 points; the paper's text gives 15° and 0.2 bar steps, which make 7³·5³ = 42,875, so its
count is kept and the steps are not), walked in the snake order of `workspace.snake_order`, where
consecutive points differ in one actuator by one step. The walk is cut into contiguous stretches, one
task each, so the result depends on the stretches, never on the backend or its worker count.

Two sources, labelled in every output:
- "daemon": through the daemon and the wire in lockstep (episode API): a `setpoints` policy holds each
  point for `hold_s` (the paper's 2 Hz: 0.5 s) and the tracker's reading at the end of the hold is the
  point's tip; the first point of a stretch gets `first_settle_s` from the rest pose.
- "plant": MuJoCo alone, each point settled to rest with the servo and valve lags skipped (a quick look).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.device_sim.rigs.soft_arm import workspace
from spinal.rt import strict_json
from spinal.tools.identify import soft_rig
from spinal.tools.identify.soft_stiffness import plant_for
from spinal.tools.learn.backends import Backend

SOURCES = ("daemon", "plant")
PAPER_EXTENT_CM = (29.0, 27.6, 20.0)


@dataclass(frozen=True)
class GridSettings:
    """What to walk and how: grid levels, source, stretches, and the daemon's hold per point."""

    source: str = "daemon"
    levels: int = workspace.LEVELS
    stretches: int = 96
    hold_s: float = 0.5  # seed 002 V-A: points collected at 2 Hz
    first_settle_s: float = 2.0
    limit: int | None = None  # walk only the first `limit` points of the snake (a sample)

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source {self.source!r} not in {SOURCES}")
        if self.hold_s * soft_rig.RATE_HZ < 2 or self.levels < 2 or self.stretches < 1:
            raise ValueError("hold at least 2 ticks (0.04 s), 2 levels and 1 stretch")


@dataclass(frozen=True)
class Stretch:
    """One task: points [start, stop) of the snake."""

    settings: GridSettings
    config_path: str
    seed: int
    start: int
    stop: int


@dataclass
class StretchResult:
    tips_mm: np.ndarray  # (n, 3)
    cpu_s: float
    simulated_s: float


def grid(settings: GridSettings) -> tuple[np.ndarray, np.ndarray]:
    """Servo angles (deg) and pressures (bar) of the walk, in snake order."""
    order = workspace.snake_order(settings.levels)
    servo = np.linspace(0.0, 90.0, settings.levels)[order[:, :3]]
    bar = np.linspace(0.9, 1.7, settings.levels)[order[:, 3:]]
    if settings.limit is not None:
        servo, bar = servo[: settings.limit], bar[: settings.limit]
    return servo, bar


def _on_plant(task: Stretch, servo: np.ndarray, bar: np.ndarray) -> np.ndarray:
    plant = plant_for(task.seed)
    return np.array(list(workspace.sweep(plant, servo, bar)))


def _through_daemon(task: Stretch, servo: np.ndarray, bar: np.ndarray) -> tuple[np.ndarray, float]:
    s = task.settings
    hold = round(s.hold_s * soft_rig.RATE_HZ)
    first = round(s.first_settle_s * soft_rig.RATE_HZ)
    starts = first + hold * np.arange(len(servo)) - hold
    starts[0] = 0
    steps = [(t / soft_rig.RATE_HZ, (*sv, *b)) for t, sv, b in zip(starts, servo, bar, strict=True)]
    last = hold if len(servo) > 1 else first
    ends = np.append(starts[1:], starts[-1] + last)  # the reading just before the next point is commanded
    duration = soft_rig.ARMING_MARGIN_S + (ends[-1] + 2) / soft_rig.RATE_HZ
    cfg = soft_rig.rig_config(task.config_path)
    episode = run_episode(cfg, duration, seed=task.seed, policy=soft_rig.hold_policy(steps, "workspace-grid"))
    rows = soft_rig.running(episode)
    if len(rows) <= ends[-1]:
        raise RuntimeError(f"the rig ran {len(rows)} ticks, the walk needs {ends[-1] + 1}")
    return soft_rig.observed(episode, rows[ends], soft_rig.TIP), duration


def run_stretch(task: Stretch) -> StretchResult:
    """One stretch of the walk (a worker's task)."""
    cpu = time.process_time()
    servo, bar = grid(task.settings)
    servo, bar = servo[task.start : task.stop], bar[task.start : task.stop]
    if task.settings.source == "plant":
        tips, simulated = _on_plant(task, servo, bar), 0.0
    else:
        tips, simulated = _through_daemon(task, servo, bar)
    return StretchResult(tips, time.process_time() - cpu, simulated)


CLOUD_EVERY = 8  # the saved summary's thinned cloud: 5,832 of the 46,656 points, start first


@dataclass
class Workspace:
    """The point cloud and how it was collected."""

    settings: GridSettings
    seed: int
    servo_deg: np.ndarray  # (N, 3) snake order
    pressure_bar: np.ndarray  # (N, 3)
    tip_mm: np.ndarray  # (N, 3)
    wall_s: float
    cpu_s: float  # summed over workers
    simulated_s: float
    backend: str
    workers: int

    @property
    def extent_mm(self) -> np.ndarray:
        return workspace.extent_mm(self.tip_mm)

    def summary(self) -> dict[str, Any]:
        ext = self.extent_mm
        return {
            "what": "seed 002 V-A workspace: tip position over the 6-dimensional actuation grid",
            "source": self.settings.source,
            "settings": asdict(self.settings),
            "emulator_seed": self.seed,
            "points": len(self.tip_mm),
            "extent_mm": np.round(ext, 2).tolist(),
            "extent_cm": np.round(ext / 10.0, 2).tolist(),
            "paper_extent_cm": list(PAPER_EXTENT_CM),
            "min_mm": np.round(self.tip_mm.min(axis=0), 2).tolist(),
            "max_mm": np.round(self.tip_mm.max(axis=0), 2).tolist(),
            "start_tip_mm": np.round(self.tip_mm[0], 2).tolist(),
            "max_offset_mm": round(float(np.hypot(self.tip_mm[:, 0], self.tip_mm[:, 1]).max()), 2),
            "backend": self.backend,
            "workers": self.workers,
            "wall_s": round(self.wall_s, 1),
            "cpu_s": round(self.cpu_s, 1),
            "simulated_s": round(self.simulated_s, 1),
            "ms_per_point_wall": round(1e3 * self.wall_s / len(self.tip_mm), 2),
        }

    def save(self, out: Path) -> tuple[Path, Path]:
        """`workspace.json` (summary, and every CLOUD_EVERY-th point of the walk for a figure) and
        `workspace.csv` (every point) in `out`."""
        out.mkdir(parents=True, exist_ok=True)
        js, csv = out / "workspace.json", out / "workspace.csv"
        cloud = np.round(self.tip_mm[::CLOUD_EVERY], 2).tolist()
        doc = {**self.summary(), "cloud_every": CLOUD_EVERY, "cloud_mm": cloud}
        strict_json.write(js, doc, indent=None, compact=True)
        table = np.column_stack([self.servo_deg, self.pressure_bar, self.tip_mm])
        header = "T1_deg,T2_deg,T3_deg,P1_bar,P2_bar,P3_bar,x_mm,y_mm,z_mm"
        np.savetxt(csv, table, delimiter=",", header=header, comments="", fmt="%.4f")
        return js, csv


def identify(
    settings: GridSettings,
    backend: Backend,
    config_path: Path | str = soft_rig.DEFAULT_CONFIG,
    seed: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> Workspace:
    """The whole walk on the backend; `progress(points)` after each batch of stretches."""
    cfg = soft_rig.rig_config(config_path)
    seed = soft_rig.emulator_seed(cfg) if seed is None else seed
    servo, bar = grid(settings)
    edges = np.linspace(0, len(servo), min(settings.stretches, len(servo)) + 1).astype(int)
    path = str(Path(config_path).resolve())
    tasks = [Stretch(settings, path, seed, int(a), int(b)) for a, b in itertools.pairwise(edges)]
    wall = time.perf_counter()
    results: list[StretchResult] = []
    batch = max(1, backend.workers)
    for i in range(0, len(tasks), batch):
        part = backend.map(run_stretch, tasks[i : i + batch])
        results.extend(part)
        if progress is not None:
            progress(sum(t.stop - t.start for t in tasks[i : i + batch]))
    return Workspace(
        settings,
        seed,
        servo,
        bar,
        np.concatenate([r.tips_mm for r in results]),
        time.perf_counter() - wall,
        sum(r.cpu_s for r in results),
        sum(r.simulated_s for r in results),
        backend.name,
        backend.workers,
    )
