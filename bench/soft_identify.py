"""The 46,656-point workspace identification (seed 002 V-A) in lockstep through the daemon and the wire,
sequential against the process pool, with the plant-only fast path beside it.

By default a sample is timed: `--stretches` contiguous stretches of `--points` points each, spread
evenly over the snake walk (the servos move slowly along it, so a stretch from the start alone would
only move the chambers); the same stretches run in this process and on a pool of `--workers`, and each
is projected to the full grid from its CPU time per point. `--full` walks the whole grid through the
daemon on the pool (tens of minutes on 2 cores). Target (issue 11): the grid in at most 10 minutes here.
The machine is shared: load averages and CPU times are printed with every wall time.
    .venv/bin/python -m bench.soft_identify [--points 150] [--stretches 4] [--hold-s 0.5] [--full]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from bench.common import ROOT, emit, machine
from spinal.tools.identify import soft_workspace
from spinal.tools.learn.backends import make_backend

CONFIG = ROOT / "configs" / "soft.toml"
GRID = 6**6


def _sample(source: str, points: int, stretches: int, hold_s: float) -> list[soft_workspace.Stretch]:
    settings = soft_workspace.GridSettings(source=source, hold_s=hold_s)
    starts = np.linspace(0, GRID - points, stretches).astype(int)
    return [soft_workspace.Stretch(settings, str(CONFIG), 1, int(s), int(s) + points) for s in starts]


def _timed(kind: str, workers: int, tasks: list[soft_workspace.Stretch]) -> dict[str, object]:
    load = os.getloadavg()
    with make_backend(kind, workers=workers) as backend:
        wall = time.perf_counter()
        results = backend.map(soft_workspace.run_stretch, tasks)
        wall = time.perf_counter() - wall
    points = sum(t.stop - t.start for t in tasks)
    cpu = sum(r.cpu_s for r in results)
    return {
        "backend": kind,
        "workers": backend.workers,
        "points": points,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "cpu_ms_per_point": round(1e3 * cpu / points, 2),
        "wall_ms_per_point": round(1e3 * wall / points, 2),
        "projected_grid_wall_min": round(wall / points * GRID / 60.0, 1),
        "projected_grid_min_on_2_free_cores": round(cpu / points * GRID / 2 / 60.0, 1),
        "simulated_s": round(sum(r.simulated_s for r in results), 1),
        "load_average_at_start": [round(v, 2) for v in load],
        "tips": np.concatenate([r.tips_mm for r in results]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=150, help="points per stretch of the sample")
    parser.add_argument("--stretches", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--hold-s", type=float, default=0.5, help="the daemon's hold per point (2 Hz)")
    parser.add_argument("--full", action="store_true", help="also walk the whole grid through the daemon")
    args = parser.parse_args()
    figures: dict[str, object] = {"machine": machine(), "hold_s": args.hold_s}
    daemon_tasks = _sample("daemon", args.points, args.stretches, args.hold_s)
    plant_tasks = _sample("plant", args.points, args.stretches, args.hold_s)
    sequential = _timed("local", 1, daemon_tasks)
    pool = _timed("process", args.workers, daemon_tasks)
    plant = _timed("local", 1, plant_tasks)
    daemon_tips = sequential.pop("tips")
    same = bool(np.array_equal(daemon_tips, pool.pop("tips")))
    error = np.linalg.norm(daemon_tips - plant.pop("tips"), axis=1)
    figures["daemon_sequential"] = sequential
    figures["daemon_process_pool"] = pool
    figures["pool_equals_sequential"] = same
    figures["plant_fast_path_sequential"] = plant
    figures["daemon_minus_plant_mm"] = {
        "median": round(float(np.median(error)), 3),
        "p95": round(float(np.percentile(error, 95)), 3),
        "max": round(float(error.max()), 3),
    }
    figures["speedup_pool_over_sequential_wall"] = round(sequential["wall_s"] / pool["wall_s"], 2)
    if args.full:
        settings = soft_workspace.GridSettings(source="daemon", hold_s=args.hold_s)
        with make_backend("process", workers=args.workers) as backend:
            ws = soft_workspace.identify(settings, backend, CONFIG)
        figures["daemon_full_grid"] = {k: v for k, v in ws.summary().items() if k != "settings"}
    figures["target_grid_min"] = 10.0
    emit("soft_identify", figures)


if __name__ == "__main__":
    main()
