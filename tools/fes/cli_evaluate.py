"""`spinal evaluate fes`: seed 003's testing session (and seed 004's four tasks) on the emulated
subjects through the daemon and the wire, with the papers' measures, statistics and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.fes.cli_common import add_common, fes_config, progress_bar, subjects
from spinal.tools.subcommands import group


def add_evaluate_parser(sub: Any) -> None:
    ev = group(sub, "evaluate", "evaluate learned policies on a rig")
    p = ev.add_parser(
        "fes",
        help="the FES papers' testing session: RL against PID on the emulated subjects",
        description="Per subject, seed 003's testing session on one person: REPETITIONS repetitions of the "
        "low target with RL, then PID, then the high target with RL and PID, REST s apart with RECOVERY s "
        "between blocks, each a 2 s repetition from the relaxed arm through the daemon against a freshly "
        "powered emulated bench, the subject's muscle fatigue carried from one to the next; each ends at "
        "the brake trigger or the timeout. Measures e_abs (Eq. 10), sm (Eq. 11), i_set, d (Eq. 12) and the "
        "overshoot share; seed 003's Table II with a linear mixed model (subject random), seed 004's Table "
        "II, and the Fig. 2/3 layouts. Writes DIR/trials.json, trials.csv, summary.json, fes_*.png and the "
        "run's record (--record; with the sysid and policy directories' validation and training "
        "summaries). With --from: run nothing, write the results page (--doc) and its figures from the "
        "records seed*.json in that directory.",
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
    p.add_argument("--rest", type=float, default=10.0, help="seconds between repetitions (the paper's 10)")
    p.add_argument("--recovery", type=float, default=300.0, help="seconds between blocks (the paper's 5 min)")
    p.add_argument(
        "--surrogates",
        default="out/fes",
        metavar="DIR",
        help="the `spinal sysid fes --out` directory whose validation goes into the record",
    )
    p.add_argument("--record", metavar="JSON", help="where the run's record goes (default DIR/run.json)")
    p.add_argument(
        "--from",
        dest="from_dir",
        metavar="DIR",
        help="write the page from the run records DIR/seed*.json instead of running (e.g. docs/data/fes)",
    )
    p.add_argument(
        "--doc",
        metavar="MD",
        help="write the results page here (e.g. docs/results-fes.md): from --from's records, or this run's",
    )
    p.add_argument(
        "--images",
        metavar="DIR",
        help="where the figures go (default: beside --doc under img/, or DIR without --doc)",
    )
    p.set_defaults(func=cmd_evaluate_fes)


def at_least_two(text: str) -> int:
    n = int(text)
    if n < 2:
        raise argparse.ArgumentTypeError(f"{n}: at least 2 (the dissimilarity d compares repetitions)")
    return n


def _write_page(runs: list[Any], doc: Path | None, images: Path, reproducibility: Path | None) -> None:
    """The page from the run records (the figures from the first seed's) and the figures themselves."""
    import json
    import os

    from spinal.tools.fes import page

    page.figures(runs[0], images)
    if doc is None:
        return
    repro = json.loads(reproducibility.read_text()) if reproducibility and reproducibility.is_file() else None
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(page.page(runs, os.path.relpath(images, doc.parent), repro))
    print(f"wrote {doc}", file=sys.stderr)


def cmd_evaluate_fes(args: argparse.Namespace) -> int:
    import csv

    from spinal.tools.fes import page, record, report, store
    from spinal.tools.fes.session import Protocol, run_session
    from spinal.tools.fes.tasks import task_by_name, tasks_for

    doc = Path(args.doc) if args.doc else None
    if args.from_dir:
        if doc is None:
            print("spinal evaluate fes: --from writes a page: give --doc", file=sys.stderr)
            return 2
        try:
            runs = page.load_runs(Path(args.from_dir))
        except (OSError, ValueError) as exc:
            print(f"spinal evaluate fes: {exc}", file=sys.stderr)
            return 2
        images = Path(args.images) if args.images else doc.parent / "img"
        _write_page(runs, doc, images, Path(args.from_dir) / "reproducibility.json")
        return 0
    tasks = [task_by_name(t) for t in args.task] if args.task else tasks_for(subjects(args), args.level)
    controllers = args.controller or ["RL", "PID"]
    policies = Path(args.policies)
    prefix = {"RL": "fes_ppo", "PID": "fes_pid"}
    config = fes_config(args, "evaluate fes")
    if config is None:
        return 2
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
    protocol = Protocol(repetitions=args.repetitions, rest_s=args.rest, recovery_s=args.recovery)
    results = []
    with progress_bar(out / "progress.log") as bar:
        total = len(pairs) * args.repetitions
        progress = bar.add_task("repetitions", total=total)
        for n in sorted({t.subject for t, _ in pairs}):
            mine = {t.level: t for t, _ in pairs if t.subject == n}
            files = {
                (t.level, c): (policies / f"{prefix[c]}_{t.name}.spol").read_bytes()
                for t, c in pairs
                if t.subject == n
            }
            bar.update(progress, description=f"S{n} session")
            results += run_session(config, n, mine, files, protocol, args.seed, lambda: bar.advance(progress))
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
        "protocol": {"rest_s": args.rest, "recovery_s": args.recovery},
        "per_task": report.per_subject(results),
        "table_003": report.table_003(results) if {r.controller for r in results} == {"RL", "PID"} else None,
        "table_004": report.table_004(results),
    }
    store.write_json(out / "summary.json", summary)
    run = record.run_record(
        args.seed,
        Path(args.surrogates),
        policies,
        results,
        {"repetitions": args.repetitions, "rest_s": args.rest, "recovery_s": args.recovery},
    )
    record.write(Path(args.record) if args.record else out / "run.json", run)
    for row in summary["per_task"]:
        i_set = f"{row['i_set_s']:.2f} s" if row["i_set_s"] is not None else "never"
        print(
            f"{row['task']:8s} {row['controller']:3s} e_abs {row['e_abs_deg']:.2f}°  "
            f"sm {row['smoothness']:.2f}  "
            f"i_set {i_set} ({row['settled']}/{args.repetitions})  overshoot {row['overshoot_share']:.0%}"
        )
    images = Path(args.images) if args.images else (doc.parent / "img" if doc else out)
    _write_page([page.Run(run)], doc, images, None)
    return 0
