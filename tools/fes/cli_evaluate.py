"""`spinal evaluate fes`: seed 003's testing session (and seed 004's four tasks) on the emulated
subjects through the daemon and the wire, with the papers' measures, statistics and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.fes.cli_common import add_common, progress_bar, subjects
from spinal.tools.subcommands import group


def add_evaluate_parser(sub: Any) -> None:
    ev = group(sub, "evaluate", "evaluate learned policies on a rig")
    p = ev.add_parser(
        "fes",
        help="the FES papers' testing session: RL against PID on the emulated subjects",
        description="Per task (subject and target) and controller: REPETITIONS repetitions of 2 s from the "
        "relaxed arm, each through the daemon against a fresh emulated bench (rested subject), ending at the "
        "brake trigger or the timeout. Measures e_abs (Eq. 10), sm (Eq. 11), i_set, d (Eq. 12) and the "
        "overshoot share; seed 003's Table II with a linear mixed model (subject random), seed 004's Table "
        "II, and the Fig. 2/3 layouts. Writes DIR/trials.json, trials.csv, summary.json, fes_*.png.",
    )
    add_common(p, "out/fes/evaluation", "subject to test")
    p.add_argument(
        "--policies",
        default="out/fes/policies",
        metavar="DIR",
        help="directory with fes_ppo_TASK.spol and fes_pid_TASK.spol",
    )
    p.add_argument("--task", action="append", metavar="NAME", help="only this task (repeatable)")
    p.add_argument("--level", action="append", choices=["low", "high"], help="only this target (repeatable)")
    p.add_argument(
        "--repetitions",
        type=at_least_two,
        default=10,
        help="repetitions per task and controller, at least 2 (d of Eq. 12 compares them)",
    )
    p.add_argument("--controller", action="append", choices=["RL", "PID"], help="only this controller")
    p.add_argument("--doc", metavar="MD", help="also write the results page here (e.g. docs/results-fes.md)")
    p.add_argument(
        "--images",
        metavar="DIR",
        help="with --doc: write the figures here (default: beside --doc under img/)",
    )
    p.set_defaults(func=cmd_evaluate_fes)


def at_least_two(text: str) -> int:
    n = int(text)
    if n < 2:
        raise argparse.ArgumentTypeError(f"{n}: at least 2 (the dissimilarity d compares repetitions)")
    return n


def cmd_evaluate_fes(args: argparse.Namespace) -> int:
    import csv
    import os

    from spinal.tools.fes import report, store
    from spinal.tools.fes.session import run_task
    from spinal.tools.fes.tasks import base_config, task_by_name, tasks_for

    tasks = [task_by_name(t) for t in args.task] if args.task else tasks_for(subjects(args), args.level)
    controllers = args.controller or ["RL", "PID"]
    policies = Path(args.policies)
    prefix = {"RL": "fes_ppo", "PID": "fes_pid"}
    config = base_config(args.config)
    pairs = [(t, c) for t in tasks for c in controllers]
    missing = [(t, c) for t, c in pairs if not (policies / f"{prefix[c]}_{t.name}.spol").is_file()]
    asked = bool(args.task or args.subject or args.level or args.controller)
    if missing and (asked or len(missing) == len(pairs)):
        names = ", ".join(f"{prefix[c]}_{t.name}.spol" for t, c in missing)
        print(f"spinal evaluate fes: missing in {policies}: {names}", file=sys.stderr)
        return 2
    if missing:  # nothing named on the command line: evaluate the policy files there are
        pairs = [p for p in pairs if p not in missing]
        found = ", ".join(f"{t.name} {c}" for t, c in pairs)
        print(f"spinal evaluate fes: evaluating what {policies} has: {found}", file=sys.stderr)
    out = Path(args.out)
    results = []
    with progress_bar(out / "progress.log") as bar:
        total = len(pairs) * args.repetitions
        progress = bar.add_task("repetitions", total=total)
        for t, c in pairs:
            data = (policies / f"{prefix[c]}_{t.name}.spol").read_bytes()
            bar.update(progress, description=f"{t.name} {c}")
            results.append(
                run_task(config, t, c, data, args.repetitions, args.seed, lambda: bar.advance(progress))
            )
    trials = [tr for r in results for tr in r.trials]
    store.write_json(out / "trials.json", [tr.__dict__ for tr in trials])
    rows = [tr.as_row() for tr in trials]
    with open(out / "trials.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = {
        "seed": args.seed,
        "repetitions": args.repetitions,
        "per_task": report.per_subject(results),
        "table_003": report.table_003(results) if {r.controller for r in results} == {"RL", "PID"} else None,
        "table_004": report.table_004(results),
    }
    store.write_json(out / "summary.json", summary)
    images = out
    if args.doc:
        doc = Path(args.doc)
        images = Path(args.images) if args.images else doc.parent / "img"
    report.figures(results, images)
    for row in summary["per_task"]:
        i_set = f"{row['i_set_s']:.2f} s" if row["i_set_s"] is not None else "never"
        print(
            f"{row['task']:8s} {row['controller']:3s} e_abs {row['e_abs_deg']:.2f}°  "
            f"sm {row['smoothness']:.2f}  "
            f"i_set {i_set} ({row['settled']}/{args.repetitions})  overshoot {row['overshoot_share']:.0%}"
        )
    if args.doc:
        doc = Path(args.doc)
        generated = report.markdown(results, os.path.relpath(images, doc.parent))
        doc.parent.mkdir(parents=True, exist_ok=True)
        doc.write_text(report.splice(doc.read_text() if doc.is_file() else "", generated))
        print(f"wrote {doc}", file=sys.stderr)
    return 0
