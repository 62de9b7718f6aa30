"""Stiffness characterisation of seed 002 V-B (Fig. 7 axial, Fig. 8 lateral), on the emulated module.

For each base configuration (I: T2 and T3 released, P1 between them inflated; II: T3 released, P1 and
P2 either side of it inflated; III: all three of each), for tendon releases of 30° and 50°, the chambers
go from 0.9 to 1.7 bar in 0.2 bar steps (the others stay at 0° and 0 bar) and the slider-crank pushes
the tip (axially or laterally) while the load cell reads the force: one force–displacement curve each.
Configuration III is pushed 1 cm (the paper stops there for buckling), I and II 2 cm. Stiffness is the
force at 1 cm over 1 cm (V-C). The paper repeats each reading three times; the emulator is
deterministic for a seed, so a repeat here would be the same curve and is not run.

This runs on the plant (MuJoCo alone, rest poses with the lags skipped, the probe at 500 Hz), labelled
`source = "plant"`: a force–displacement curve needs the probe at the physics rate, finer than the
daemon's 50 Hz rows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from spinal.device_sim.rigs.soft_arm.plant import SoftArmPlant
from spinal.tools.learn.backends import Backend

CONFIGS: tuple[str, ...] = ("I", "II", "III")
RELEASES_DEG: tuple[float, ...] = (30.0, 50.0)
PRESSURES_BAR: tuple[float, ...] = (0.9, 1.1, 1.3, 1.5, 1.7)
AXES: tuple[str, ...] = ("axial", "lateral")
DEPTH_MM = {"I": 20.0, "II": 20.0, "III": 10.0}
# Seed 002 V-B: "the force variability (maximum increase in axial force) in each configuration".
PAPER_AXIAL_VARIABILITY_PCT = {30.0: {"I": 50, "II": 126, "III": 60}, 50.0: {"I": 100, "II": 222, "III": 123}}


def base_config(name: str, release_deg: float, bar: float) -> tuple[np.ndarray, np.ndarray]:
    """Winch angles (T1-T3, deg) and set pressures (P1-P3, bar) of a base configuration (V-B)."""
    servo = {"I": (0, release_deg, release_deg), "II": (0, 0, release_deg), "III": (release_deg,) * 3}[name]
    pressure = {"I": (bar, 0, 0), "II": (bar, bar, 0), "III": (bar,) * 3}[name]
    return np.array(servo, float), np.array(pressure, float)


@dataclass(frozen=True)
class CurveTask:
    """One push: which configuration, release, pressure and axis, on the plant of `seed`."""

    seed: int
    config: str
    release_deg: float
    bar: float
    axis: str
    depth_mm: float


@dataclass
class Curve:
    """Probe displacement (mm) and force (N) at every physics step, and the stiffness at 1 cm (N/cm)."""

    task: CurveTask
    displacement_mm: np.ndarray
    force_n: np.ndarray

    @property
    def stiffness_n_per_cm(self) -> float:
        return float(np.interp(10.0, self.displacement_mm, self.force_n))

    def as_dict(self, every: int = 10) -> dict[str, Any]:
        """The curve thinned to every `every`-th sample for a JSON file a person can read."""
        return {
            **asdict(self.task),
            "stiffness_n_per_cm": round(self.stiffness_n_per_cm, 4),
            "displacement_mm": np.round(self.displacement_mm[::every], 3).tolist(),
            "force_n": np.round(self.force_n[::every], 4).tolist(),
        }

    @staticmethod
    def from_dict(doc: dict[str, Any]) -> Curve:
        """A curve read back from `as_dict` (thinned as it was written)."""
        fields = {k: doc[k] for k in ("seed", "config", "release_deg", "bar", "axis", "depth_mm")}
        return Curve(CurveTask(**fields), np.array(doc["displacement_mm"]), np.array(doc["force_n"]))


@lru_cache(maxsize=2)
def plant_for(seed: int) -> SoftArmPlant:
    """One plant per seed per process (workers measure many entries on it, each from reset)."""
    return SoftArmPlant(seed)


def run_curve(task: CurveTask) -> Curve:
    """Rest pose under the configuration (from reset), then the slider-crank's push (a worker's task)."""
    plant = plant_for(task.seed)
    plant.reset()
    plant.equilibrium_tip_mm(*base_config(task.config, task.release_deg, task.bar))
    x, f = plant.probe_curve(task.axis, task.depth_mm * 1e-3)
    return Curve(task, x, f)


def curve_tasks(
    seed: int,
    configs: Sequence[str] = CONFIGS,
    releases: Sequence[float] = RELEASES_DEG,
    pressures: Sequence[float] = PRESSURES_BAR,
    axes: Sequence[str] = AXES,
) -> list[CurveTask]:
    return [
        CurveTask(seed, c, r, p, a, DEPTH_MM[c])
        for c in configs
        for r in releases
        for a in axes
        for p in pressures
    ]


def characterise(
    backend: Backend, tasks: list[CurveTask], progress: Callable[[int], None] | None = None
) -> list[Curve]:
    """Every curve, in task order, on the backend; `progress(n)` after each batch of n."""
    out: list[Curve] = []
    batch = max(1, 2 * backend.workers)
    for i in range(0, len(tasks), batch):
        part = backend.map(run_curve, tasks[i : i + batch])
        out.extend(part)
        if progress is not None:
            progress(len(part))
    return out


def summary(curves: list[Curve]) -> dict[str, Any]:
    """Stiffness per configuration, release and axis over pressure, and the axial force variability
    (force at 1 cm, highest pressure over lowest, minus one) beside the paper's."""
    table: dict[str, Any] = {}
    for c in curves:
        t = c.task
        key = f"{t.config} {t.axis} {t.release_deg:g}deg"
        table.setdefault(key, {})[f"{t.bar:.1f}"] = round(c.stiffness_n_per_cm, 3)
    variability = {}
    for key, by_bar in table.items():
        config, axis, release = key.split()
        if axis != "axial":
            continue
        values = list(by_bar.values())
        rel = float(release.removesuffix("deg"))
        variability[key] = {
            "emulator_pct": round(100.0 * (max(values) / min(values) - 1.0), 1),
            "paper_pct": PAPER_AXIAL_VARIABILITY_PCT.get(rel, {}).get(config),
        }
    values = [c.stiffness_n_per_cm for c in curves]
    return {
        "stiffness_n_per_cm": table,
        "axial_force_variability": variability,
        "range_n_per_cm": [round(min(values), 3), round(max(values), 3)],
        "paper_range_n_per_cm": [0.3, 7.2],
    }
