"""Cooperative SARSA(λ): wall and CPU time of seed 002's whole learning schedule (300 episodes × 20
trials) for each of the evaluation's four main targets, from the paper's start, on the memory.

Target (issue 11): the schedule for one target in at most 30 s on this machine. The machine is shared,
so load averages and CPU times are printed with the wall times.
    .venv/bin/python -m bench.sarsa_schedule [--memory out/soft/memory.json] [--seeds 3] [--quick]
Without --memory the memory is collected on the plant first (MuJoCo alone, about 10 s of CPU); the
learning does not care where its table came from.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

from bench.common import emit, machine
from spinal.tools.evaluate import soft as evaluation
from spinal.tools.identify import soft_memory
from spinal.tools.learn.backends import make_backend
from spinal.tools.train import sarsa


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--memory", type=Path, default=None, help="a memory file from `spinal identify soft`")
    parser.add_argument("--seeds", type=int, default=3, help="learning seeds per target")
    parser.add_argument("--quick", action="store_true", help="the first target only, 30 episodes")
    args = parser.parse_args()
    if args.memory is not None:
        memory = soft_memory.Memory.load(args.memory)
    else:
        with make_backend("local") as backend:
            memory = soft_memory.collect(backend, "plant")
    load_before = os.getloadavg()
    runs = []
    start = evaluation.start_entry(memory)
    targets = evaluation.target_entries(memory)
    for name_k, (config, entry) in enumerate(targets[:1] if args.quick else targets):
        target = sarsa.Target(tuple(memory.flat_tip()[entry]), float(memory.flat_stiffness()[entry]))
        for seed in range(args.seeds):
            cfg = sarsa.SarsaConfig(seed=seed, episodes=30) if args.quick else sarsa.SarsaConfig(seed=seed)
            task = sarsa.make_task(memory, start, target, cfg)
            wall, cpu = time.perf_counter(), time.process_time()
            result = sarsa.train(task, cfg)
            runs.append(
                {
                    "target": f"T{name_k + 1} ({config})",
                    "seed": seed,
                    "wall_s": round(time.perf_counter() - wall, 3),
                    "cpu_s": round(time.process_time() - cpu, 3),
                    "steps": int(result.steps.sum()),
                    "first_goal_episode": result.first_goal_episode,
                    "solved_on_memory": result.greedy["solved"],
                    "critics_alone_on_memory": result.greedy["critics_alone"]["solved"],
                    "plan_length": len(result.plan),
                    "shortest_path": sarsa.shortest_path(task),
                }
            )
    walls = [r["wall_s"] for r in runs]
    emit(
        "sarsa_schedule",
        {
            "machine": machine(),
            "memory_source": memory.source,
            "schedule": "300 episodes x 20 trials, 4 critics, 4 x (10, 10, 20, 35) tiles",
            "load_average_before": [round(v, 2) for v in load_before],
            "load_average_after": [round(v, 2) for v in os.getloadavg()],
            "wall_s_median": round(statistics.median(walls), 3),
            "wall_s_max": round(max(walls), 3),
            "cpu_s_median": round(statistics.median(r["cpu_s"] for r in runs), 3),
            "target_wall_s": 30.0,
            "within_target": max(walls) <= 30.0,
            "runs": runs,
        },
    )


if __name__ == "__main__":
    main()
