"""`spinal identify soft`, `spinal train sarsa`, `spinal evaluate soft`: seed 002's host tools, soft arm.

Each writes files a person can read back (JSON, CSV, PNG) under --out and prints where they are;
progress goes to stderr. Rollouts run where --backend says (this process, a process pool, or Ray);
nothing else differs. Imports are deferred so `spinal run` never loads these.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.rt import strict_json
from spinal.tools.paths import CONFIGS, DOCS
from spinal.tools.progress import Progress
from spinal.tools.subcommands import group

DEFAULT_OUT = Path("out/soft")
PARTS = ("memory", "stiffness", "workspace")
QUICK_LEVELS = 3  # the default workspace grid: 3^6 = 729 points, its extent in minutes
FULL_LEVELS = 6  # seed 002 V-A's grid, 6^6 = 46,656 points


def _common(p: argparse.ArgumentParser, out: Path = DEFAULT_OUT) -> None:
    p.add_argument("--config", default=str(CONFIGS / "soft.toml"), help="the soft arm's daemon config")
    p.add_argument("--out", type=Path, default=out, help="directory for the files written")
    p.add_argument(
        "--backend", choices=("local", "process", "ray"), default="local", help="where rollouts run"
    )
    p.add_argument(
        "--workers", type=int, default=None, help="workers of the pool or Ray (unset: one per CPU)"
    )
    p.add_argument("--address", default=None, help="Ray cluster address (unset: start a local Ray)")


def _backend(args: argparse.Namespace) -> Any:
    from spinal.tools.learn.backends import make_backend

    return make_backend(args.backend, workers=args.workers, address=args.address)


class _Bar:
    """One stage's progress (tools/progress.py): a bar on a terminal, else a line every few seconds, and
    the same lines in `log`; nothing on stderr with --quiet."""

    def __init__(self, description: str, total: int, quiet: bool = False, log: Path | None = None) -> None:
        self._progress = Progress(log, quiet).start()
        self._task = self._progress.add_task(description, total)

    def advance(self, n: int) -> None:
        self._progress.advance(self._task, n)

    def close(self) -> None:
        self._progress.stop()


def _write_json(path: Path, doc: Any) -> Path:
    return strict_json.write(path, doc)


# --- spinal identify soft ---------------------------------------------------------------------------


def cmd_identify_soft(args: argparse.Namespace) -> int:
    from spinal.tools.identify import soft_memory, soft_plots, soft_stiffness, soft_workspace

    parts = PARTS if args.part == "all" else (args.part,)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with _backend(args) as backend:
        memory = None
        if "memory" in parts:
            bar = _Bar(f"memory ({args.source})", 250, args.quiet, out / "progress.log")
            try:
                memory = soft_memory.collect(backend, args.source, args.config, args.seed, bar.advance)
            finally:
                bar.close()
            check = soft_memory.plant_check(memory, backend) if args.source == "daemon" else None
            memory.save(out / "memory.json", check)
            written.append(out / "memory.json")
        if "stiffness" in parts:
            seed = args.seed if args.seed is not None else _config_seed(args.config)
            tasks = soft_stiffness.curve_tasks(
                seed,
                args.configs.split(","),
                [float(v) for v in args.releases.split(",")],
                [float(v) for v in args.pressures.split(",")],
                args.axes.split(","),
            )
            bar = _Bar("stiffness (plant)", len(tasks), args.quiet, out / "progress.log")
            try:
                curves = soft_stiffness.characterise(backend, tasks, bar.advance)
            finally:
                bar.close()
            doc = {
                "what": "seed 002 V-B force-displacement curves (Fig. 7, 8)",
                "source": "plant",
                "emulator_seed": seed,
                **soft_stiffness.summary(curves),
                "curves": [c.as_dict() for c in curves],
            }
            written.append(_write_json(out / "stiffness.json", doc))
            written.append(
                soft_plots.axial_figure(curves, out / "fig7_axial.png", "Axial F-D (emulator, plant)")
            )
            written.append(
                soft_plots.lateral_figure(curves, out / "fig8_lateral.png", "Lateral stiffness (emulator)")
            )
        if "workspace" in parts:
            settings = soft_workspace.GridSettings(
                source=args.source,
                levels=args.levels or (FULL_LEVELS if args.full else QUICK_LEVELS),
                stretches=args.stretches,
                hold_s=args.hold_s,
                limit=args.limit,
            )
            n = len(soft_workspace.grid(settings)[0])
            bar = _Bar(f"workspace ({args.source})", n, args.quiet, out / "progress.log")
            try:
                ws = soft_workspace.identify(settings, backend, args.config, args.seed, bar.advance)
            finally:
                bar.close()
            written.extend(ws.save(out))
            if memory is None and (out / "memory.json").exists():
                memory = soft_memory.Memory.load(out / "memory.json")
            title = f"Workspace, {len(ws.tip_mm)} points ({args.source}), extent {ws.extent_mm.round(1)} mm"
            written.append(soft_plots.workspace_figure(ws.tip_mm, out / "fig6_workspace.png", title, memory))
            print(strict_json.dumps(ws.summary()))
    for path in written:
        print(f"wrote {path}")
    return 0


def _config_seed(path: str) -> int:
    from spinal.tools.identify import soft_rig

    return soft_rig.emulator_seed(soft_rig.rig_config(path))


def add_identify_soft(sub: Any) -> None:
    p = group(sub, "identify", "system identification on a rig").add_parser(
        "soft",
        help="soft arm: memory (V-C), stiffness curves (V-B), workspace grid (V-A)",
        description="Identify the soft arm as seed 002 V-A to V-C do. memory: for configurations I and II, "
        "the servo at 50° and the 125 pressure combinations, each held then pushed by the probe (tip and "
        "axial stiffness, the table SARSA learns on). stiffness: force-displacement curves per base "
        "configuration, releases 30° and 50°, 0.9-1.7 bar, axial and lateral (on the plant). workspace: "
        "the actuation grid walked in snake order. By default the quick version, what a user wants first: "
        "the memory, the curves and a 3^6 = 729-point workspace grid (minutes on one core); --full walks the "
        "paper's 6^6 = 46,656-point grid (hours on one process: use --backend process or ray). --source "
        "daemon goes through the daemon and the wire in lockstep; --source plant is MuJoCo alone (a quick "
        "look). Progress (stage, points done, rate, time left) goes to stderr and DIR/progress.log.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("part", nargs="?", choices=(*PARTS, "all"), default="all", help="what to identify")
    _common(p)
    p.add_argument("--source", choices=("daemon", "plant"), default="daemon", help="how points are collected")
    p.add_argument(
        "--seed", type=int, default=None, help="emulator seed, the rig's build (unset: the config's)"
    )
    p.add_argument("--configs", default="I,II,III", help="stiffness: base configurations")
    p.add_argument("--releases", default="30,50", help="stiffness: tendon releases (deg)")
    p.add_argument("--pressures", default="0.9,1.1,1.3,1.5,1.7", help="stiffness: chamber pressures (bar)")
    p.add_argument("--axes", default="axial,lateral", help="stiffness: probe axes")
    p.add_argument(
        "--hold-s", type=float, default=0.5, help="workspace via the daemon: hold per point (2 Hz)"
    )
    p.add_argument(
        "--full", action="store_true", help="workspace: the paper's 6^6 = 46,656-point grid (hours)"
    )
    p.add_argument(
        "--levels",
        type=int,
        default=None,
        help=f"workspace: values per actuator (unset: {QUICK_LEVELS}, or {FULL_LEVELS} with --full)",
    )
    p.add_argument(
        "--stretches", type=int, default=96, help="workspace: contiguous tasks the walk is cut into"
    )
    p.add_argument("--limit", type=int, default=None, help="workspace: only the first N points of the walk")
    p.add_argument(
        "--quiet", action="store_true", help="no progress on stderr (progress.log in --out has it)"
    )
    p.set_defaults(func=cmd_identify_soft)


# --- spinal train sarsa -----------------------------------------------------------------------------


def _xyz(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError("give X,Y,Z in mm, e.g. -20.6,0.2,160.1")
    try:
        x, y, z = (float(v) for v in parts)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return x, y, z


def _memory(args: argparse.Namespace, backend: Any) -> Any:
    """The memory file if there is one, else collected now (through the daemon) and saved next to it."""
    from spinal.tools.identify import soft_memory

    path = Path(args.memory)
    if path.exists():
        return soft_memory.Memory.load(path)
    print(f"{path} not found: collecting the memory through the daemon", file=sys.stderr)
    bar = _Bar("memory (daemon)", 250, args.quiet, Path(args.out) / "progress.log")
    try:
        memory = soft_memory.collect(backend, "daemon", args.config, progress=bar.advance)
    finally:
        bar.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    memory.save(path)
    return memory


def _upload(path: Path, args: argparse.Namespace) -> int:
    from spinal.firmware_host.control.protocol import Address, ControlClient, read_token
    from spinal.tools.upload import upload_file

    token = read_token(Path(args.token_file)) if args.token_file else None
    address = Address.parse(args.upload)
    reply = upload_file(path, lambda: ControlClient(address, token=token), activate=args.activate)
    print(f"uploaded {path} to {args.upload}: {strict_json.dumps(reply)}")
    return 0


def cmd_train_sarsa(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    import numpy as np

    from spinal.policies.bundle import atomic_write
    from spinal.tools.evaluate import soft as evaluation
    from spinal.tools.evaluate import soft_plots
    from spinal.tools.train import sarsa

    cfg = sarsa.SarsaConfig(
        seed=args.seed, episodes=args.episodes, trials=args.trials, position_only=args.position_only
    )
    with _backend(args) as backend:
        memory = _memory(args, backend)
    start = evaluation.start_entry(memory) if args.start is None else args.start
    if not 0 <= start < memory.size:
        print(
            f"spinal train sarsa: --start {start}: the memory has entries 0..{memory.size - 1}",
            file=sys.stderr,
        )
        return 2
    target = sarsa.Target(args.target, args.stiffness)
    task = sarsa.make_task(memory, start, target, cfg)
    if not task.absorbing.any():
        nearest = int(np.argmin(task.position_error_mm + 10.0 * np.abs(task.stiffness_error)))
        print(
            f"spinal train sarsa: no memory entry lies within {cfg.position_edges_mm[0]} mm and "
            f"{cfg.stiffness_edges_n_per_cm[0]} N/cm of the target; the nearest is entry {nearest} at "
            f"{memory.flat_tip()[nearest].round(2).tolist()} mm, {memory.flat_stiffness()[nearest]:.3f} N/cm",
            file=sys.stderr,
        )
        return 2
    if task.absorbing[start]:
        print(f"spinal train sarsa: the start (entry {start}) already meets the target", file=sys.stderr)
        return 2
    result = sarsa.train(task, cfg)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    policy = out / f"{args.name}.spol"
    atomic_write(policy, sarsa.export_bundle(result, name=args.name))
    doc = {
        "what": "cooperative SARSA(lambda) on the soft arm's memory (seed 002 IV, V-E)",
        "hyperparameters": asdict(cfg),
        "start_entry": start,
        "target": asdict(target),
        "memory": {"source": memory.source, "seed": memory.seed, "sha256": memory.digest()},
        **sarsa.learning_summary(result),
        "returns": result.returns.tolist(),
        "steps": result.steps.tolist(),
    }
    written = [policy, _write_json(out / f"{args.name}.training.json", doc)]
    written.append(
        soft_plots.learning_figure({"this run": [result.returns]}, out / f"{args.name}.returns.png")
    )
    for path in written:
        print(f"wrote {path}")
    g = result.greedy
    print(
        f"learned in {result.wall_s:.2f} s ({result.cpu_s:.2f} s CPU); goal first reached in episode "
        f"{result.first_goal_episode}; on the memory the policy {'reaches' if g['solved'] else 'misses'} the "
        f"target in {g['decisions']} decisions ({g['position_error_mm']:.2f} mm, "
        f"{g['stiffness_error_n_per_cm']:+.3f} N/cm)"
    )
    if args.upload:
        return _upload(policy, args)
    return 0


def add_train_sarsa(sub: Any) -> None:
    p = group(sub, "train", "train a policy").add_parser(
        "sarsa",
        help="soft arm: cooperative SARSA(lambda) for a tip target and a stiffness (seed 002)",
        description="Learn, on the memory of `spinal identify soft memory`, four cooperative critics (P1-P3: "
        "-0.2/0/+0.2 bar; the tendon agent: configuration I or II) over tile-coded (R, phi, theta, S), "
        "300 episodes of 20 trials, and write the greedy joint policy as a tile_q policy file the daemon "
        "runs at 50 Hz. The target must lie within 1.5 mm and 0.2 N/cm of a memory entry. Example: spinal "
        "train sarsa --target=-20.58,0.25,160.05 --stiffness 5.85 --out out/soft/policy",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--target",
        type=_xyz,
        required=True,
        metavar="X,Y,Z",
        help="tip target, mm (module frame); a leading minus needs the = form: --target=-20.6,0.2,160.1",
    )
    p.add_argument("--stiffness", type=float, required=True, metavar="S", help="axial stiffness target, N/cm")
    _common(p)
    p.add_argument(
        "--memory", default=str(DEFAULT_OUT / "memory.json"), help="memory file (collected if missing)"
    )
    p.add_argument("--seed", type=int, default=0, help="learning seed")
    p.add_argument("--start", type=int, default=None, help="start entry (None: configuration I, 0.9 bar)")
    p.add_argument("--episodes", type=int, default=300, help="learning episodes")
    p.add_argument("--trials", type=int, default=20, help="steps per episode (and the executor's decisions)")
    p.add_argument("--position-only", action="store_true", help="only the position objective absorbs (V-F)")
    p.add_argument("--name", default="soft_sarsa", help="policy name (and file stem)")
    p.add_argument(
        "--upload", metavar="ADDR", default=None, help="upload the policy file to a daemon at ADDR"
    )
    p.add_argument("--token-file", default=None, help="control token for --upload")
    p.add_argument("--activate", action="store_true", help="with --upload: activate it at a tick boundary")
    p.add_argument(
        "--quiet", action="store_true", help="no progress on stderr (progress.log in --out has it)"
    )
    p.set_defaults(func=cmd_train_sarsa)


# --- spinal evaluate soft ---------------------------------------------------------------------------


def cmd_evaluate_soft(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from spinal.tools.evaluate import soft as evaluation
    from spinal.tools.evaluate import soft_plots
    from spinal.tools.train import sarsa

    if args.from_dir is not None:
        return _soft_page(args)
    learning = replace(sarsa.SarsaConfig(), seed=args.seed, episodes=args.episodes, trials=args.trials)
    settings = evaluation.EvalSettings(
        targets=args.targets,
        repeats=args.repeats,
        pairs=args.pairs,
        position_only=not args.no_position_only,
        other_builds=tuple(args.other_builds),
        critics_alone=not args.no_critics_alone,
        literal=not args.no_literal,
        learning=learning,
    )
    with _backend(args) as backend:
        memory = _memory(args, backend)
        n = len(evaluation.cases(memory, settings))
        bar = _Bar("evaluation (daemon)", n, args.quiet, Path(args.out) / "progress.log")
        try:
            report = evaluation.evaluate(memory, settings, backend, args.config, bar.advance)
        finally:
            bar.close()
    out: Path = args.out
    record = evaluation.record(report)
    written = [evaluation.save(report, out), *soft_plots.figure9(record["runs"], memory, out)]
    if args.record is not None:
        path = Path(args.record)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(evaluation.dump_record(record))
        written.append(path)
    for path in written:
        print(f"wrote {path}")
    print(format_table(report["table"]))
    return 0


# (heading, row key, format) of `evaluate soft`'s table; evaluation.json has every figure in full
TABLE_COLUMNS = (
    ("target", "target", "{}"),
    ("variant", "variant", "{}"),
    ("config", "config", "{}"),
    ("S target N/cm", "target_stiffness_n_per_cm", "{:.2f}"),
    ("solved", None, ""),
    ("reach error mm", "reach_error_mm", "{:.2f}"),
    ("S error N/cm", "stiffness_error_n_per_cm", "{:+.3f}"),
    ("time to solution s", "rig_time_to_solution_s", "{:.2f}"),
    ("learning s", "learning_wall_s", "{:.2f}"),
    ("first goal episode", "first_goal_episode", "{:.0f}"),
)


def format_table(rows: list[dict[str, Any]]) -> str:
    """The evaluation's rows as an aligned text table (– where no run gave the figure)."""
    cells = [[heading for heading, _, _ in TABLE_COLUMNS]]
    for row in rows:
        line = []
        for _, key, fmt in TABLE_COLUMNS:
            if key is None:
                line.append(f"{row['solved']}/{row['runs']}")
            else:
                line.append("–" if row[key] is None else fmt.format(row[key]))
        cells.append(line)
    widths = [max(len(r[k]) for r in cells) for k in range(len(TABLE_COLUMNS))]
    text = []
    for r in cells:  # the three names left-aligned, the figures right-aligned
        pairs = enumerate(zip(r, widths, strict=True))
        text.append("  ".join(c.ljust(w) if k < 3 else c.rjust(w) for k, (c, w) in pairs))
    return "\n".join(text)


