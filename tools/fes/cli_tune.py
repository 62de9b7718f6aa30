"""`spinal tune pid`: seed 003's PID (II-D) per task: the step response's IV model (from `spinal sysid
fes`, or probed through the rig now), automatic tuning, and a `pid` policy file with the subject's
current."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.fes.cli_common import add_common, add_upload, fes_config, progress_bar, subjects, upload
from spinal.tools.subcommands import group


def add_tune_parser(sub: Any) -> None:
    tune = group(sub, "tune", "tune a controller on a rig's identified model")
    p = tune.add_parser(
        "pid",
        help="identify (IV, ARX 2-1) and tune seed 003's incremental PID for the FES tasks",
        description="Per task: G(z⁻¹) = b₁z⁻¹/(1 + a₁z⁻¹ + a₂z⁻²) from the agonist's step response "
        "(ū = 400 µs, 50 steps, 10 repetitions averaged) by instrumental variables, then the gains of Eq. 5 "
        "that give the fastest linear loop (least IAE) with at least the phase margin asked (60° by "
        "default, as MATLAB's pidtune aims at) and 6 dB gain margin, no overshoot, and no more pulse width "
        "than the 500 µs cap for the task's step from rest, all on the unclipped loop. Writes "
        "DIR/fes_pid_TASK.spol and .json.",
    )
    add_common(p, "out/fes/policies", "subject whose tasks to tune")
    p.add_argument("--task", action="append", metavar="NAME", help="only this task, e.g. s4-low (repeatable)")
    p.add_argument(
        "--steps",
        default="out/fes",
        metavar="DIR",
        help="`spinal sysid fes --out` directory with the step responses (probed now where missing)",
    )
    p.add_argument(
        "--phase-margin", type=float, default=60.0, help="phase-margin floor of the linear loop (°)"
    )
    add_upload(p)
    p.set_defaults(func=cmd_tune_pid)


def cmd_tune_pid(args: argparse.Namespace) -> int:
    from spinal.policies.bundle import atomic_write
    from spinal.tools.fes import store
    from spinal.tools.fes.step_probe import StepProbeConfig, probe, tuned_pid, tuning_config
    from spinal.tools.fes.tasks import task_by_name, tasks_for

    tasks = [task_by_name(t) for t in args.task] if args.task else tasks_for(subjects(args))
    root, out = Path(args.steps), Path(args.out)
    config = fes_config(args, "tune pid")
    if config is None:
        return 2
    responses: dict[tuple[int, str], Any] = {}
    written = []
    out.mkdir(parents=True, exist_ok=True)
    with progress_bar(out / "progress.log") as bar:
        task_bar = bar.add_task("PID", total=len(tasks))
        for t in tasks:
            key = (t.subject, t.agonist)
            if key not in responses:
                try:
                    responses[key] = store.load_step(root, t.subject, t.agonist)
                except OSError:
                    st = bar.add_task(f"S{t.subject} {t.agonist} step", total=10)
                    resp = probe(
                        config,
                        t.subject,
                        t.agonist,
                        StepProbeConfig(seed=args.seed),
                        lambda done, total, s=st: bar.update(s, completed=done),
                    )
                    store.save_step(root, resp)
                    responses[key] = resp
            model, tuning, cfg, data = tuned_pid(responses[key], t, tuning_config(t, args.phase_margin))
            path = out / f"fes_pid_{t.name}.spol"
            atomic_write(path, data)
            store.write_json(
                path.with_suffix(".json"),
                {
                    "task": t.name,
                    "model": model.as_dict(),
                    "tuning": tuning.as_dict(),
                    "design": cfg.__dict__,
                },
            )
            written.append(path)
            print(
                f"{t.name}: kP {tuning.kp:.3g}, kI {tuning.ki:.3g}, kD {tuning.kd:.3g} µs/°, phase margin "
                f"{tuning.phase_margin_deg:.0f}°, nominal settling {tuning.settling_s:.2f} s, limited by "
                f"{', '.join(tuning.limited_by)} → {path}"
            )
            bar.advance(task_bar)
    if args.upload:
        upload(written, args)
    print(f"wrote {len(written)} PID policies to {out}", file=sys.stderr)
    return 0
