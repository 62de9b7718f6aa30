"""`spinal sysid fes`: seed 003's calibration session on the emulated rig, through the daemon and the
wire: the acquisition protocol (III-A.2) and the ANN surrogate trained on it, and the step responses
(II-D.1) with their IV-identified ARX model, per subject."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.fes.cli_common import add_common, progress_bar, subjects
from spinal.tools.subcommands import group


def add_sysid_parser(sub: Any) -> None:
    sysid = group(sub, "sysid", "system identification of a rig's learning model")
    p = sysid.add_parser(
        "fes",
        help="acquire the FES subjects' data through the rig, train their ANN surrogates, "
        "identify the PID model",
        description="Per subject: seed 003's acquisition protocol through the daemon and the wire (random "
        "pulse trains, the channels in turn, 35,000 samples at 25 Hz, in lockstep), the ANN surrogate "
        "(one hidden layer of 13 tanh units) with its held-out MSE per output next to the paper's, and the "
        "pulse-width step responses (ū = 400 µs, 50 steps, 10 repetitions) of the channels the subject's "
        "tasks use, identified by instrumental variables. Writes DIR/sN/{acquisition,surrogate,step_*}.*",
    )
    add_common(p, "out/fes", "subject to calibrate")
    p.add_argument("--samples", type=int, default=35_000, help="acquisition samples per subject")
    p.add_argument("--epochs", type=int, default=60, help="surrogate training epochs")
    p.add_argument("--step-width", type=float, default=400.0, help="ū of the step (µs)")
    p.add_argument("--step-repetitions", type=int, default=10, help="step repetitions averaged")
    p.add_argument("--no-step", action="store_true", help="skip the step responses")
    p.set_defaults(func=cmd_sysid_fes)


def cmd_sysid_fes(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from spinal.tools.fes import store
    from spinal.tools.fes.acquire import AcquisitionConfig, acquire
    from spinal.tools.fes.step_probe import StepProbeConfig, probe
    from spinal.tools.fes.tasks import base_config, subject_tasks
    from spinal.tools.sysid.surrogate import SurrogateConfig, train_surrogate

    config = base_config(args.config)
    root = Path(args.out)
    protocol = AcquisitionConfig(samples=args.samples, seed=args.seed)
    step = StepProbeConfig(width_us=args.step_width, repetitions=args.step_repetitions, seed=args.seed)
    summary: dict[str, Any] = {}
    with progress_bar(root / "progress.log") as bar:
        for n in subjects(args):
            task = bar.add_task(f"S{n} acquisition", total=protocol.repetitions)
            acq = acquire(config, n, protocol, lambda done, total, t=task: bar.update(t, completed=done))
            store.save_acquisition(root, acq)
            bar.update(task, description=f"S{n} surrogate")
            x, y = acq.training_set()
            model = train_surrogate(x, y, replace(SurrogateConfig(), epochs=args.epochs, seed=args.seed))
            path = store.save_surrogate(root, n, model, {"acquisition": acq.record()})
            summary[f"s{n}"] = {"surrogate": str(path), "heldout_mse_scaled": model.heldout_mse_scaled}
            if not args.no_step:
                channels = sorted({t.agonist for t in subject_tasks(n)})
                for ch in channels:
                    st = bar.add_task(f"S{n} {ch} step", total=step.repetitions)
                    resp = probe(config, n, ch, step, lambda done, total, t=st: bar.update(t, completed=done))
                    summary[f"s{n}"][f"step_{ch}"] = str(store.save_step(root, resp))
            bar.update(task, description=f"S{n} done")
    for key, entry in summary.items():
        mse = ", ".join(f"{k} {v:.4f}" for k, v in entry["heldout_mse_scaled"].items())
        print(f"{key}: surrogate held-out MSE (z-scaled) {mse}; the paper's 0.002, 0.019, 0.028")
    store.write_json(root / "sysid.json", summary)
    print(f"wrote {root}", file=sys.stderr)
    return 0