def add_evaluate_soft(sub: Any) -> None:
    p = group(sub, "evaluate", "evaluate learned policies on a rig").add_parser(
        "soft",
        help="soft arm: seed 002 V-F's protocol through the daemon",
        description="Two stiffness targets per bending configuration, five repeats each, ten further "
        "start/target pairs, and the position-only variant: learn each on the memory, run the policy file "
        "on the emulated rig through the daemon (lockstep), measure the reaching error, the stiffness the "
        "probe reads and the time to a solution. Writes evaluation.json and Fig. 9-style PNGs.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _common(p, DEFAULT_OUT / "evaluation")
    p.add_argument(
        "--memory", default=str(DEFAULT_OUT / "memory.json"), help="memory file (collected if missing)"
    )
    p.add_argument("--seed", type=int, default=0, help="learning seed of the first repeat (then +1, +2, …)")
    p.add_argument("--targets", type=int, default=4, help="how many of the four main targets")
    p.add_argument("--repeats", type=int, default=5, help="learning seeds per main target")
    p.add_argument("--pairs", type=int, default=10, help="further start/target pairs from the memory")
    p.add_argument("--episodes", type=int, default=300, help="learning episodes per run")
    p.add_argument("--trials", type=int, default=20, help="steps per episode (and the executor's decisions)")
    p.add_argument("--no-position-only", action="store_true", help="skip the position-only variant")
    p.add_argument(
        "--other-builds",
        type=_seeds,
        default=(),
        metavar="S,S",
        help="emulator seeds (other builds of the module) every policy also runs on",
    )
    p.add_argument("--no-critics-alone", action="store_true", help="skip the critics without the plan")
    p.add_argument("--no-literal", action="store_true", help="skip the paper's literal schedule")
    p.add_argument(
        "--record", default=None, metavar="JSON", help="also write the run's record (the page's data)"
    )
    p.add_argument(
        "--from",
        dest="from_dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the results page and its figures from the records in DIR instead of running",
    )
    p.add_argument("--page", type=Path, default=DOCS / "results-soft.md", help="with --from: the page")
    p.add_argument("--img", type=Path, default=DOCS / "img", help="with --from: the figures' folder")
    p.add_argument("--no-figures", action="store_true", help="with --from: the page only")
    p.add_argument(
        "--quiet", action="store_true", help="no progress on stderr (progress.log in --out has it)"
    )
    p.set_defaults(func=cmd_evaluate_soft)


def _seeds(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: emulator seeds, e.g. 2,3") from None


def _soft_page(args: argparse.Namespace) -> int:
    from spinal.tools.evaluate import soft_page

    try:
        data = soft_page.load(args.from_dir)
        written = [soft_page.write_page(data, args.page)]
        if not args.no_figures:
            written += soft_page.write_figures(data, args.img)
    except (OSError, ValueError) as exc:
        print(f"spinal evaluate soft --from {args.from_dir}: {exc}", file=sys.stderr)
        return 2
    except KeyError as exc:
        print(f"spinal evaluate soft --from {args.from_dir}: a record lacks {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    return 0


def add_soft_parsers(sub: Any) -> None:
    """Register `identify soft`, `train sarsa` and `evaluate soft` (tools/cli.py wires this in)."""
    add_identify_soft(sub)
    add_train_sarsa(sub)
    add_evaluate_soft(sub)
