"""What the learned policies do, replayed through the daemon's stack on fresh emulator seeds: the switch
travel of experiment 2 and DMP task 1 (target: at least 95 % of its 2.75 cm), and for experiment 3
whether the finger holds the switch at the edge of contact at the end (target: the pad still touches
the lever and the switch sits within 2 mm of x_reach, the lowest point the demonstration's flexion keeps
contact at, found kinematically on the plant's own geometry). Each replay also reports where the pad last
touched the lever (for experiment 2's throw, the x_reach its own posture had).

    .venv/bin/python -m bench.pi2_learned RUN_DIR [RUN_DIR ...]   (folders written by `spinal train`)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import emit, machine
from spinal.device_sim.lockstep import Lockstep, fresh_channels
from spinal.device_sim.rigs.finger.demonstration import reach_limit
from spinal.device_sim.rigs.finger.plant import FingerPlant
from spinal.firmware_host.daemon import RunOptions
from spinal.firmware_host.policy_loader import load_for_rig
from spinal.firmware_host.supervisor import RUNNING
from spinal.policies.bundle import unpack_bundle
from spinal.tools.train.finger_rollout import RigTask, task_config

TRAVEL_M = FingerPlant.TRAVEL
REPLAY_SEEDS = (101, 102, 103)


def x_reach() -> float:
    """x_reach of the demonstration's flexion, on the plant's own geometry."""
    return reach_limit(FingerPlant())


def run_task(run_dir: Path) -> tuple[bytes, RigTask]:
    """A run's policy file and the world it was trained in (from the file's provenance)."""
    summary = json.loads((run_dir / "summary.json").read_text())
    data = (run_dir / summary["files"]["policy"]).read_bytes()
    raw = dict(unpack_bundle(data).manifest.provenance["task"])
    raw["emulator"] = tuple(tuple(kv) for kv in raw["emulator"])
    raw.pop("knob", None)
    return data, RigTask(**raw)


def replay(data: bytes, task: RigTask, seed: int) -> dict[str, Any]:
    """One noise-free episode of a policy file, with the plant's contact sampled every tick."""
    cfg = fresh_channels(task_config(task), "replay")
    spec = cfg.rig()
    loaded = load_for_rig(data, spec, cfg.loop.base_hz)
    duration = cfg.warmup_s + 0.06 + task.ticks / spec.rate_hz
    h = Lockstep(
        cfg,
        RunOptions(duration_s=duration, lockstep=True),
        initial={spec.name: loaded},
        seeds={spec.name: seed},
    )
    emu = h.emulators[spec.name]
    samples: list[tuple[int, bool, float]] = []
    h.clock.add_listener(lambda t: samples.append((t, emu.plant.in_contact(), emu.plant.switch_position())))
    h.run()
    _, rows = h.daemon.telemetry(spec.name)
    start = int(np.flatnonzero(rows["state"] == RUNNING)[0])
    t0, t_end = int(rows["t_ns"][start]), int(rows["t_ns"][start + task.ticks - 1])
    inside = [s for s in samples if t0 <= s[0] <= t_end]
    touching = [s[2] for s in inside if s[1]]
    x = rows["switch_m"][start : start + task.ticks]
    return {
        "travel_cm": round(100 * float(x[0] - x.min()), 3),
        "end_travel_cm": round(100 * float(x[0] - x[-1]), 3),
        "end_x_m": round(float(inside[-1][2]), 5),
        "contact_at_end": bool(inside[-1][1]),
        "contact_share": round(float(np.mean([s[1] for s in inside])), 3),
        "last_contact_x_m": round(float(touching[-1]), 5) if touching else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    reach = x_reach()
    figures: dict[str, Any] = {
        "machine": machine(),
        "x_reach_m": round(reach, 5),
        "x_reach_travel_cm": round(100 * (FingerPlant.X_MAX - reach), 3),
    }
    for run_dir in args.runs:
        summary = json.loads((run_dir / "summary.json").read_text())
        data, task = run_task(run_dir)
        if task.task != "switch":
            continue
        replays = [replay(data, task, s) for s in REPLAY_SEEDS]
        spring = dict(task.emulator).get("spring_k_n_per_m", 0.0)
        row: dict[str, Any] = {"setup": summary["setup"], "seed": summary["seed"], "replays": replays}
        if spring:
            row["held_at_edge"] = all(
                r["contact_at_end"] and abs(r["end_x_m"] - reach) <= 0.002 for r in replays
            )
        else:
            row["travel_share"] = round(min(r["travel_cm"] for r in replays) / (100 * TRAVEL_M), 3)
            row["at_least_95_percent"] = row["travel_share"] >= 0.95
        figures[f"{summary['setup']}-seed{summary['seed']}"] = row
    emit("pi2_learned", figures)


if __name__ == "__main__":
    main()
