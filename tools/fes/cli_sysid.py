"""`spinal sysid fes`: seed 003's calibration session on the emulated rig, through the daemon and the
wire: the acquisition protocol (III-A.2) and the ANN surrogate trained on it, and the step responses
(II-D.1) with their IV-identified ARX model, per subject."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spinal.tools.fes.cli_common import add_common, fes_config, progress_bar, subjects
from spinal.tools.subcommands import group


def add_sysid_parser(sub: Any) -> None:
    sysid = group(sub, "sysid", "system identification of a rig's learning model")
    p = sysid.add_parser(
        "fes",
        help="acquire the FES subjects' data through the rig, train their ANN surrogates, "
        "identify the PID model",
        description="Per subject: seed 003's acquisition protocol through the daemon and the wire (random "
        "pulse trains, the channels in turn, 35,000 samples at 25 Hz, in lockstep); the rate-step probe "
        "(a pulse every tick on each channel, 50 ticks, 10 repetitions); the ANN surrogate (one hidden "
        "layer of 13 tanh units) in three forms (the papers' absolute next state, the increment, the "
        "increment refined on its own rollouts), each with its held-out one-step MSE per output next to "
        "the paper's and its open-loop error over the 50-tick horizon on the held-out repetitions and on "
        "the probe, the chosen form saved; and the pulse-width step responses (ū = 400 µs, 50 steps, 10 "
        "repetitions) of the channels the subject's tasks use, identified by instrumental variables. "
        "Writes DIR/sN/{acquisition,rate_step_*,surrogate,step_*}.* and DIR/sysid.json.",
    )
    add_common(p, "out/fes", "subject to calibrate")
    p.add_argument("--samples", type=int, default=35_000, help="acquisition samples per subject")
    p.add_argument("--epochs", type=int, default=60, help="surrogate one-step training epochs")
    p.add_argument(
        "--surrogate",
        choices=["absolute", "increment", "refined"],
        default="refined",
        help="the form saved as the subject's surrogate (all three are fitted and validated)",
    )
    p.add_argument(
        "--reuse",
        action="store_true",
        help="take DIR/sN/acquisition.* and rate_step_*.npz from an earlier run with the same protocol",
    )
    p.add_argument("--step-width", type=float, default=400.0, help="ū of the step (µs)")
    p.add_argument("--step-repetitions", type=int, default=10, help="step repetitions averaged")
    p.add_argument("--no-step", action="store_true", help="skip the step responses")
    p.set_defaults(func=cmd_sysid_fes)


def cmd_sysid_fes(args: argparse.Namespace) -> int:
    from spinal.policies.fes_signals import CHANNELS
    from spinal.tools.fes import store
    from spinal.tools.fes.acquire import AcquisitionConfig, RateStepConfig, acquire, rate_step
    from spinal.tools.fes.step_probe import StepProbeConfig, probe
    from spinal.tools.fes.tasks import subject_tasks
    from spinal.tools.fes.validate import fit_forms

    config = fes_config(args, "sysid fes")
    if config is None:
        return 2
    root = Path(args.out)
    protocol = AcquisitionConfig(samples=args.samples, seed=args.seed)
    rate = RateStepConfig(seed=args.seed)
    step = StepProbeConfig(width_us=args.step_width, repetitions=args.step_repetitions, seed=args.seed)
    summary: dict[str, Any] = {}
    with progress_bar(root / "progress.log") as bar:
        for n in subjects(args):
            task = bar.add_task(f"S{n} acquisition", total=protocol.repetitions)
            acq = store.load_acquisition(root, n) if args.reuse else None
            if acq is None or acq.config != protocol:
                acq = acquire(config, n, protocol, lambda done, total, t=task: bar.update(t, completed=done))
                store.save_acquisition(root, acq)
            bar.update(task, description=f"S{n} rate steps", completed=protocol.repetitions)
            probes = {}
            for ch in CHANNELS:
                found = store.load_rate_step(root, n, ch) if args.reuse else None
                probes[ch] = (
                    found
                    if found is not None
                    else store.save_rate_step(root, n, ch, *rate_step(config, n, ch, rate))
                )
            bar.update(task, description=f"S{n} surrogates")
            models, forms = fit_forms(acq.states, acq.codes, probes, epochs=args.epochs, seed=args.seed)
            model = models[args.surrogate]
            extra = {"acquisition": acq.record(), "form": args.surrogate, "forms": forms}
            path = store.save_surrogate(root, n, model, extra)
            summary[f"s{n}"] = {"surrogate": str(path), "form": args.surrogate, "forms": forms}
            if not args.no_step:
                channels = sorted({t.agonist for t in subject_tasks(n)})
                for ch in channels:
                    st = bar.add_task(f"S{n} {ch} step", total=step.repetitions)
                    resp = probe(config, n, ch, step, lambda done, total, t=st: bar.update(t, completed=done))
                    summary[f"s{n}"][f"step_{ch}"] = str(store.save_step(root, resp))
            bar.update(task, description=f"S{n} done")
    for key, entry in summary.items():
        for name, rec in entry["forms"].items():
            mse = ", ".join(f"{v:.4f}" for v in rec["heldout_mse_scaled"].values())
            rollout = rec["heldout_rollout"].get("phi_rmse_deg", float("nan"))
            steps = ", ".join(f"{ch} {r['phi_rmse_deg']:.2f}°" for ch, r in rec["step_rollout"].items())
            mark = "*" if name == entry["form"] else " "
            print(
                f"{key} {mark}{name:9s} one-step MSE (z-scaled) {mse}; open loop over the horizon: "
                f"held-out {rollout:.2f}°, rate step {steps}"
            )
    print("(the paper's one-step MSE: 0.002, 0.019, 0.028; * the saved form)")
    store.write_json(root / "sysid.json", summary)
    print(f"wrote {root}", file=sys.stderr)
    return 0
