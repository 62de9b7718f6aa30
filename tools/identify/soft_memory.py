"""The memory of seed 002 V-C: the motor-space → task-space table the SARSA agents learn on.

For each bending configuration (I and II of V-B) the configuration's released servos are held at 50°
and all three chambers take every combination of 0.9 … 1.7 bar in 0.2 bar steps (125 per
configuration); each entry records the tip position (the tracker) and the axial stiffness (force at
1 cm over 1 cm of the slider-crank's push). The two configurations differ in one servo only (T2: 50° in
I, 0° in II), which is the one the tendon agent switches (V-E).

The tracker's origin: the paper's Aurora field generator sits about 0.4 m from the module (its tile
ranges put R at 0.36–0.46 m, θ at 0–90°). Our tracker reads in the module frame, so the state uses
TRACKER_ORIGIN_MM below, a fixed offset that puts the straight module's tip at R = 0.41 m, φ = 45°,
θ = 45°; the module's whole workspace then lies inside the paper's R, φ, θ ranges.

`source` says how the table was collected: "plant" (MuJoCo alone, rest poses with the lags skipped) or
"daemon" (through the daemon, the Dynamixel wire and the emulated devices, in lockstep).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinal.device_sim.episode import run_episode
from spinal.policies.tile_q import spherical_state
from spinal.rt import strict_json
from spinal.tools.identify import soft_rig
from spinal.tools.identify.soft_stiffness import plant_for
from spinal.tools.learn.backends import Backend

CONFIG_SERVO_DEG: dict[str, tuple[float, float, float]] = {"I": (0.0, 50.0, 50.0), "II": (0.0, 0.0, 50.0)}
LEVELS_BAR = np.round(np.arange(0.9, 1.7 + 1e-9, 0.2), 10)
TRACKER_ORIGIN_MM = np.array([-205.0, -205.0, -140.0])  # |(0, 0, 150) − origin| = 410 mm at 45°, 45°
TRACKER_MODULE_TIP_MM = np.array([0.0, 0.0, 150.0])


@dataclass(frozen=True)
class Memory:
    """Tip (mm, module frame) and axial stiffness (N/cm) per configuration and P1, P2, P3 level."""

    configs: tuple[str, ...]
    servo_deg: np.ndarray  # (C, 3)
    levels_bar: np.ndarray  # (L,)
    tip_mm: np.ndarray  # (C, L, L, L, 3)
    stiffness_n_per_cm: np.ndarray  # (C, L, L, L)
    source: str
    seed: int

    @property
    def size(self) -> int:
        return int(self.stiffness_n_per_cm.size)

    @property
    def switching_servo(self) -> int:
        """The one servo whose angle differs between the configurations (the tendon agent's)."""
        differs = np.flatnonzero(np.ptp(self.servo_deg, axis=0) > 0)
        if differs.size != 1:
            raise ValueError(
                f"configurations {self.configs} must differ in exactly one servo: {self.servo_deg}"
            )
        return int(differs[0])

    def flat_tip(self) -> np.ndarray:
        return self.tip_mm.reshape(-1, 3)

    def flat_stiffness(self) -> np.ndarray:
        return self.stiffness_n_per_cm.reshape(-1)

    def index(self, config: int, levels: tuple[int, int, int]) -> int:
        """Flat index of an entry (the SARSA state number)."""
        n = self.levels_bar.size
        return ((config * n + levels[0]) * n + levels[1]) * n + levels[2]

    def entry(self, s: int) -> tuple[int, tuple[int, int, int]]:
        n = self.levels_bar.size
        c, rest = divmod(s, n**3)
        i, rest = divmod(rest, n * n)
        j, k = divmod(rest, n)
        return c, (i, j, k)

    def actuation(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Servo angles (deg) and pressures (bar) of entry s."""
        c, lv = self.entry(s)
        return self.servo_deg[c].copy(), self.levels_bar[list(lv)].copy()

    def state(self) -> np.ndarray:
        """(N, 4) tile-coder inputs of every entry: R (m), φ (deg), θ (deg), S (N/cm)."""
        return np.column_stack([spherical_state(self.flat_tip(), TRACKER_ORIGIN_MM), self.flat_stiffness()])

    def digest(self) -> str:
        """SHA-256 of the table's numbers: the data hash in a policy's provenance."""
        h = hashlib.sha256()
        for a in (self.servo_deg, self.levels_bar, self.tip_mm, self.stiffness_n_per_cm):
            h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
        return h.hexdigest()

    def as_dict(self, check: dict[str, Any] | None = None) -> dict[str, Any]:
        entries = []
        for s in range(self.size):
            servo, bar = self.actuation(s)
            entries.append(
                {
                    "config": self.configs[self.entry(s)[0]],
                    "servo_deg": servo.tolist(),
                    "pressure_bar": np.round(bar, 3).tolist(),
                    "tip_mm": np.round(self.flat_tip()[s], 4).tolist(),
                    "stiffness_n_per_cm": round(float(self.flat_stiffness()[s]), 4),
                }
            )
        return {
            "what": "seed 002 V-C memory: tip position and axial stiffness per actuation",
            "source": self.source,
            "seed": self.seed,
            "configs": {c: self.servo_deg[i].tolist() for i, c in enumerate(self.configs)},
            "levels_bar": self.levels_bar.tolist(),
            "tracker_origin_mm": TRACKER_ORIGIN_MM.tolist(),
            "sha256": self.digest(),
            **({"plant_check": check} if check is not None else {}),
            "entries": entries,
        }

    def save(self, path: Path, check: dict[str, Any] | None = None) -> None:
        """The table as JSON; `check` (see `plant_check`) is kept beside it."""
        strict_json.write(path, self.as_dict(check))

    @staticmethod
    def load(path: Path) -> Memory:
        doc = json.loads(Path(path).read_text())
        configs = tuple(doc["configs"])
        levels = np.array(doc["levels_bar"], dtype=np.float64)
        n = levels.size
        tip = np.array([e["tip_mm"] for e in doc["entries"]], dtype=np.float64)
        stiff = np.array([e["stiffness_n_per_cm"] for e in doc["entries"]], dtype=np.float64)
        shape = (len(configs), n, n, n)
        return Memory(
            configs,
            np.array([doc["configs"][c] for c in configs], dtype=np.float64),
            levels,
            tip.reshape((*shape, 3)),
            stiff.reshape(shape),
            str(doc["source"]),
            int(doc["seed"]),
        )


SETTLE_S = 2.5  # through the daemon: hold the actuation this long from the rest pose, then push
PUSH_S = 1.2  # the slider-crank reaches 1 cm in 0.85 s


@dataclass(frozen=True)
class EntryTask:
    """One memory entry to measure: on the plant of `seed`, or through the daemon of `config_path`."""

    source: str
    config_path: str
    seed: int
    servo_deg: tuple[float, float, float]
    pressure_bar: tuple[float, float, float]


def measure_entry(task: EntryTask) -> tuple[np.ndarray, float]:
    """(tip mm, axial N/cm) of one entry (a worker's task).

    plant: rest pose from reset with the lags skipped, then the push on the plant. daemon: the actuation
    held by a `setpoints` policy for SETTLE_S, then the rig's probe pushes 1 cm; the tracker's reading
    just before the push and the probe's force at 1 cm come from the rig's task metrics.
    """
    if task.source == "plant":
        plant = plant_for(task.seed)
        plant.reset()
        tip = plant.equilibrium_tip_mm(np.array(task.servo_deg), np.array(task.pressure_bar)).copy()
        x, f = plant.probe_curve("axial")
        return tip, float(f[-1] / (x[-1] / 10.0))
    cfg = soft_rig.rig_config(
        task.config_path, probe={"push_at_s": SETTLE_S, "axis": "axial", "depth_mm": 10.0}
    )
    policy = soft_rig.hold_policy([(0.0, (*task.servo_deg, *task.pressure_bar))], "memory-entry")
    episode = run_episode(cfg, soft_rig.ARMING_MARGIN_S + SETTLE_S + PUSH_S, seed=task.seed, policy=policy)
    metrics = episode.metrics()
    if metrics["stiffness_n_per_cm"] is None or metrics["tip_at_push_mm"] is None:
        raise RuntimeError(f"entry {task}: the probe did not measure ({metrics['headline']})")
    return np.array(metrics["tip_at_push_mm"], dtype=np.float64), float(metrics["stiffness_n_per_cm"])


def entry_tasks(
    source: str, config_path: Path | str, seed: int, configs: tuple[str, ...] = ("I", "II")
) -> list[EntryTask]:
    path = str(Path(config_path).resolve())
    return [
        EntryTask(source, path, seed, CONFIG_SERVO_DEG[c], tuple(float(b) for b in bars))
        for c in configs
        for bars in itertools.product(LEVELS_BAR, repeat=3)
    ]


def build_memory(
    results: list[tuple[np.ndarray, float]], seed: int, source: str, configs: tuple[str, ...] = ("I", "II")
) -> Memory:
    """The table from per-entry results in `entry_tasks` order."""
    n = LEVELS_BAR.size
    shape = (len(configs), n, n, n)
    tip = np.array([r[0] for r in results], dtype=np.float64).reshape((*shape, 3))
    stiff = np.array([r[1] for r in results], dtype=np.float64).reshape(shape)
    servo = np.array([CONFIG_SERVO_DEG[c] for c in configs])
    return Memory(configs, servo, LEVELS_BAR.copy(), tip, stiff, source, seed)


def collect(
    backend: Backend,
    source: str = "daemon",
    config_path: Path | str = soft_rig.DEFAULT_CONFIG,
    seed: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> Memory:
    """All 250 entries on the backend; the seed defaults to the config's emulator seed (the rig's build)."""
    if source not in ("daemon", "plant"):
        raise ValueError(f"memory source {source!r}: daemon or plant")
    seed = soft_rig.emulator_seed(soft_rig.rig_config(config_path)) if seed is None else seed
    tasks = entry_tasks(source, config_path, seed)
    results: list[tuple[np.ndarray, float]] = []
    batch = max(1, 4 * backend.workers)
    for i in range(0, len(tasks), batch):
        part = backend.map(measure_entry, tasks[i : i + batch])
        results.extend(part)
        if progress is not None:
            progress(len(part))
    return build_memory(results, seed, source)


def plant_check(memory: Memory, backend: Backend) -> dict[str, Any]:
    """The same entries on the plant of the memory's build (rest poses, lags skipped, the plant's probe):
    how far the daemon's readings (tracker noise, counts, the lags' path) lie from the module's own."""
    plant = collect(backend, "plant", seed=memory.seed)
    tip = np.linalg.norm(memory.flat_tip() - plant.flat_tip(), axis=1)
    stiff = np.abs(memory.flat_stiffness() - plant.flat_stiffness())
    return {
        "tip_mm": {"median": round(float(np.median(tip)), 4), "max": round(float(tip.max()), 4)},
        "stiffness_n_per_cm": {
            "median": round(float(np.median(stiff)), 4),
            "max": round(float(stiff.max()), 4),
        },
    }
