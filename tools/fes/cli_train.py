"""`spinal train ppo`: the FES tasks' PPO policies on their subjects' surrogates (seeds 003 and 004),
on the process pool or Ray, exported to ONNX inside policy files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.fes.cli_common import add_common, add_upload, progress_bar, subjects, upload
from spinal.tools.subcommands import group


def add_train_parser(sub: Any) -> None:
    train = group(sub, "train", "train a policy")
    p = train.add_parser(
        "ppo",
        help="PPO for the FES reaching tasks on the subjects' surrogates (from `spinal sysid fes`)",
        description="One policy per subject and target (seed 003's low and high targets for S1–S5, seed "
        "004's four tasks for its subject): the papers' network (3 → 26 → 26 → 3 tanh, softmax), reward "
        "−(φᵗ − φ)² − α·φ̈ with α = 10, I = 50, γ = 0.99, batch I × 100, 150 iterations, ε = 0.2. Writes "
        "DIR/fes_ppo_TASK.spol (ONNX inside, the manifest naming observations and actions) and .json.",
    )
    add_common(p, "out/fes/policies", "subject whose tasks to train")
    p.add_argument("--task", action="append", metavar="NAME", help="only this task, e.g. s4-low (repeatable)")
    p.add_argument(
        "--surrogates", default="out/fes", metavar="DIR", help="`spinal sysid fes --out` directory"
    )
    p.add_argument("--backend", choices=["local", "process", "ray"], default="process", help="where jobs run")
    p.add_argument("--workers", type=int, help="processes or Ray CPUs (default: the CPU count)")
    p.add_argument("--ray-address", help="an existing Ray cluster (default: start a local instance)")
    p.add_argument("--iterations", type=int, default=150, help="PPO iterations (the papers' 150)")
    add_upload(p)
    p.set_defaults(func=cmd_train_ppo)


def cmd_train_ppo(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from spinal.policies.bundle import atomic_write
    from spinal.tools.fes import store
    from spinal.tools.fes.tasks import task_by_name, tasks_for
    from spinal.tools.fes.train_policies import policy_jobs, train_policy
    from spinal.tools.learn.backends import make_backend
    from spinal.tools.train.ppo import PPOConfig

    tasks = [task_by_name(t) for t in args.task] if args.task else tasks_for(subjects(args))
    root, out = Path(args.surrogates), Path(args.out)
    try:
        jobs = policy_jobs(root, tasks, replace(PPOConfig(), iterations=args.iterations, seed=args.seed))
    except OSError as exc:
        print(f"spinal train ppo: no surrogate ({exc}); run `spinal sysid fes` first", file=sys.stderr)
        return 2
    results = []
    pool_cm = make_backend(args.backend, args.workers, args.ray_address)
    with progress_bar(out / "progress.log") as bar, pool_cm as pool:
        task = bar.add_task(f"PPO on {args.backend} ({pool.workers} workers)", total=len(jobs))
        for at in range(0, len(jobs), pool.workers):  # a round of jobs per worker count, for the bar
            chunk = jobs[at : at + pool.workers]
            results += pool.map(train_policy, chunk)
            bar.advance(task, len(chunk))
    written = []
    out.mkdir(parents=True, exist_ok=True)
    for r in results:
        path = out / f"fes_ppo_{r.task}.spol"
        atomic_write(path, r.policy)
        store.write_json(path.with_suffix(".json"), r.record())
        written.append(path)
        print(f"{r.task}: final mean return {r.history[-1]['mean_return']:.0f}, {r.cpu_s:.1f} s CPU → {path}")
    if args.upload:
        upload(written, args)
    return 0
