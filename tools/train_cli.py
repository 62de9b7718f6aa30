"""`spinal train pi2` and `spinal train pi2-dmp`: the papers' PI² experiments on the emulated hand.

Every rollout runs the daemon's own stack in lockstep (policy → supervisor → CANSimple → emulated
ODrives → MuJoCo), on this process, a local process pool or a Ray cluster; the result is a policy file
the daemon loads as it is, with a learning curve, the rollouts before and after, and a summary.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from spinal.rt import strict_json
from spinal.tools.progress import Progress
from spinal.tools.subcommands import group


def _setup(args: argparse.Namespace) -> Any:
    from spinal.tools.train import experiments

    common = {
        "seed": args.seed,
        "trials": args.trials,
        "rollouts": args.rollouts,
        "eval_rollouts": args.eval_rollouts,
    }
    if args.train_command == "pi2":
        return experiments.variable_impedance(args.experiment, config=Path(args.config), **common)
    return experiments.dmp_task(
        args.task,
        args.space,
        finger_config=Path(args.finger_config),
        hand_config=Path(args.hand_config),
        rls_damping=args.rls_damping,
        time_weighting=args.time_weighting,
        **common,
    )


def _progress(trials: int, name: str, log: Path) -> tuple[Progress, Any]:
    """Trials done, rate and time left with the latest trial's mean rollout cost and the last noise-free
    cost: on stderr (a bar on a terminal) and in `log`."""
    progress = Progress(log, unit="trials")
    first: list[float] = []
    task: list[int] = []

    def on_trial(p: Any) -> None:
        if not task:
            task.append(progress.add_task(name, trials))
        note = f"cost {sum(p.rollout_costs) / len(p.rollout_costs):.4g}"
        if p.evaluation is not None:
            if not first:
                first.append(p.evaluation.mean)
            note += f", noise-free {p.evaluation.mean:.4g} ({p.evaluation.mean / first[0]:.3f} of initial)"
        progress.update(task[0], advance=1, note=note)

    return progress, on_trial


def cmd_train(args: argparse.Namespace) -> int:
    from spinal.tools.train.finger_rollout import RolloutError
    from spinal.tools.train.run import train, write_outputs

    if args.trials < 1 or args.rollouts < 2 or args.eval_rollouts < 1:
        print("spinal train: needs --trials ≥ 1, --rollouts ≥ 2 and --eval-rollouts ≥ 1", file=sys.stderr)
        return 2
    try:
        setup = _setup(args)
    except (ValueError, OSError) as exc:
        print(f"spinal train: {exc}", file=sys.stderr)
        return 2
    bar, on_trial = _progress(args.trials, setup.name, Path(args.out) / "progress.log")
    try:
        with bar:
            report = train(setup, args.backend, args.workers, args.address, on_trial)
    except RolloutError as exc:
        print(f"spinal train: a rollout failed: {exc}", file=sys.stderr)
        return 1
    paths = write_outputs(report, Path(args.out))
    doc = json.loads(paths["summary"].read_text())
    keys = [k for k in doc if k.startswith(("initial_", "final_"))] + ["rollouts", "wall_s", "cpu_s"]
    print(strict_json.dumps({k: doc[k] for k in keys} | {"out": str(args.out)}))
    if args.upload:
        return _upload(paths["policy"], args)
    return 0


def _upload(path: Path, args: argparse.Namespace) -> int:
    from spinal.firmware_host.control.protocol import Address, ControlClient, RequestFailed, read_token
    from spinal.tools.upload import DaemonUnreachable, UploadError, upload_file

    try:
        address = Address.parse(args.upload)
        token = read_token(Path(args.token_file)) if args.token_file else args.token
        reply = upload_file(path, lambda: ControlClient(address, token=token), activate=args.activate)
    except RequestFailed as exc:
        print(f"spinal train: upload refused by the daemon: {exc}", file=sys.stderr)
        return 1
    except (DaemonUnreachable, UploadError, ValueError, OSError) as exc:
        print(f"spinal train: upload to {args.upload} failed: {exc}", file=sys.stderr)
        return 2
    print(f"uploaded {path.name} to {args.upload}: sha256 {str(reply.get('sha256', '?'))[:12]}")
    return 0


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    p.add_argument("--trials", type=int, default=100, help="PI² trials (default 100)")
    p.add_argument("--rollouts", type=int, default=10, help="exploring rollouts per trial (default 10)")
    p.add_argument(
        "--eval-rollouts", type=int, default=3, help="noise-free rollouts every third trial (default 3)"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="run seed: exploration noise and emulator seeds (default 0)"
    )
    p.add_argument(
        "--backend",
        choices=["local", "process", "ray"],
        default="process",
        help="where rollouts run: this process, a local process pool or Ray (default: process)",
    )
    p.add_argument("--workers", type=int, default=None, help="rollout workers (default: the CPU count)")
    p.add_argument("--address", help="with --backend ray: an existing cluster (default: a local instance)")
    p.add_argument(
        "--out",
        default=default_out,
        help=f"folder for the policy file, plots and summary (default {default_out})",
    )
    p.add_argument(
        "--upload", metavar="ADDR", help="send the policy to a running daemon (HOST:PORT or unix:PATH)"
    )
    p.add_argument("--activate", action="store_true", help="with --upload: make it the active policy")
    auth = p.add_mutually_exclusive_group()
    auth.add_argument("--token", help="control token for --upload")
    auth.add_argument("--token-file", metavar="PATH", help="file whose first line is the control token")
    p.set_defaults(func=cmd_train)


def add_train_parser(sub: Any) -> None:
    """Register `spinal train pi2` and `spinal train pi2-dmp` on the top-level subparsers."""
    from spinal.tools.train.names import FINGER_CONFIG, HAND_CONFIG, SYNERGY_RLS_DAMPING, TASK_NAMES

    kinds = group(
        sub, "train", "train a policy on an emulated rig (every rollout on the daemon's full stack)"
    )
    vi = kinds.add_parser(
        "pi2",
        help="variable-impedance PI² on the switch (seed 000: gains and references per tick)",
    )
    vi.add_argument(
        "--experiment",
        type=int,
        choices=(1, 2, 3),
        required=True,
        help="1: gains only; 2: gains and references; 3: both, against the switch's virtual spring",
    )
    vi.add_argument("--config", default=str(FINGER_CONFIG), help="the finger's daemon config")
    _common(vi, "out/train/pi2")
    d = kinds.add_parser(
        "pi2-dmp",
        help="DMP PI² (seed 001) on the switch or the knob, in tendon or synergy space",
    )
    d.add_argument(
        "--task",
        type=int,
        choices=tuple(TASK_NAMES),
        required=True,
        help="; ".join(f"{k}: {v}" for k, v in TASK_NAMES.items()),
    )
    d.add_argument("--space", choices=("tendon", "synergy"), default="tendon", help="default tendon")
    d.add_argument(
        "--time-weighting",
        choices=("uniform", "remaining"),
        default="uniform",
        help="PI²'s time average: uniform, seed 001 Table 1's plain mean; or remaining, by remaining "
        "horizon and kernel activation (the PI² JMLR paper)",
    )
    d.add_argument(
        "--rls-damping",
        type=float,
        default=SYNERGY_RLS_DAMPING,
        help=f"synergy space: Eq. 14's c (0: J stays as identified; default {SYNERGY_RLS_DAMPING})",
    )
    d.add_argument("--finger-config", default=str(FINGER_CONFIG), help="daemon config of task 1")
    d.add_argument("--hand-config", default=str(HAND_CONFIG), help="daemon config of tasks 2–4")
    _common(d, "out/train/pi2-dmp")
